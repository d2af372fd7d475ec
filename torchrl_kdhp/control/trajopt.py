"""The optimal discounted cost J_opt from given initial states, by trajectory optimization through the plant."""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from torchrl_kdhp.plants import PlantModel
from torchrl_kdhp.plants.model import check_positive


@dataclass
class OptimalControl:
    """What :func:`optimal_cost` found, per initial state.

    Attributes:
        J (Tensor): ``(S,)`` the discounted cost ``sum_{t<T} gamma^t c(x_t, u_t)`` of ``actions``.
        actions (Tensor): ``(S, T, m)`` the optimized control sequence, within the action bound.
        states (Tensor): ``(S, T + 1, n)`` the trajectory it produces from ``x0``.
        J_init (Tensor): ``(S,)`` the cost of the warm start: the feedback policy in closed loop, its
            saturated actions pulled in to 0.995 of the bound.
        iterations (int): L-BFGS iterations used.
    """

    J: torch.Tensor
    actions: torch.Tensor
    states: torch.Tensor
    J_init: torch.Tensor
    iterations: int


def discounted_cost(plant: PlantModel, x0: torch.Tensor, actions: torch.Tensor, gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(J (S,), states (S, T + 1, n))`` of the open-loop sequence ``actions (S, T, m)`` from ``x0 (S, n)``."""
    x, J, states = x0, x0.new_zeros(x0.shape[:-1]), [x0]
    for t in range(actions.shape[-2]):
        u = actions[..., t, :]
        J = J + gamma**t * plant.cost(x, u)
        x = plant(x, u)
        states.append(x)
    return J, torch.stack(states, dim=-2)


def _closed_loop(plant, x0, v, feedback, bound, gamma):
    """Roll out ``u_t = bound * tanh(atanh(pi(x_t) / bound) + v_t)``: ``J (S,)``, ``actions (S, T, m)``,
    ``states (S, T + 1, n)``; the same arithmetic as :func:`discounted_cost` of those actions."""
    x, J, actions, states = x0, x0.new_zeros(x0.shape[:-1]), [], [x0]
    for t in range(v.shape[-2]):
        base = torch.atanh((feedback(x) / bound).clamp(-0.995, 0.995))  # off tanh's flat tails
        u = bound * torch.tanh(base + v[..., t, :])
        J = J + gamma**t * plant.cost(x, u)
        x = plant(x, u)
        actions.append(u)
        states.append(x)
    return J, torch.stack(actions, dim=-2), torch.stack(states, dim=-2)


def optimal_cost(
    plant: PlantModel,
    x0: torch.Tensor,
    *,
    gamma: float,
    action_bound: float,
    feedback: Callable[[torch.Tensor], torch.Tensor],
    horizon: int | None = None,
    max_iter: int = 500,
    tolerance_grad: float = 1e-9,
) -> OptimalControl:
    """The minimum over control sequences ``|u_t| < action_bound`` of the discounted cost from each state of ``x0``.

    Trajectory optimization through the differentiable plant. Open-loop shooting on an unstable plant is
    hopelessly ill-conditioned (a control's effect grows like the unstable pole over the horizon), so the
    sequence is parametrized around a stabilizing ``feedback`` ``pi``: ``u_t = bound * tanh(atanh(pi(x_t) /
    bound) + v_t)`` along the trajectory it produces. Every sequence within the bound has exactly one such
    ``v``, so the optimum over ``v`` is the optimum over control sequences; ``v = 0`` is the warm start
    (``pi`` itself, its saturated actions pulled in to 0.995 of the bound). L-BFGS with a strong-Wolfe line
    search minimizes the sum over states of ``J / J_init`` (each state weighs alike; tolerances are
    relative). The horizon defaults to the shortest ``T`` with ``gamma^T < 1e-6``, past which the discounted
    tail of a bounded cost is negligible. No state limits are imposed, so ``J`` bounds from below the cost of
    any policy within the action bound, up to the optimizer's accuracy (a local minimum; never more than the
    warm start's cost).

    Args:
        plant (PlantModel): the model ``x' = f(x, u)`` with its stage cost.
        x0 (Tensor): ``(S, n)`` initial states.

    Keyword Args:
        gamma (float): discount in (0, 1).
        action_bound (float): ``> 0``.
        feedback (callable): differentiable state ``(S, n)`` -> action ``(S, m)`` that stabilizes the plant,
            e.g. ``LQRPolicy(plant).module``.
        horizon (int | None): ``T``; default from ``gamma`` (above).
        max_iter (int): L-BFGS iterations at most. Default 500.
        tolerance_grad (float): stop when the largest gradient entry of the relative objective is below it.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp import make_plant
        >>> from torchrl_kdhp.control import LQRPolicy, optimal_cost
        >>> plant = make_plant("cartpole")
        >>> x0 = plant.sample_initial_state((2,), generator=torch.Generator().manual_seed(0))
        >>> lqr = LQRPolicy(plant, R=1e-6, action_bound=10.0)
        >>> opt = optimal_cost(plant, x0, gamma=0.95, action_bound=10.0, feedback=lqr.module, max_iter=20)
        >>> bool((opt.J <= opt.J_init).all())
        True
    """
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1), got {gamma}")
    bound = check_positive("action_bound", action_bound)
    if x0.ndim != 2 or x0.shape[-1] != plant.state_dim:
        raise ValueError(f"x0 must have shape (S, {plant.state_dim}), got {tuple(x0.shape)}")
    T = math.ceil(math.log(1e-6) / math.log(gamma)) if horizon is None else int(horizon)
    if T < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    x0 = x0.detach()
    v = x0.new_zeros(x0.shape[0], T, plant.action_dim, requires_grad=True)
    with torch.no_grad():
        J_init = _closed_loop(plant, x0, v, feedback, bound, gamma)[0]
    scale = J_init.clamp_min(torch.finfo(J_init.dtype).tiny)
    opt = torch.optim.LBFGS(
        [v], lr=1.0, max_iter=max_iter, history_size=50, line_search_fn="strong_wolfe",
        tolerance_grad=tolerance_grad, tolerance_change=1e-15,
    )  # fmt: skip

    def closure() -> torch.Tensor:
        opt.zero_grad()
        J = _closed_loop(plant, x0, v, feedback, bound, gamma)[0]
        loss = (J / scale).sum()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        J, actions, states = _closed_loop(plant, x0, v, feedback, bound, gamma)
        worse = J > J_init  # never report more than the warm start
        if bool(worse.any()):
            J, actions, states = _closed_loop(plant, x0, torch.where(worse[:, None, None], 0.0, v), feedback, bound, gamma)
    return OptimalControl(J=J, actions=actions, states=states, J_init=J_init, iterations=int(opt.state[v].get("n_iter", 0)))
