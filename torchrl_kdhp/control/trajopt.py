"""The optimal discounted cost J_opt from given initial states, by trajectory optimization through the plant."""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from torchrl_kdhp.plants import PlantModel
from torchrl_kdhp.validation import positive


@dataclass
class OptimalControl:
    """What :func:`optimal_cost` found, per initial state.

    Attributes:
        J (Tensor): ``(S,)`` the discounted cost ``sum_{t<T} gamma^t c(x_t, u_t)`` of ``actions``.
        actions (Tensor): ``(S, T, m)`` the optimized control sequence, within the action bound.
        states (Tensor): ``(S, T + 1, n)`` the trajectory it produces from ``x0``.
        J_init (Tensor): ``(S,)`` the cost of the warm start: the feedback policy in closed loop, its
            saturated actions pulled in to 0.995 of the bound.
        iterations (int): iLQR iterations used (the most any state needed).
    """

    J: torch.Tensor
    actions: torch.Tensor
    states: torch.Tensor
    J_init: torch.Tensor
    iterations: int


def _rollout(plant, x0, control, T, gamma):
    """Roll out ``u_t = control(t, x_t)`` for ``T`` steps from ``x0 (S, n)``: ``J (S,)`` (the discounted cost
    ``sum_{t<T} gamma^t c(x_t, u_t)``), ``actions (S, T, m)`` and ``states (S, T + 1, n)``."""
    x, J, actions, states = x0, x0.new_zeros(x0.shape[:-1]), [], [x0]
    for t in range(T):
        u = control(t, x)
        J = J + gamma**t * plant.cost(x, u)
        x = plant(x, u)
        actions.append(u)
        states.append(x)
    return J, torch.stack(actions, dim=-2), torch.stack(states, dim=-2)


