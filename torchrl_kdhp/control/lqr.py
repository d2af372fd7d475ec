"""Discrete-time LQR on a plant's linearization at the origin, as a TorchRL policy."""
from __future__ import annotations

import numpy as np
import torch
from scipy.linalg import solve_discrete_are
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_kdhp.plants import PlantModel
from torchrl_kdhp.validation import positive


def cost_weights(plant: PlantModel) -> tuple[torch.Tensor, torch.Tensor]:
    """``(Q, R)`` with ``c(x, u) ~ x^T Q x + u^T R u`` near the origin: half the cost's Hessian, by ``torch.func``."""
    x = torch.zeros(plant.state_dim, dtype=plant.Q.dtype, device=plant.Q.device)
    u = torch.zeros(plant.action_dim, dtype=plant.Q.dtype, device=plant.Q.device)
    (Hxx, _), (_, Huu) = torch.func.hessian(plant.cost, argnums=(0, 1))(x, u)
    return Hxx / 2, Huu / 2


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, gamma: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Gain ``K`` (``u = -K x``) and Riccati solution ``P`` of the (discounted) discrete-time LQR."""
    a, b = np.sqrt(gamma) * A, np.sqrt(gamma) * B
    P = solve_discrete_are(a, b, Q, R)
    K = np.linalg.solve(R + b.T @ P @ b, b.T @ P @ a)
    return K, P


class LinearFeedback(nn.Module):
    """``u = clip(-K x, -bound, bound)`` for ``x (*batch, n)``; ``K (m, n)`` is a buffer."""

    def __init__(self, K: torch.Tensor, action_bound: float | None) -> None:
        super().__init__()
        self.register_buffer("K", K)
        self.action_bound = action_bound

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        u = -x @ self.K.to(x.dtype).mT
        return u if self.action_bound is None else u.clamp(-self.action_bound, self.action_bound)


class LQRPolicy(TensorDictModule):
    """LQR state feedback for a plant, clipped to the action bound; runs in ``env.rollout`` and collectors.

    The gain comes from scipy's discrete algebraic Riccati solver on ``(A, B)``, the plant's Jacobians at
    the origin, with ``Q`` half the Hessian of the plant's cost and the given ``R``. ``gamma < 1`` solves
    the discounted problem (``sqrt(gamma) A``, ``sqrt(gamma) B``).

    Args:
        plant (PlantModel): the model to linearize.

    Keyword Args:
        R (float): action weight, ``> 0``. Default 1e-6 (near cheap control, the README's reference for J).
        action_bound (float | None): clip ``|u|``; ``None`` leaves it unbounded. Default 10.0.
        gamma (float): discount in (0, 1]. Default 1.0.
        in_key, out_key: Default ``"observation"``, ``"action"``.

    Attributes:
        K (Tensor): the gain ``(m, n)``; ``P`` the Riccati solution ``(n, n)``; ``A``, ``B`` the linearization.

    Examples:
        >>> from torchrl_kdhp import make_env
        >>> from torchrl_kdhp.control import LQRPolicy
        >>> env = make_env("cartpole", batch_size=[4], seed=0)
        >>> policy = LQRPolicy(env.plant, R=1e-3, action_bound=env.action_bound)
        >>> bool(env.rollout(500, policy)["next", "done"].any())
        False
    """

    def __init__(
        self,
        plant: PlantModel,
        *,
        R: float = 1e-6,
        action_bound: float | None = 10.0,
        gamma: float = 1.0,
        in_key: str = "observation",
        out_key: str = "action",
    ) -> None:
        R = positive("R", R)
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        if action_bound is not None:
            action_bound = positive("action_bound", action_bound)
        A, B = (J.detach() for J in plant.linearize())
        Q, _ = cost_weights(plant)
        Rm = R * np.eye(plant.action_dim)
        K, P = lqr_gain(A.cpu().numpy(), B.cpu().numpy(), Q.detach().cpu().numpy(), Rm, gamma)
        super().__init__(
            LinearFeedback(torch.as_tensor(K, dtype=A.dtype, device=A.device), action_bound),
            in_keys=[in_key],
            out_keys=[out_key],
        )
        self.A, self.B = A, B
        self.P = torch.as_tensor(P, dtype=A.dtype, device=A.device)

    @property
    def K(self) -> torch.Tensor:
        return self.module.K

    def closed_loop(self) -> torch.Tensor:
        """The unclipped closed-loop matrix ``A - B K`` of the linearization, ``(n, n)``."""
        return self.A - self.B @ self.K
