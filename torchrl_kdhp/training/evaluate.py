"""Frozen-policy tests: the discounted cost J from fixed test states, balancing, cart drift."""
from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDict

from torchrl_kdhp._compile import call_compiled, compile_step
from torchrl_kdhp.envs import PendulumEnv

Policy = Callable[[torch.Tensor], torch.Tensor]


def horizon_for(gamma: float, tol: float = 1e-6) -> int:
    """The shortest horizon ``T`` with ``gamma^T < tol``: the rest of the discounted sum is negligible."""
    return 1 if gamma <= 0.0 else math.ceil(math.log(tol) / math.log(gamma))


def test_states(env: PendulumEnv, count: int, *, seed: int, zero_cart: bool = False) -> torch.Tensor:
    """``count`` initial states ``(count, n)`` drawn once from the plant's initial distribution with ``seed``.

    ``zero_cart=True`` sets the cart's position and velocity to 0 (``J_theta`` of the records: the angle alone).
    """
    x0 = env.plant.sample_initial_state((count,), generator=torch.Generator(device=env.device).manual_seed(seed))
    if zero_cart:
        x0[:, [env.plant.position_index, env.plant.velocity_index]] = 0.0
    return x0


def frozen_steps(env: PendulumEnv, policy: Policy, x0: torch.Tensor, *, steps: int, seed: int = 0):
    """Run ``policy`` frozen from ``x0 (S, *B, n)`` for up to ``steps`` steps, no resets; yield ``(x, u, x_next)``.

    ``x`` and ``x_next`` are the (true) states before and after the step, ``u`` the clipped action, each
    ``(S, *B, ·)``. On a nominal env the loop integrates ``env.plant`` directly. On an emulated real plant
    (an env with a ``true_plant``, :class:`~torchrl_kdhp.envs.real.RealPendulumEnv`) it runs a fresh replica of
    that rig (:meth:`~torchrl_kdhp.envs.real.RealPendulumEnv.replica`, compiled when the env's dynamics are),
    one element per start state and run, stepped by its tensors alone
    (:meth:`~torchrl_kdhp.envs.real.RealPendulumEnv.advance`): the policy sees the measured state, the
    yielded states are the hidden true ones. A caller may stop early (``break``).

    On a rig, start state ``s`` (``x0[s]``) runs with the noise stream seeded ``seed + s`` for every run
    ``b`` of ``B``: each run's test is the one it would get alone, or batched with any other runs (and an
    off-policy baseline's check of one policy, ``B = ()``, meets the same noise).
    """
    shape, n = x0.shape[:-1], x0.shape[-1]
    if not hasattr(env, "true_plant"):
        x = x0
        for _ in range(steps):
            u = policy(x).clamp(-env.action_bound, env.action_bound)
            x_next = env.plant(x, u)
            yield x, u, x_next
            x = x_next
        return
    N = shape.numel()
    rig = env.replica([N], max_steps=steps + 1)
    per_state = N // shape[0] if len(shape) else 1  # elements (runs) per start state: x0's flat order is (S, *B)
    rig.seed_elements([seed + i // per_state for i in range(N)])
    td = rig.reset(TensorDict(observation=x0.reshape(N, n), batch_size=[N]), set_state=True)
    x, obs = td["true_state"], td["observation"]
    for _ in range(steps):
        u = policy(obs.reshape(*shape, n)).reshape(N, -1).clamp(-env.action_bound, env.action_bound)
        x_next, obs = rig.advance(u)
        yield x.reshape(*shape, n), u.reshape(*shape, -1), x_next.reshape(*shape, n)
        x = x_next


class CompiledFrozenStep:
    """One step of a frozen rollout on a nominal env (not a rig), ``(policy, x) -> (u, x_next, cost, failed)``: the
    policy's action clipped to the env's bound, the plant's step, its cost ``c(x, u)`` and the failure test of
    ``x_next`` (the env's own transition, :meth:`~torchrl_kdhp.envs.PendulumEnv._dynamics`), as one compiled function
    (:func:`~torchrl_kdhp._compile.compile_step`; eager, with a warning, if compiling fails). Its sizes (the states,
    a batched actor's runs) turn symbolic at their first change, so an experiment's frozen tests of any number of
    runs share two graphs; about 50 against 250 us a step for 20 states of 10 runs eagerly (one thread).

    The compiled function keeps guards on the tensors it reads (the policy's parameters among them), not on the
    module itself: use one for policies of one kind, e.g. an experiment's actors (:class:`FrozenTest` tests its
    fixed controllers eagerly). Rounding differs from the eager rollout's in the last bits: J within 4e-16 relative
    in Table III's KDHP runs, more where a rollout amplifies them (1.5e-4 in one of its DHP runs)."""

    def __init__(self, env: PendulumEnv) -> None:
        if hasattr(env, "true_plant"):
            raise ValueError("CompiledFrozenStep steps a nominal env's plant; a rig's frozen rollout runs its replica")
        self.env = env
        self._compiled = compile_step(self._step)

    def _step(self, policy: Policy, x: torch.Tensor):
        u = policy(x).clamp(-self.env.action_bound, self.env.action_bound)
        return (u, *self.env._dynamics(x, u))

    def __call__(self, policy: Policy, x: torch.Tensor):
        return call_compiled(self, "_compiled", self._step, policy, x, key=tuple(x.shape))


def _costed_steps(env: PendulumEnv, policy: Policy, x0: torch.Tensor, steps: int, seed: int, step: CompiledFrozenStep | None,
                  cost: bool = True):
    """:func:`frozen_steps` with each step's cost ``c(x, u)`` (None without ``cost``, eagerly) and whether ``x_next``
    failed: ``(x, u, x_next, cost, failed)``; through ``step`` on a nominal env where given."""
    if step is None or hasattr(env, "true_plant"):
        for x, u, x_next in frozen_steps(env, policy, x0, steps=steps, seed=seed):
            yield x, u, x_next, env.plant.cost(x, u) if cost else None, env.failed(x_next)
        return
    x = x0.contiguous()  # the test states as a batch's rollout holds them (not an expanded view): one stride for every step
    for _ in range(steps):
        u, x_next, c, failed = step(policy, x)
        yield x, u, x_next, c, failed
        x = x_next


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
    step: CompiledFrozenStep | None = None,
) -> dict[str, torch.Tensor]:
    """Run ``policy`` frozen from ``x0 (S, *B, n)`` for ``steps`` steps, no resets (:func:`frozen_steps`).

    On an emulated real plant the policy sees the measured state; the cost and the limits are read on
    the hidden true state, start state ``s`` with the noise stream seeded ``seed + s`` for every run.

    Returns, each ``(S, *B)``: ``J`` the discounted cost ``sum_t gamma^t c_t`` over the horizon,
    ``failed`` whether the state ever left the env's limits, ``drift`` the largest ``|x|`` of the cart.
    The action is clipped to the env's bound, as the env does. ``return_states=True`` adds ``states``
    ``(S, *B, steps + 1, n)``, the (true) state trajectory, and ``actions`` ``(S, *B, steps, m)``. ``step``: the
    steps through a :class:`CompiledFrozenStep` of ``env`` (a nominal env; on a rig it is not used).
    """
    pos = env.plant.position_index
    J = torch.zeros(x0.shape[:-1], dtype=x0.dtype, device=x0.device)
    failed = torch.zeros_like(J, dtype=torch.bool)
    drift, states, actions = x0[..., pos].abs(), [x0], []  # a rig's true state starts at x0 (set_state)
    discount = 1.0
    for x, u, x_next, cost, failed_next in _costed_steps(env, policy, x0, steps, seed, step):
        J += discount * cost
        failed |= failed_next
        drift = torch.maximum(drift, x_next[..., pos].abs())
        discount *= gamma
        if return_states:
            states.append(x_next)
            actions.append(u)
    out = {"J": J, "failed": failed, "drift": drift}
    if return_states:
        out.update(states=torch.stack(states, dim=-2), actions=torch.stack(actions, dim=-2))
    return out


@torch.no_grad()
def steps_balanced(env: PendulumEnv, policy: Policy, x0: torch.Tensor, steps: int, *, seed: int = 0,
                   step: CompiledFrozenStep | None = None) -> torch.Tensor:
    """Steps each of ``x0 (S, n)`` stays within ``env``'s limits under ``policy``, at most ``steps``: ``(S,)``.

    The same frozen rollout as :func:`rollout_cost` (on a rig, its true state; ``step``: its), stopped as soon as
    every state has failed, so checking a policy that does not balance is cheap.
    """
    alive = torch.ones(x0.shape[:-1], dtype=torch.bool, device=x0.device)
    survived = torch.zeros(x0.shape[:-1], dtype=torch.int64, device=x0.device)
    for *_, failed in _costed_steps(env, policy, x0, steps, seed, step, cost=False):
        alive &= ~failed
        if not bool(alive.any()):
            break
        survived += alive
    return survived


@torch.no_grad()
def balances_all(env: PendulumEnv, policy: Policy, x0: torch.Tensor, steps: int, *, seed: int = 0,
                 step: CompiledFrozenStep | None = None) -> torch.Tensor:
    """Whether ``policy`` keeps every one of the start states ``x0 (S, *B, n)`` within ``env``'s limits for
    ``steps`` steps, for each of ``B``: bool ``(*B,)``. The same frozen rollout as :func:`steps_balanced`
    (``(steps_balanced(...) >= steps).all(0)``; ``step``: its), stopped as soon as every run has lost a state, so
    checking policies that do not meet it costs the steps to their first failures only."""
    ok = torch.ones(x0.shape[1:-1], dtype=torch.bool, device=x0.device)
    for *_, failed in _costed_steps(env, policy, x0, steps, seed, step, cost=False):
        ok &= ~failed.any(0)
        if not bool(ok.any()):
            break
    return ok


def per_run(states: torch.Tensor, batch_shape: tuple[int, ...]) -> torch.Tensor:
    """Test states ``(S, n)`` for a policy batched over ``batch_shape`` runs: ``(S, *batch_shape, n)``, a view."""
    S, n = states.shape
    return states.reshape(S, *(1,) * len(batch_shape), n).expand(S, *batch_shape, n)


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
    step: CompiledFrozenStep | None = None,
) -> dict[str, torch.Tensor]:
    """The frozen-policy record (README, "Training from the command line") of ``batch_shape`` runs, each
    ``(*batch_shape,)``.

    ``J``: mean over ``states (S, n)`` of the discounted cost (``balance_steps`` must reach
    :func:`horizon_for` ``(gamma)``, past which the discounted tail is below 1e-6 of the first cost);
    ``J_theta``: the same from ``states_theta`` (cart at rest at 0); ``balanced``: the fraction of ``states``
    from which the policy stays within the limits for ``balance_steps`` steps; ``drift``: the largest cart
    ``|x|`` over those steps, mean over states. ``step``: :func:`rollout_cost`'s.
    """
    T = horizon_for(gamma)
    if balance_steps < T:
        raise ValueError(f"balance_steps must be >= {T} (gamma^T < 1e-6 for gamma={gamma}), got {balance_steps}")
    long = rollout_cost(env, policy, per_run(states, batch_shape), gamma=gamma, steps=balance_steps, seed=seed, step=step)
    J_theta = rollout_cost(env, policy, per_run(states_theta, batch_shape), gamma=gamma, steps=T, seed=seed, step=step)["J"].mean(0)
    return {
        "J": long["J"].mean(0),
        "J_theta": J_theta,
        "balanced": (~long["failed"]).to(J_theta.dtype).mean(0),
        "drift": long["drift"].mean(0),
    }
