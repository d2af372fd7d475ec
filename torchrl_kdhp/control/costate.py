"""Costate accuracy: a learned lambda(x) against the exact costate of the linearized closed loop.

For a policy whose linearization at the origin is ``u = K x`` and a plant linearized as ``x' = A x + B u``
with cost ``c ~ x^T Q x + u^T R u``, the discounted cost-to-go of the closed loop ``x' = (A + B K) x`` is
``V(x) = x^T P x`` with ``P = Q + K^T R K + gamma (A + B K)^T P (A + B K)`` (a discrete Lyapunov equation),
so the exact costate is ``lambda(x) = dV/dx = 2 P x``. It exists when the closed loop is stable under the
discount, ``sqrt(gamma) rho(A + B K) < 1``; otherwise the cost-to-go is infinite and there is nothing to
compare with. Near the origin a DHP or KDHP critic of that policy should approximate it.
"""
from __future__ import annotations

from collections.abc import Callable

import torch

from torchrl_kdhp.control.lqr import cost_weights
from torchrl_kdhp.plants import PlantModel

__all__ = ["closed_loop_costate", "costate_accuracy"]


def closed_loop_costate(plant: PlantModel, K: torch.Tensor, gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``P`` of the exact costate ``2 P x`` of the plant's linearization under ``u = K x``.

    Args:
        plant (PlantModel): linearized at the origin (:meth:`~torchrl_kdhp.plants.PlantModel.linearize`, and
            :func:`~torchrl_kdhp.control.cost_weights` for ``Q`` and ``R``).
        K (torch.Tensor): the feedback gains, ``(*B, m, n)`` (e.g. an actor's ``du/dx`` at 0).
        gamma (float): discount in (0, 1].

    Returns:
        ``P (*B, n, n)`` (symmetric; NaN where not available) and ``available`` bool ``(*B,)``: whether
        ``sqrt(gamma) rho(A + B K) < 1``.
    """
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1], got {gamma}")
    A, Bm = (J.detach() for J in plant.linearize())
    Q, R = cost_weights(plant)
    n, m = plant.state_dim, plant.action_dim
    if K.shape[-2:] != (m, n):
        raise ValueError(f"K must have shape (*B, {m}, {n}), got {tuple(K.shape)}")
    K = K.detach().to(A.dtype)
    Acl = A + Bm @ K  # (*B, n, n)
    Qcl = Q.detach() + K.mT @ R.detach() @ K
    finite = torch.isfinite(Acl).flatten(-2).all(-1)  # a diverged actor's gains: no costate (and no LAPACK call)
    Acl_safe = torch.where(finite[..., None, None], Acl, torch.zeros_like(Acl))
    available = finite & (torch.linalg.eigvals(Acl_safe).abs().amax(-1) * gamma**0.5 < 1.0)
    # vec(P) = (I - gamma Acl^T kron Acl^T)^-1 vec(Qcl), row-major vec: (Acl^T P Acl)_ij = sum_kl Acl_ki Acl_lj P_kl
    kron = torch.einsum("...ki,...lj->...ijkl", Acl, Acl).reshape(*Acl.shape[:-2], n * n, n * n)
    eye = torch.eye(n * n, dtype=A.dtype, device=A.device)
    safe = torch.where(available.view(*available.shape, 1, 1), kron, torch.zeros_like(kron))
    P = torch.linalg.solve(eye - gamma * safe, Qcl.reshape(*Qcl.shape[:-2], n * n, 1)).reshape(Qcl.shape)
    P = 0.5 * (P + P.mT)
    return torch.where(available.view(*available.shape, 1, 1), P, torch.full_like(P, float("nan"))), available


@torch.no_grad()
def costate_accuracy(
    critic: Callable[[torch.Tensor], torch.Tensor],
    actor,
    plant: PlantModel,
    states: torch.Tensor,
    *,
    gamma: float,
    batch_shape: tuple[int, ...] = (),
) -> dict[str, torch.Tensor]:
    """How well ``critic``'s lambda matches the exact costate of ``actor``'s linearized closed loop.

    For each of the ``batch_shape`` runs: ``K`` is the actor's ``du/dx`` at the origin
    (``actor.input_jacobian``), the exact costate ``2 P x`` comes from :func:`closed_loop_costate`, and per
    state component ``j`` the learned ``lambda_j`` over ``states`` is regressed (least squares, with an
    intercept) on the exact one.

    Args:
        critic: ``x (S, *B, n) -> lambda (S, *B, n)`` (a :class:`~torchrl_kdhp.critics.KernelCritic` or
            :class:`~torchrl_kdhp.critics.MLPCritic` of ``batch_shape``).
        actor: has ``input_jacobian(x (*B, n)) -> (*B, m, n)`` (:class:`~torchrl_kdhp.actors.MLPActor`).
        plant (PlantModel): the model the learner uses.
        states (torch.Tensor): the states to compare on, ``(S, n)`` (e.g. the frozen test's initial states).
        gamma (float): discount in (0, 1].
        batch_shape (tuple of int): the runs' batch shape.

    Returns:
        ``slope`` and ``corr`` ``(*B, n)`` (NaN where the costate is not available), ``available`` ``(*B,)``,
        ``P`` ``(*B, n, n)``.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp import make_plant
        >>> from torchrl_kdhp.control import LQRPolicy
        >>> from torchrl_kdhp.control.costate import closed_loop_costate, costate_accuracy
        >>> plant = make_plant("cartpole")
        >>> K = -LQRPolicy(plant, R=1e-3).K  # u = K x
        >>> class Linear:  # stands in for an actor: du/dx = K everywhere
        ...     input_jacobian = staticmethod(lambda x: K)
        >>> P, ok = closed_loop_costate(plant, K, 0.95)
        >>> half = lambda x: x @ P.mT  # a critic that has learned half the exact costate 2 P x
        >>> x = 0.05 * torch.randn(20, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
        >>> out = costate_accuracy(half, Linear(), plant, x, gamma=0.95)
        >>> bool(ok), out["slope"].round(decimals=6).tolist(), out["corr"].round(decimals=6).tolist()
        (True, [0.5, 0.5, 0.5, 0.5], [1.0, 1.0, 1.0, 1.0])
    """
    n = plant.state_dim
    if states.ndim != 2 or states.shape[-1] != n:
        raise ValueError(f"states must have shape (S, {n}), got {tuple(states.shape)}")
    if states.shape[0] < 2:
        raise ValueError(f"states must hold at least 2 states for a slope and a correlation, got {states.shape[0]}")
    zero = torch.zeros(*batch_shape, n, dtype=states.dtype, device=states.device)
    K = actor.input_jacobian(zero)
    P, available = closed_loop_costate(plant, K, gamma)
    S = states.shape[0]
    x = states.reshape(S, *(1,) * len(batch_shape), n).expand(S, *batch_shape, n)
    true = 2.0 * (P.unsqueeze(0) @ x.unsqueeze(-1)).squeeze(-1)  # (S, *B, n)
    learned = critic(x).detach().to(true.dtype)
    dt, dl = true - true.mean(0), learned - learned.mean(0)
    cov, var_t, var_l = (dt * dl).mean(0), dt.pow(2).mean(0), dl.pow(2).mean(0)
    slope = cov / var_t
    corr = cov / (var_t * var_l).sqrt()
    return {"slope": slope, "corr": corr, "available": available, "P": P}
