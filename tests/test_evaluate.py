"""Frozen-policy evaluation: the horizon, the nominal rollout, and the emulated rig's rollout."""
from __future__ import annotations

import math

import torch

from torchrl_kdhp import make_env
from torchrl_kdhp.control import LQRPolicy
from torchrl_kdhp.envs.real import Imperfections
from torchrl_kdhp.training import evaluate as ev
from torchrl_kdhp.training import evaluate_policy, horizon_for
from torchrl_kdhp.training.evaluate import rollout_cost


def test_horizon_reaches_the_tolerance():
    T = horizon_for(0.95)
    assert 0.95**T < 1e-6 <= 0.95 ** (T - 1)


def test_nominal_rollout_cost_is_the_discounted_sum():
    env = make_env("cartpole", batch_size=[1], seed=0)
    lqr = LQRPolicy(env.plant, R=1e-3, action_bound=env.action_bound)
    x0 = ev.test_states(env, 3, seed=1)
    out = rollout_cost(env, lqr.module, x0, gamma=0.9, steps=50)
    x, J = x0.clone(), torch.zeros(3, dtype=x0.dtype)
    for t in range(50):  # the same sum, written out
        u = lqr.module(x)
        J += 0.9**t * env.plant.cost(x, u)
        x = env.plant(x, u)
    torch.testing.assert_close(out["J"], J)


def test_rig_with_everything_off_evaluates_like_the_nominal_plant():
    nominal = make_env("cartpole", batch_size=[1], seed=0)
    rig = make_env("cartpole_real", batch_size=[1], seed=0, real=Imperfections())
    lqr = LQRPolicy(nominal.plant, R=1e-6, action_bound=nominal.action_bound)
    states = ev.test_states(nominal, 4, seed=2)
    theta = ev.test_states(nominal, 4, seed=2, zero_cart=True)
    kw = dict(batch_shape=(), gamma=0.95, states=states, states_theta=theta, balance_steps=300)
    a, b = evaluate_policy(nominal, lqr.module, **kw), evaluate_policy(rig, lqr.module, **kw)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-12, atol=1e-15)


def test_rig_evaluation_sees_the_imperfections():
    rig = make_env("cartpole_real", batch_size=[1], seed=0)
    lqr = LQRPolicy(rig.plant, R=1e-6, action_bound=rig.action_bound)
    x0 = ev.test_states(rig, 4, seed=3, zero_cart=True)
    nominal = rollout_cost(make_env("cartpole", batch_size=[1]), lqr.module, x0, gamma=0.95, steps=300)
    real = rollout_cost(rig, lqr.module, x0, gamma=0.95, steps=300, seed=5)
    assert not real["failed"].any() and (real["J"] > nominal["J"]).all()
    again = rollout_cost(rig, lqr.module, x0, gamma=0.95, steps=300, seed=5)
    assert torch.equal(real["J"], again["J"])  # seeded
    assert math.isfinite(float(real["drift"].max()))


def test_returned_trajectories_reproduce_the_cost_on_both_envs():
    nominal = make_env("cartpole", batch_size=[1], seed=0)
    rig = make_env("cartpole_real", batch_size=[1], seed=0)
    lqr = LQRPolicy(nominal.plant, R=1e-3, action_bound=nominal.action_bound)
    x0 = ev.test_states(nominal, 3, seed=4)
    for env in (nominal, rig):
        out = rollout_cost(env, lqr.module, x0, gamma=0.9, steps=40, seed=5, return_states=True)
        assert out["states"].shape == (3, 41, 4) and out["actions"].shape == (3, 40, 1)
        torch.testing.assert_close(out["states"][:, 0], x0)
        discount = 0.9 ** torch.arange(40, dtype=x0.dtype)
        J = (discount * env.plant.cost(out["states"][:, :-1], out["actions"])).sum(-1)
        torch.testing.assert_close(out["J"], J)
        plain = rollout_cost(env, lqr.module, x0, gamma=0.9, steps=40, seed=5)
        torch.testing.assert_close(plain["J"], out["J"], rtol=0, atol=0)  # recording changes nothing
        if env is nominal:  # the nominal trajectory is the plant's own
            torch.testing.assert_close(out["states"][:, 1], env.plant(x0, out["actions"][:, 0]))


def test_steps_balanced_reads_the_rigs_true_state():
    """The success check runs on the rig (its true state), not on the learner's nominal model."""
    nominal = make_env("cartpole", batch_size=[1], seed=0)
    rig = make_env("cartpole_real", batch_size=[1], seed=0)
    # feedback of the wrong sign: every state fails within tens of steps, on the rig a step or so later
    gains = torch.tensor([1.0, 1.0, 30.0, 3.0], dtype=torch.float64)
    push = lambda x: (gains * x).sum(-1, keepdim=True)
    x0 = ev.test_states(nominal, 5, seed=6)
    for env in (nominal, rig):
        out = rollout_cost(env, push, x0, gamma=0.9, steps=300, seed=7, return_states=True)
        failed = env.failed(out["states"][:, 1:])  # (S, T): after each step
        first = torch.where(failed.any(-1), failed.int().argmax(-1), torch.full((5,), 300))
        assert torch.equal(ev.steps_balanced(env, push, x0, 300, seed=7), first)
    assert not torch.equal(ev.steps_balanced(nominal, push, x0, 300), ev.steps_balanced(rig, push, x0, 300, seed=7))