def discounted_cost(plant: PlantModel, x0: torch.Tensor, actions: torch.Tensor, gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(J (S,), states (S, T + 1, n))`` of the open-loop sequence ``actions (S, T, m)`` from ``x0 (S, n)``."""
    J, _, states = _rollout(plant, x0, lambda t, x: actions[..., t, :], actions.shape[-2], gamma)
    return J, states


def _closed_loop(plant, x0, feedback, bound, gamma, T):
    """The rollout of ``u_t = pi(x_t)``, pulled in to 0.995 of the bound, for ``T`` steps (see :func:`_rollout`)."""
    return _rollout(plant, x0, lambda t, x: feedback(x).clamp(-0.995 * bound, 0.995 * bound), T, gamma)


def _backward_pass(F, G, cx, cu, Q2, R2, u, bound, gamma, mu):
    """One discounted, control-limited iLQR backward pass (Tassa, Mansard & Todorov, "Control-limited
    differential dynamic programming", ICRA 2014, for one action; per component for more).

    ``F (S, T, n, n)``, ``G (S, T, n, m)``, ``cx (S, T, n)``, ``cu (S, T, m)``: the model and cost derivatives
    along the current trajectory; ``Q2 = 2Q``, ``R2 = 2R`` the cost Hessians; ``mu (S,)`` the regularization
    added to ``Q_uu``. Returns the feedforward ``k (S, T, m)`` (within the bound around ``u``) and the gains
    ``K (S, T, m, n)`` (zero on a clamped component)."""
    S, T, n, m = G.shape
    Vx = cx.new_zeros(S, n)
    Vxx = cx.new_zeros(S, n, n)
    eye = torch.eye(m, dtype=cx.dtype, device=cx.device)
    k = cx.new_zeros(S, T, m)
    K = cx.new_zeros(S, T, m, n)
    for t in reversed(range(T)):
        Ft, Gt = F[:, t], G[:, t]
        Qx = cx[:, t] + gamma * (Ft.mT @ Vx[..., None])[..., 0]
        Qu = cu[:, t] + gamma * (Gt.mT @ Vx[..., None])[..., 0]
        VG = Vxx @ Gt
        Qxx = Q2 + gamma * Ft.mT @ Vxx @ Ft
        Quu = R2 + gamma * Gt.mT @ VG
        Qux = gamma * VG.mT @ Ft
        H = Quu + mu[:, None, None] * eye
        step = -torch.linalg.solve(H, Qu[..., None])[..., 0]
        lo, hi = -bound - u[:, t], bound - u[:, t]
        kt = torch.minimum(torch.maximum(step, lo), hi)
        free = (step > lo) & (step < hi)  # a clamped component gets no feedback: it stays on the bound
        Kt = torch.where(free[..., None], -torch.linalg.solve(H, Qux), 0.0)
        k[:, t], K[:, t] = kt, Kt
        # the value's expansion under the new local policy du = k + K dx
        Vx = Qx + (Kt.mT @ (Quu @ kt[..., None] + Qu[..., None]))[..., 0] + (Qux.mT @ kt[..., None])[..., 0]
        Vxx = Qxx + Kt.mT @ Quu @ Kt + Kt.mT @ Qux + Qux.mT @ Kt
        Vxx = 0.5 * (Vxx + Vxx.mT)
    return k, K


def _forward_pass(plant, x0, states, actions, k, K, alpha, bound, gamma):
    """The new trajectory under ``u_t = clip(u_t + alpha k_t + K_t (x'_t - x_t))``: ``J (S,)``, actions, states."""

    def control(t, x):
        du = alpha[:, None] * k[:, t] + (K[:, t] @ (x - states[:, t])[..., None])[..., 0]
        return (actions[:, t] + du).clamp(-bound, bound)

    return _rollout(plant, x0, control, actions.shape[-2], gamma)


@torch.no_grad()
def refine_optimal_control(
    plant: PlantModel,
    x0: torch.Tensor,
    actions: torch.Tensor,
    *,
    gamma: float,
    action_bound: float,
    max_iter: int = 200,
    rtol: float = 1e-12,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Polish control sequences ``actions (S, T, m)`` from ``x0 (S, n)`` to a local optimum of the discounted
    cost within ``|u| <= action_bound``, by control-limited iLQR (Gauss-Newton DDP) batched over states.

    Each iteration linearizes the plant along the current trajectories (:meth:`PlantModel.derivatives`),
    runs the discounted backward pass with the action bound (a component whose Newton step would cross the
    bound is held on it and gets no feedback) and a forward pass with feedback, trying step sizes 1, 1/2,
    ..., 1/2^10 and keeping per state the first that lowers the cost (else the regularization of ``Q_uu``
    grows tenfold). A state stops when an accepted step lowers its cost by less than ``rtol`` of it.
    Unlike gradient methods on a saturating parametrization, the bound is handled exactly, so actions that
    sit on it (the optimal control chatters at ``|u| = action_bound`` from larger states) are optimal, not
    stalled. Returns ``(J (S,), actions, states (S, T + 1, n), iterations)``; never a higher cost than the
    input's."""
    bound = positive("action_bound", action_bound)
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1), got {gamma}")
    n, m = plant.state_dim, plant.action_dim
    if x0.ndim != 2 or x0.shape[-1] != n or actions.ndim != 3 or actions.shape[::2] != (x0.shape[0], m):
        raise ValueError(
            f"x0 must have shape (S, {n}) and actions (S, T, {m}), got {tuple(x0.shape)} and {tuple(actions.shape)}"
        )
    if max_iter < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    S, T, _ = actions.shape
    dev = x0.device
    actions = actions.detach().clamp(-bound, bound)
    J, states = discounted_cost(plant, x0, actions, gamma)
    Q2 = 2 * plant.Q.to(x0.dtype)
    R2 = 2 * plant.R.to(x0.dtype)
    mu_min = 1e-7  # a floor on Q_uu's damping (the cost has R = 0: undamped Newton steps overshoot)
    mu = torch.full((S,), mu_min, dtype=x0.dtype, device=dev)
    active = torch.ones(S, dtype=torch.bool, device=dev)
    it = 0
    for it in range(1, max_iter + 1):
        F, G, cx, cu = plant.derivatives(states[:, :-1].reshape(S * T, n), actions.reshape(S * T, m))
        F, G = F.reshape(S, T, n, n), G.reshape(S, T, n, m)
        k, K = _backward_pass(F, G, cx.reshape(S, T, n), cu.reshape(S, T, m), Q2, R2, actions, bound, gamma, mu)
        accepted = torch.zeros(S, dtype=torch.bool, device=dev)
        alpha = torch.ones(S, dtype=x0.dtype, device=dev)
        new_J, new_u, new_x = J.clone(), actions.clone(), states.clone()
        for _ in range(11):
            trial_J, trial_u, trial_x = _forward_pass(plant, x0, states, actions, k, K, alpha, bound, gamma)
            better = active & ~accepted & (trial_J < J)
            new_J = torch.where(better, trial_J, new_J)
            new_u = torch.where(better[:, None, None], trial_u, new_u)
            new_x = torch.where(better[:, None, None], trial_x, new_x)
            accepted |= better
            if bool((accepted | ~active).all()):
                break
            alpha = torch.where(accepted, alpha, 0.5 * alpha)
        gain = J - new_J
        mu = torch.where(accepted, (mu / 10).clamp_min(mu_min), mu * 10)
        converged = accepted & (gain <= rtol * J.abs())
        stalled = ~accepted & (mu > 1e6)
        J, actions, states = new_J, new_u, new_x
        active &= ~(converged | stalled)
        if not bool(active.any()):
            break
    return J, actions, states, it


def optimal_cost(
    plant: PlantModel,
    x0: torch.Tensor,
    *,
    gamma: float,
    action_bound: float,
    feedback: Callable[[torch.Tensor], torch.Tensor],
    horizon: int | None = None,
    max_iter: int = 200,
    rtol: float = 1e-12,
) -> OptimalControl:
    """The minimum over control sequences ``|u_t| <= action_bound`` of the discounted cost from each state of ``x0``.

    Trajectory optimization through the differentiable plant: control-limited iLQR
    (:func:`refine_optimal_control`) from the closed loop of a stabilizing ``feedback`` ``pi`` (its
    saturated actions pulled in to 0.995 of the bound), batched over the states. The feedback gains of
    each iteration's forward pass keep the rollouts of the unstable plant well conditioned, where
    open-loop shooting is hopeless (a control's effect grows like the unstable pole over the horizon), and
    the bound is handled exactly (the optimal control sits on it from larger states). The horizon defaults
    to the shortest ``T`` with ``gamma^T < 1e-6``, past which the discounted tail of a bounded cost is
    negligible. No state limits are imposed, so ``J`` bounds from below the cost of any policy within the
    action bound, up to the optimizer's accuracy (a local minimum; never more than the warm start's cost).
    Checked against CasADi + IPOPT on the same RK4 step (tests/test_trajopt.py).

    Args:
        plant (PlantModel): the model ``x' = f(x, u)`` with its stage cost.
        x0 (Tensor): ``(S, n)`` initial states.

    Keyword Args:
        gamma (float): discount in (0, 1).
        action_bound (float): ``> 0``.
        feedback (callable): differentiable state ``(S, n)`` -> action ``(S, m)`` that stabilizes the plant,
            e.g. ``LQRPolicy(plant).module``.
        horizon (int | None): ``T``; default from ``gamma`` (above).
        max_iter (int): iLQR iterations at most. Default 200.
        rtol (float): a state stops when an iteration lowers its cost by less than this fraction.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp import make_plant
        >>> from torchrl_kdhp.control import LQRPolicy, optimal_cost
        >>> plant = make_plant("cartpole")
        >>> x0 = plant.sample_initial_state((2,), generator=torch.Generator().manual_seed(0))
        >>> lqr = LQRPolicy(plant, R=1e-6, action_bound=10.0)
        >>> opt = optimal_cost(plant, x0, gamma=0.95, action_bound=10.0, feedback=lqr.module, max_iter=5)
        >>> bool((opt.J <= opt.J_init).all())
        True
    """
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1), got {gamma}")
    bound = positive("action_bound", action_bound)
    if x0.ndim != 2 or x0.shape[-1] != plant.state_dim:
        raise ValueError(f"x0 must have shape (S, {plant.state_dim}), got {tuple(x0.shape)}")
    T = math.ceil(math.log(1e-6) / math.log(gamma)) if horizon is None else int(horizon)
    if T < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    if max_iter < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    x0 = x0.detach()
    with torch.no_grad():
        J_init, actions, _ = _closed_loop(plant, x0, feedback, bound, gamma, T)
        J, actions, states, iterations = refine_optimal_control(
            plant, x0, actions, gamma=gamma, action_bound=bound, max_iter=max_iter, rtol=rtol
        )
    return OptimalControl(J=J, actions=actions, states=states, J_init=J_init, iterations=iterations)
