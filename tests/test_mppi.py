"""MPPI on the nominal model: the planner's score against a hand-rolled rollout, balancing, its own noise stream."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_kdhp import make_env, make_plant
from torchrl_kdhp.control import LQRPolicy, MPPIController
from torchrl_kdhp.control.mppi import HorizonReturn, ModelPlanningEnv
from torchrl_kdhp.training.evaluate import rollout_cost
from torchrl_kdhp.training.evaluate import test_states as start_states  # not a test


class _Sequence:
    """A policy playing given actions ``(*B, H, m)`` one step at a time."""

    def __init__(self, actions):
        self.actions, self.t = actions, 0

    def __call__(self, td):
        td.set("action", self.actions[..., self.t, :])
        self.t += 1
        return td


def test_score_is_the_discounted_cost_of_the_models_rollout_plus_the_terminal_value():
    plant = make_plant("cartpole")
    env = ModelPlanningEnv(plant, action_bound=10.0)
    gamma, H = 0.95, 7
    P = LQRPolicy(plant, R=1e-6, action_bound=None, gamma=gamma).P
    gen = torch.Generator().manual_seed(0)
    x0 = start_states(make_env("cartpole"), 3, seed=1).unsqueeze(1).expand(3, 5, 4)  # 3 states x 5 candidates
    actions = 12.0 * torch.randn(3, 5, H, 1, generator=gen, dtype=torch.float64)  # some beyond the bound
    td = env.rollout(H, _Sequence(actions), auto_reset=False, tensordict=TensorDict(observation=x0.clone(), batch_size=[3, 5]),
                     break_when_any_done=False)  # fmt: skip
    score = HorizonReturn(gamma, P)(td)["advantage"]
    assert score.shape == (3, 5, H, 1) and (score == score[..., :1, :]).all()
    # by hand: x_{t+1} = f(x_t, clip(u_t)), J = sum_t gamma^t c(x_t, u_t) + gamma^H x_H^T P x_H
    x, J = x0.clone(), torch.zeros(3, 5, dtype=torch.float64)
    for t in range(H):
        u = actions[..., t, :].clamp(-10.0, 10.0)
        J += gamma**t * plant.cost(x, u)
        x = plant.step(x, u)
    J += gamma**H * torch.einsum("...i,ij,...j->...", x, P, x)
    expected = -J + J.min(-1, keepdim=True).values  # the best candidate of each state scores 0
    torch.testing.assert_close(score[..., 0, 0], expected, rtol=1e-12, atol=1e-15)
    # no terminal value: the horizon's return alone
    J_H = J - gamma**H * torch.einsum("...i,ij,...j->...", x, P, x)
    torch.testing.assert_close(HorizonReturn(gamma, None)(td)["advantage"][..., 0, 0], -J_H + J_H.min(-1, keepdim=True).values,
                               rtol=1e-12, atol=1e-15)  # fmt: skip


@pytest.mark.parametrize("name", ["cartpole", "cartpole_real"])
def test_mppi_balances_the_test_states_near_lqrs_cost(name):
    # a small planner (4 steps ahead, 2 rounds of 32 candidates) from 8 start states for 200 steps (gamma^200 =
    # 4e-5: J is all but complete). Measured: J / J_lqr 1.02 nominal, 1.01 on the rig (LQR's undiscounted gain is not J's optimum)
    env = make_env(name, batch_size=[8])
    x0 = start_states(env, 8, seed=3)
    mppi = MPPIController(env.plant, action_bound=env.action_bound, gamma=0.95, horizon=4, candidates=32, top_k=8,
                          optim_steps=2, seed=1)  # fmt: skip
    out = rollout_cost(env, mppi, x0, gamma=0.95, steps=200, seed=3)
    lqr = rollout_cost(env, LQRPolicy(env.plant, R=1e-6, action_bound=env.action_bound).module, x0, gamma=0.95, steps=200, seed=3)
    assert not out["failed"].any()
    assert out["J"].mean() < 1.2 * lqr["J"].mean()
    assert mppi.calls == 200 and mppi.seconds > 0


def test_the_controller_draws_from_a_stream_of_its_own():
    plant = make_plant("cartpole")
    x = start_states(make_env("cartpole"), 4, seed=5)
    make = lambda seed: MPPIController(plant, action_bound=10.0, gamma=0.95, horizon=3, candidates=16, top_k=4, seed=seed)
    torch.manual_seed(1)
    a, before = make(0), torch.get_rng_state()
    u1 = torch.stack([a(x) for _ in range(3)])
    assert torch.equal(torch.get_rng_state(), before)  # the global generator is left where it was
    torch.manual_seed(2)  # another global state: the same actions
    b = make(0)
    assert torch.equal(torch.stack([b(x) for _ in range(3)]), u1)
    assert not torch.equal(make(1)(x), u1[0])  # another seed: other samples


def test_mppi_bad_input():
    plant = make_plant("cartpole")
    kw = dict(action_bound=10.0, gamma=0.95)
    with pytest.raises(ValueError, match=r"top_k must be at most candidates \(8\), got 9"):
        MPPIController(plant, candidates=8, top_k=9, **kw)
    with pytest.raises(ValueError, match="terminal_value must be one of"):
        MPPIController(plant, terminal_value="zero", **kw)
    with pytest.raises(ValueError, match="horizon"):
        MPPIController(plant, horizon=0, **kw)
    with pytest.raises(ValueError, match="gamma must be in"):
        MPPIController(plant, action_bound=10.0, gamma=0.0)
    with pytest.raises(ValueError, match=r"x must have shape \(\*batch, 4\)"):
        MPPIController(plant, **kw)(torch.zeros(2, 3, dtype=torch.float64))


def test_algo_mppi_runs_the_protocol_and_records_its_time_per_control_step(tmp_path):
    from hydra import compose, initialize_config_module

    from torchrl_kdhp.experiment import run_experiment, validate
    from torchrl_kdhp.training import ResultsFile

    def config(*overrides):
        with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
            return compose(config_name="config", overrides=["algo=mppi", "progress=false", *overrides])

    small = ["algo.horizon=3", "algo.candidates=8", "algo.top_k=4", "algo.optim_steps=1"]
    cfg = config("env=cartpole_real", "runs=1", "env.max_steps=50", "eval.balance_steps=300", "eval.states=2",
                 "eval.check_every=50", *small)  # fmt: skip
    run_experiment(cfg, tmp_path)
    (record,) = ResultsFile(tmp_path / "results.jsonl").read()
    assert record["success"] and record["trial_lengths"][-1] == 50 and record["steps"] == sum(record["trial_lengths"])
    assert record["steps_to_frozen_success"] == 0  # a fixed controller meets it before any interaction, or never
    assert 0 < record["act_ms"] < 1e3 * record["wall_s"] / record["steps"]
    assert "acting policy's time per control step" in (tmp_path / "summary.md").read_text()
    with pytest.raises(ValueError, match=r"config key algo.top_k=9 must be at most algo.candidates=8"):
        validate(config("algo.candidates=8", "algo.top_k=9"))
    with pytest.raises(ValueError, match="config key algo.terminal_value must be one of"):
        validate(config("algo.terminal_value=zero"))
    with pytest.raises(ValueError, match="config key algo.R"):
        validate(config("algo.R=0"))
