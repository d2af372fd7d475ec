"""PlantModel: a plant as a differentiable ``nn.Module`` with autograd Jacobians."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def check_positive(name: str, value: float) -> float:
    """Return ``float(value)`` or raise ``ValueError`` naming ``name`` if it is not > 0."""
    value = float(value)
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value}")
    return value


class PlantModel(nn.Module):
    """A discrete-time plant ``x' = f(x, u)`` with a quadratic stage cost ``c(x, u)``.

    Subclasses implement :meth:`step` for any batch shape; this base class gives the shape checks,
    the Jacobians (``torch.func``, never hand-written), the cost and the metadata the environments
    and learners read.

    Attributes:
        dt (float): control period in seconds.
        state_dim (int): ``n``; action_dim (int): ``m``.
        angle_indices (tuple[int, ...]): state components that are pole angles (rad, 0 = upright).
        position_index (int): state component that is the cart position (m); velocity_index: its velocity.
        init_low, init_high (Tensor): bounds of the paper's uniform initial-state distribution, ``(n,)``.
        Q (Tensor): ``(n, n)`` and R (Tensor) ``(m, m)``: ``c(x, u) = x^T Q x + u^T R u``.
    """

    state_dim: int
    action_dim: int
    angle_indices: tuple[int, ...]
    position_index: int
    velocity_index: int

    def __init__(
        self,
        *,
        dt: float,
        state_cost: Sequence[float],
        action_cost: Sequence[float],
        init_low: Sequence[float],
        init_high: Sequence[float],
    ) -> None:
        super().__init__()
        self.dt = check_positive("dt", dt)
        self.state_dim = len(state_cost)
        self.action_dim = len(action_cost)
        dtype = torch.float64
        self.register_buffer("Q", torch.diag(torch.tensor(state_cost, dtype=dtype)))
        self.register_buffer("R", torch.diag(torch.tensor(action_cost, dtype=dtype)))
        self.register_buffer("init_low", torch.tensor(init_low, dtype=dtype))
        self.register_buffer("init_high", torch.tensor(init_high, dtype=dtype))

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The dynamics ``x' = f(x, u)`` for ``x (*batch, n)``, ``u (*batch, m)``; no shape checks."""
        raise NotImplementedError

    def check_inputs(self, x: torch.Tensor, u: torch.Tensor | None = None) -> None:
        """Raise ``ValueError`` unless ``x`` is ``(*batch, n)`` and ``u`` is ``(*batch, m)``."""
        if x.ndim < 1 or x.shape[-1] != self.state_dim:
            raise ValueError(f"state must have shape (*batch, {self.state_dim}), got {tuple(x.shape)}")
        if u is not None and (u.ndim < 1 or u.shape[-1] != self.action_dim or u.shape[:-1] != x.shape[:-1]):
            raise ValueError(
                f"action must have shape (*batch, {self.action_dim}) with the state's batch "
                f"{tuple(x.shape[:-1])}, got {tuple(u.shape)}"
            )

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``x' = f(x, u)``: ``x (*batch, n)``, ``u (*batch, m)`` -> ``(*batch, n)``; differentiable."""
        self.check_inputs(x, u)
        return self.step(x, u)

    def jacobians(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``F = dx'/dx (*batch, n, n)`` and ``G = dx'/du (*batch, n, m)`` by ``torch.func``.

        Batched with ``vmap(jacrev(...))`` over the flattened batch: one call for all runs.
        """
        self.check_inputs(x, u)
        batch = x.shape[:-1]
        jac = torch.func.vmap(torch.func.jacrev(self.step, argnums=(0, 1)))
        F, G = jac(x.reshape(-1, self.state_dim), u.reshape(-1, self.action_dim))
        return F.reshape(*batch, self.state_dim, self.state_dim), G.reshape(*batch, self.state_dim, self.action_dim)

    def cost(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Stage cost ``c(x, u) = x^T Q x + u^T R u`` (targets at the origin): ``(*batch,)``."""
        self.check_inputs(x, u)
        Q, R = self.Q.to(x.dtype), self.R.to(u.dtype)
        return ((x @ Q) * x).sum(-1) + ((u @ R) * u).sum(-1)

    def linearize(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Discrete-time ``(A, B)`` at the origin, ``(n, n)`` and ``(n, m)``, from :meth:`jacobians`."""
        x = torch.zeros(self.state_dim, dtype=self.Q.dtype, device=self.Q.device)
        u = torch.zeros(self.action_dim, dtype=self.Q.dtype, device=self.Q.device)
        return self.jacobians(x, u)

    def sample_initial_state(self, shape: Sequence[int], generator: torch.Generator | None = None) -> torch.Tensor:
        """States drawn uniformly in ``[init_low, init_high]``: ``(*shape, n)``."""
        low, high = self.init_low, self.init_high
        r = torch.rand(*shape, self.state_dim, generator=generator, dtype=low.dtype, device=low.device)
        return low + (high - low) * r
