"""Frozen-policy tests: the discounted cost J from fixed test states, balancing, cart drift."""
from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from torchrl_kdhp.envs import PendulumEnv
from torchrl_kdhp.envs.real import RealPendulumEnv

Policy = Callable[[torch.Tensor], torch.Tensor]


def horizon_for(gamma: float, tol: float = 1e-6) -> int:
    """The shortest horizon ``T`` with ``gamma^T < tol``: the rest of the discounted sum is negligible."""
    return 1 if gamma <= 0.0 else math.ceil(math.log(tol) / math.log(gamma))


def test_states(env: PendulumEnv, count: int, *, seed: int, zero_cart: bool = False) -> torch.Tensor:
    """``count`` initial states ``(count, n)`` drawn once from the plant's initial distribution with ``seed``.

    ``zero_cart=True`` sets the cart's position and velocity to 0 (DESIGN's ``J_theta``: the angle alone).
    """
    x0 = env.plant.sample_initial_state((count,), generator=torch.Generator(device=env.device).manual_seed(seed))
    if zero_cart:
        x0[:, [env.plant.position_index, env.plant.velocity_index]] = 0.0
    return x0


@torch.no_grad()
def rollout_cost(
    env: PendulumEnv,
    policy: Policy,
    x0: torch.Tensor,
    *,
    gamma: float,
    steps: int,
    seed: int = 0,
    return_states: bool = False,
) -> dict[str, torch.Tensor]:
    """Run ``policy`` frozen from ``x0 (S, *B, n)`` for ``steps`` steps, no resets.

    On a nominal env the rollout integrates ``env.plant`` directly. On an emulated real plant (an env
    with a ``true_plant``, :class:`~torchrl_kdhp.envs.real.RealPendulumEnv`) it runs a fresh copy of that
    rig, one element per start state seeded ``seed + i``: the policy sees the measured state, the cost and
    the limits are read on the hidden true state.

    Returns, each ``(S, *B)``: ``J`` the discounted cost ``sum_t gamma^t c_t`` over the horizon,
    ``failed`` whether the state ever left the env's limits, ``drift`` the largest ``|x|`` of the cart.
    The action is clipped to the env's bound, as the env does. ``return_states=True`` adds ``states``
    ``(S, *B, steps + 1, n)``, the (true) state trajectory, and ``actions`` ``(S, *B, steps, m)``.
    """
    if hasattr(env, "true_plant"):
        return _rig_rollout(env, policy, x0, gamma=gamma, steps=steps, seed=seed, return_states=return_states)
    plant, x = env.plant, x0
    states, actions = [x], []
    J = torch.zeros(x.shape[:-1], dtype=x.dtype, device=x.device)
    failed = torch.zeros_like(J, dtype=torch.bool)
    drift = x[..., plant.position_index].abs()
    discount = 1.0
    for _ in range(steps):
        u = policy(x).clamp(-env.action_bound, env.action_bound)
        J += discount * plant.cost(x, u)
        x = plant(x, u)
        failed |= env.failed(x)
        drift = torch.maximum(drift, x[..., plant.position_index].abs())
        discount *= gamma
        if return_states:
            states.append(x)
            actions.append(u)
    out = {"J": J, "failed": failed, "drift": drift}
    if return_states:
        out.update(states=torch.stack(states, dim=-2), actions=torch.stack(actions, dim=-2))
    return out


def _rig_rollout(
    env: RealPendulumEnv, policy: Policy, x0: torch.Tensor, *, gamma: float, steps: int, seed: int, return_states: bool
) -> dict[str, torch.Tensor]:
    shape, n = x0.shape[:-1], x0.shape[-1]
    N = shape.numel()
    rig = RealPendulumEnv(
        env.plant, imperfections=env.imperfections, batch_size=[N], action_bound=env.action_bound,
        theta_limit=env.theta_limit, x_limit=env.x_limit, max_steps=steps + 1, dtype=env.dtype, device=env.device,
    )  # fmt: skip
    rig.seed_elements([seed + i for i in range(N)])
    td = rig.reset(TensorDict(observation=x0.reshape(N, n), batch_size=[N]), set_state=True)
    plant, pos = env.plant, env.plant.position_index
    J = torch.zeros(N, dtype=x0.dtype, device=x0.device)
    failed = torch.zeros_like(J, dtype=torch.bool)
    drift = td["true_state"][:, pos].abs()
    discount = 1.0
    states, actions = [td["true_state"]], []
    for _ in range(steps):
        u = policy(td["observation"].reshape(*shape, n)).reshape(N, -1).clamp(-env.action_bound, env.action_bound)
        J += discount * plant.cost(td["true_state"], u)
        td = step_mdp(rig.step(td.set("action", u)))
        failed |= env.failed(td["true_state"])
        drift = torch.maximum(drift, td["true_state"][:, pos].abs())
        discount *= gamma
        if return_states:
            states.append(td["true_state"])
            actions.append(u)
    out = {"J": J.reshape(shape), "failed": failed.reshape(shape), "drift": drift.reshape(shape)}
    if return_states:
        out.update(
            states=torch.stack(states, dim=-2).reshape(*shape, steps + 1, n),
            actions=torch.stack(actions, dim=-2).reshape(*shape, steps, -1),
        )
    return out


def evaluate_policy(
    env: PendulumEnv,
    policy: Policy,
    *,
    batch_shape: tuple[int, ...],
    gamma: float,
    states: torch.Tensor,
    states_theta: torch.Tensor,
    balance_steps: int,
    seed: int = 0,
) -> dict[str, torch.Tensor]:
    """The frozen-policy record of DESIGN.md for each of ``batch_shape`` runs, each ``(*batch_shape,)``.

    ``J``: mean over ``states (S, n)`` of the discounted cost (``balance_steps`` must reach
    :func:`horizon_for` ``(gamma)``, past which the discounted tail is below 1e-6 of the first cost);
    ``J_theta``: the same from ``states_theta`` (cart at rest at 0); ``balanced``: the fraction of ``states``
    from which the policy stays within the limits for ``balance_steps`` steps; ``drift``: the largest cart
    ``|x|`` over those steps, mean over states.
    """
    T = horizon_for(gamma)
    if balance_steps < T:
        raise ValueError(f"balance_steps must be >= {T} (gamma^T < 1e-6 for gamma={gamma}), got {balance_steps}")
    expand = lambda s: s.reshape(s.shape[0], *(1,) * len(batch_shape), s.shape[-1]).expand(
        s.shape[0], *batch_shape, s.shape[-1]
    )
    long = rollout_cost(env, policy, expand(states), gamma=gamma, steps=balance_steps, seed=seed)
    J_theta = rollout_cost(env, policy, expand(states_theta), gamma=gamma, steps=T, seed=seed)["J"].mean(0)
    return {
        "J": long["J"].mean(0),
        "J_theta": J_theta,
        "balanced": (~long["failed"]).to(J_theta.dtype).mean(0),
        "drift": long["drift"].mean(0),
    }
