"""TorchRL's DDPG / TD3 / SAC through kdhp-train's code path: TorchRL's losses, complete records, config checks."""
from __future__ import annotations

import pytest
import torch
from hydra import compose, initialize_config_module
from torchrl.objectives import DDPGLoss, SACLoss, SoftUpdate, TD3Loss

from torchrl_kdhp.algorithms import ALGORITHMS
from torchrl_kdhp.control import LQRPolicy
from torchrl_kdhp.experiment import run_experiment
from torchrl_kdhp.training import ResultsFile, build_env
from torchrl_kdhp.training import test_states as draw_test_states  # not collected as a test
from torchrl_kdhp.training.evaluate import steps_balanced
from torchrl_kdhp.training.offpolicy import training_env

LOSSES = {"ddpg": DDPGLoss, "td3": TD3Loss, "sac": SACLoss}
TINY = [
    "runs=1", "seed=3", "threads=1", "progress=false", "env.max_steps=200", "eval.states=2", "eval.balance_steps=300",
    "algo.step_budget=300", "algo.eval_every=100", "algo.init_random_frames=100", "algo.frames_per_batch=50",
    "algo.batch_size=32", "algo.hidden=16", "algo.episode_steps=100",
]  # fmt: skip


def config(*overrides: str):
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        return compose(config_name="config", overrides=["progress=false", *overrides])


@pytest.mark.parametrize("algo, env", [("ddpg", "cartpole"), ("td3", "cartpole"), ("sac", "cartpole"), ("td3", "double_cartpole")])
def test_baseline_trains_end_to_end_and_writes_complete_records(tmp_path, algo, env):
    # the double link's linear plant needs the float64 state it is given: the networks cast, not the env
    cfg = config(f"algo={algo}", f"env={env}", *TINY)
    env = build_env(cfg, [0])
    agent = ALGORITHMS[cfg.algo.algorithm].build_agent(cfg, training_env(cfg, env).action_spec[0], env.plant.state_dim)
    assert isinstance(agent.loss, LOSSES[algo]) and isinstance(agent.target_updater, SoftUpdate)
    summary = run_experiment(cfg, tmp_path)
    (record,) = ResultsFile(tmp_path / "results.jsonl").read()
    assert summary["runs"] == 1 and (tmp_path / "summary.md").exists()
    for key in ("run", "seed", "success", "trials", "steps", "J", "J_lqr", "wall_s", "steps_to_success", "curve"):
        assert key in record
    assert record["seed"] == 3 and record["J_lqr"] > 0 and record["trials"] >= 1
    if record["success"]:
        assert record["steps_to_success"] == record["steps"] <= 300
    else:
        assert record["steps_to_success"] is None and record["steps"] == 300
    assert [step for step, _ in record["curve"]] == list(range(100, record["steps"] + 1, 100))
    assert any((tmp_path / "checkpoints").iterdir())


def test_success_check_counts_steps_within_the_limits():
    cfg = config("algo=sac")
    env = build_env(cfg, [0])
    states = draw_test_states(env, 3, seed=1)
    lqr = LQRPolicy(env.plant, R=cfg.env.lqr_R, action_bound=env.action_bound).module
    assert steps_balanced(env, lqr, states, 400).tolist() == [400, 400, 400]
    push = lambda x: torch.full((*x.shape[:-1], 1), 10.0, dtype=x.dtype)
    assert (steps_balanced(env, push, states, 400) < 100).all()


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["algo=sac", "algo.tau=0"], "algo.tau"),
        (["algo=sac", "algo.alpha_init=-1"], "algo.alpha_init"),
        (["algo=td3", "algo.policy_delay=0"], "algo.policy_delay"),
        (["algo=ddpg", "algo.step_budget=-5"], "algo.step_budget"),
        (["algo=ddpg", "algo.gamma=1.5"], "algo.gamma"),
        (["algo=td3", "algo.eval_every=75"], "algo.eval_every"),
    ],
)
def test_bad_baseline_config_is_rejected(tmp_path, overrides, key):
    with pytest.raises(ValueError, match=f"config key {key} must be"):
        run_experiment(config(*overrides), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_baselines_policy_loads_from_its_run_directory_and_repeats_its_frozen_test(tmp_path):
    from torchrl_kdhp import load_agent, load_policy
    from torchrl_kdhp.training import FrozenTest
    from torchrl_kdhp.training.offpolicy import deterministic_policy

    cfg = config("algo=td3", *TINY)
    run_experiment(cfg, tmp_path)
    (record,) = ResultsFile(tmp_path / "results.jsonl").read()
    actor, critic = load_agent(tmp_path, 0)
    env = build_env(cfg, [cfg.seed])
    again = FrozenTest(cfg, env).evaluate(deterministic_policy(actor, env.dtype), ())
    assert float(again["J"]) == pytest.approx(record["J"], rel=1e-6) and float(again["balanced"]) == record["balanced"]
    assert critic is not None
    assert load_policy(tmp_path)(env.reset())["action"].shape == (1, 1)  # the env of one run: batch [1]