def test_a_runs_test_on_the_rig_is_the_same_alone_or_batched_with_others():
    """Start state s meets the noise stream seeded seed + s whatever the batch: a batched frozen test of R
    runs gives each run the J and steps of its own test alone (and of an off-policy check, B = ())."""
    rig = make_env("cartpole_real", batch_size=[1], seed=0)
    x0 = ev.test_states(rig, 4, seed=3)
    gains = torch.tensor([[1.0, 2.0, 40.0, 6.0], [0.5, 1.5, 35.0, 5.0], [-1.0, -1.0, -30.0, -3.0]], dtype=torch.float64)
    batched = lambda x: (gains * x).sum(-1, keepdim=True)  # x (S, 3, n): run b has gains[b]
    xs = x0[:, None].expand(4, 3, 4)
    together = rollout_cost(rig, batched, xs, gamma=0.9, steps=120, seed=11)
    held = ev.steps_balanced(rig, batched, xs, 120, seed=11)
    for b in range(3):
        alone = lambda x, b=b: (gains[b] * x).sum(-1, keepdim=True)
        # the same operations element by element, but not always the same kernels: a vectorized sin/cos (the
        # plant) may round an element otherwise than the scalar loop that handles a tensor's tail, and which
        # elements fall in the tail depends on the batch's size and the CPU's vector width. Measured bitwise
        # equal here (AVX2); the old seeding (element (s, b) seeded seed + 3 s + b) moves J by 4e-4 to 3e-2 of
        # itself in every element but (0, 0), so 1e-9 of J still tells the two apart. The failure steps are integers of trajectories that leave the
        # limits exponentially, which a last-bit difference does not move: equal.
        torch.testing.assert_close(rollout_cost(rig, alone, x0, gamma=0.9, steps=120, seed=11)["J"], together["J"][:, b],
                                   rtol=1e-9, atol=0)  # fmt: skip
        assert torch.equal(ev.steps_balanced(rig, alone, x0, 120, seed=11), held[:, b])
    # the criterion's early-stopping check agrees with the full count, batched with a policy that meets it (LQR's
    # gain on the rig) and policies that fail after 10 to 117 steps
    K = LQRPolicy(rig.plant, R=1e-3, action_bound=rig.action_bound).module.K
    with_lqr = torch.cat([-K, gains])  # run 0: LQR
    policy = lambda x: (with_lqr * x).sum(-1, keepdim=True)
    xs = x0[:, None].expand(4, 4, 4)
    met = ev.balances_all(rig, policy, xs, 120, seed=11)
    assert torch.equal(met, (ev.steps_balanced(rig, policy, xs, 120, seed=11) >= 120).all(0))
    assert met.tolist() == [True, False, False, False]


def test_the_compiled_frozen_step_gives_the_eager_record_for_any_number_of_runs():
    # an experiment's frozen tests through one CompiledFrozenStep: batches of 3, 5 and 2 runs' actors (copies, as
    # the experiment tests them) and the eager rollout's record to rounding; the sizes symbolic after the first change
    import pytest
    from torch._dynamo.utils import counters

    from torchrl_kdhp.actors import MLPActor
    from torchrl_kdhp.training.evaluate import CompiledFrozenStep, balances_all, per_run, steps_balanced, test_states

    env = make_env("cartpole", batch_size=[1], seed=0)
    states, theta = test_states(env, 6, seed=1), test_states(env, 6, seed=1, zero_cart=True)
    actor = MLPActor(in_dim=4, batch_shape=(5,), odd=True, action_bound=10.0, input_scale=[0.2, 0.5, 0.1, 0.5],
                     generator=torch.Generator().manual_seed(2))  # fmt: skip
    with torch.no_grad():  # gains of a stabilizing size, so some runs balance and some do not
        actor.net.W1.mul_(8.0)
        actor.net.W2.mul_(8.0)
    step = CompiledFrozenStep(env)
    kw = dict(gamma=0.95, states=states, states_theta=theta, balance_steps=300)
    graphs, lost = counters["stats"]["unique_graphs"], 0
    for runs in ([0, 1, 2], [0, 1, 2, 3, 4], [3, 0]):
        policy = actor.select_runs(torch.tensor(runs))
        eager = evaluate_policy(env, policy, batch_shape=(len(runs),), **kw)
        compiled = evaluate_policy(env, policy, batch_shape=(len(runs),), step=step, **kw)
        assert step._compiled is not None  # compiled, no fallback
        for key in eager:
            torch.testing.assert_close(compiled[key], eager[key], rtol=1e-12, atol=0, msg=key)
        x0 = per_run(states, (len(runs),))  # the baselines' check: the same steps to each state's first failure
        assert torch.equal(steps_balanced(env, policy, x0, 300, step=step), steps_balanced(env, policy, x0, 300))
        assert torch.equal(balances_all(env, policy, x0, 300, step=step), balances_all(env, policy, x0, 300))
        lost += int((steps_balanced(env, policy, x0, 300) < 300).any()) + int(balances_all(env, policy, x0, 300).any())
    assert lost == 6  # every batch has a state lost and a run keeping every state: both ends of the check compared
    assert counters["stats"]["unique_graphs"] - graphs <= 2  # the first sizes, then symbolic ones
    with pytest.raises(ValueError, match="nominal env"):
        CompiledFrozenStep(make_env("cartpole_real", batch_size=[1], seed=0))
