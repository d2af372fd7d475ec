"""PendulumEnv: TorchRL specs, independent batch elements, seeding, limits, bad input."""
from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import check_env_specs

from torchrl_kdhp import make_env

F64 = torch.float64


@pytest.mark.parametrize("name", ["cartpole", "double_cartpole"])
@pytest.mark.parametrize("batch_size", [[], [5]])
def test_check_env_specs(name, batch_size):
    check_env_specs(make_env(name, batch_size=batch_size, seed=0))


def test_float32_and_reward_is_negative_cost():
    env = make_env("cartpole", batch_size=[3], seed=0, dtype=torch.float32)
    check_env_specs(env)
    td = env.rollout(4)
    assert td["observation"].dtype == torch.float32
    x, u = td["observation"], td["action"].clamp(-env.action_bound, env.action_bound)
    torch.testing.assert_close(td["next", "reward"].squeeze(-1), -env.plant.cost(x, u))


def test_batch_elements_step_independently():
    R = 64
    env = make_env("cartpole", batch_size=[R], seed=3)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    td["action"] = torch.randn(R, 1, generator=gen, dtype=F64)
    out = env.step(td)["next", "observation"]
    # each element equals the plant stepped alone from its own state and action
    for i in (0, 17, 63):
        alone = env.plant(td["observation"][i : i + 1], td["action"][i : i + 1])
        torch.testing.assert_close(out[i : i + 1], alone, rtol=0, atol=0)
    # changing one element's action changes only that element
    td2 = td.clone()
    td2["action"][5] += 1.0
    out2 = env.step(td2)["next", "observation"]
    changed = (out2 != out).any(-1)
    assert changed.nonzero().flatten().tolist() == [5]


def test_partial_reset_leaves_others_untouched():
    R = 64
    env = make_env("cartpole", batch_size=[R], seed=0)
    td = env.reset()
    td["action"] = torch.zeros(R, 1, dtype=F64)
    td = env.step(td)
    nxt = td["next"].clone()
    reset = torch.zeros(R, 1, dtype=torch.bool)
    reset[7] = True
    nxt["_reset"] = reset
    after = env.reset(nxt, select_reset_only=True)  # what maybe_reset does
    keep = ~reset.squeeze(-1)
    torch.testing.assert_close(after["observation"][keep], td["next", "observation"][keep], rtol=0, atol=0)
    assert not torch.equal(after["observation"][7], td["next", "observation"][7])
    assert after["step_count"][7].item() == 0 and after["step_count"][keep].eq(1).all()


def test_same_seed_same_rollout_and_elements_have_their_own_streams():
    # random actions come from torch's global RNG; reseed it so both rollouts see the same actions
    env1, env2 = make_env("cartpole", batch_size=[6], seed=11), make_env("cartpole", batch_size=[6], seed=11)
    torch.manual_seed(0)
    r1 = env1.rollout(300, break_when_any_done=False)
    torch.manual_seed(0)
    r2 = env2.rollout(300, break_when_any_done=False)
    assert torch.equal(r1["observation"], r2["observation"])
    assert torch.equal(r1["next", "reward"], r2["next", "reward"])
    # element i of an env seeded s draws what a one-element env seeded s + i draws
    single = make_env("cartpole", batch_size=[1], seed=11 + 4).reset()["observation"]
    assert torch.equal(make_env("cartpole", batch_size=[6], seed=11).reset()["observation"][4], single[0])


def test_initial_distribution_and_set_state():
    env = make_env("cartpole", batch_size=[2000], seed=0)
    x0 = env.reset()["observation"]
    deg = math.pi / 180
    high = torch.tensor([0.1, 0.05, 2 * deg, 2 * deg], dtype=F64)
    assert (x0.abs() <= high).all()
    assert (x0.abs().amax(0) > 0.95 * high).all()  # covers the ranges
    given = torch.full((2000, 4), 0.01, dtype=F64)
    td = env.reset(TensorDict(observation=given, batch_size=[2000]), set_state=True)
    assert torch.equal(td["observation"], given)


def test_failure_limits_and_truncation():
    env = make_env("cartpole", batch_size=[3], seed=0, theta_limit=0.1, x_limit=0.2, max_steps=5)
    x = torch.tensor([[0.0, 0.0, 0.0995, 5.0], [0.199, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]], dtype=F64)
    td = env.reset(TensorDict(observation=x, batch_size=[3]), set_state=True)
    td["action"] = torch.zeros(3, 1, dtype=F64)
    td = env.step(td)
    assert td["next", "terminated"].squeeze(-1).tolist() == [True, True, False]
    zero = TensorDictModule(lambda x: torch.zeros_like(x[..., :1]), in_keys=["observation"], out_keys=["action"])
    rollout = env.rollout(10, policy=zero, auto_reset=False, tensordict=env.reset(
        TensorDict(observation=torch.zeros(3, 4, dtype=F64), batch_size=[3]), set_state=True))
    assert rollout.shape == (3, 5)
    assert rollout["next", "truncated"][:, -1].all() and not rollout["next", "terminated"].any()


def test_double_link_fails_on_either_pole():
    env = make_env("double_cartpole", batch_size=[2], seed=0)
    limit = env.theta_limit
    x = torch.zeros(2, 6, dtype=F64)
    x[0, 1], x[1, 2] = 1.01 * limit, -1.01 * limit
    assert env.failed(x).tolist() == [True, True]
    assert not env.failed(torch.zeros(2, 6, dtype=F64)).any()
    diverged = torch.zeros(2, 6, dtype=F64)
    diverged[0, 4], diverged[1, 0] = float("nan"), float("inf")
    assert env.failed(diverged).tolist() == [True, True]


def test_action_is_clipped_to_bound():
    env = make_env("cartpole", batch_size=[1], seed=0, action_bound=2.0)
    td = env.reset()
    x = td["observation"]
    td["action"] = torch.tensor([[50.0]], dtype=F64)
    out = env.step(td)["next", "observation"]
    torch.testing.assert_close(out, env.plant(x, torch.tensor([[2.0]], dtype=F64)))


def test_gradients_flow_through_step():
    env = make_env("cartpole", batch_size=[2], seed=0)
    td = env.reset()
    u = torch.zeros(2, 1, dtype=F64, requires_grad=True)
    td["action"] = u
    env.step(td)["next", "observation"][:, 3].sum().backward()
    assert (u.grad.abs() > 0).all()


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"theta_limit": 0.0}, "theta_limit"),
        ({"x_limit": -1.0}, "x_limit"),
        ({"action_bound": 0.0}, "action_bound"),
        ({"max_steps": 0}, "max_steps"),
        ({"dt": -0.1}, "dt"),
    ],
)
def test_bad_env_parameters(kwargs, field):
    with pytest.raises(ValueError, match=field):
        make_env("cartpole", batch_size=[2], **kwargs)


def test_bad_env_name_and_action_shape():
    with pytest.raises(ValueError, match="env name must be one of"):
        make_env("mountaincar")
    env = make_env("cartpole", batch_size=[4], seed=0)
    td = env.reset()
    td["action"] = torch.zeros(4, 2, dtype=F64)
    with pytest.raises(ValueError, match=r"action must have shape \(4, 1\)"):
        env.step(td)
