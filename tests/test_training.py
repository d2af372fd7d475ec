"""The online protocol and the experiment: learning, batching, frozen finished runs, records, config checks."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_module

import torchrl_kdhp.training.experiment as experiment
from torchrl_kdhp.training import ResultsFile, run_experiment, run_protocol
from torchrl_kdhp.training.agents import build_agent, build_env
from torchrl_kdhp.training.config import validate


def config(*overrides: str):
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        return compose(config_name="config", overrides=["progress=false", *overrides])


def test_kdhp_learns_to_balance_within_the_trial_budget(tmp_path):
    # a shortened success criterion (2,000 steps balanced) keeps the test quick; the learning is the same
    cfg = config("runs=2", "seed=1000", "env.max_steps=2000", "max_trials=60", "checkpoint=false")
    summary = run_experiment(cfg, tmp_path)
    assert summary["success_rate"] == 1.0
    records = ResultsFile(tmp_path / "results.jsonl").read()
    assert all(r["balanced"] == 1.0 and r["J"] < 2 * r["J_lqr"] for r in records)
    # the final critic's costate points the exact costate's way in every component (a sign error would not)
    assert all(len(r["costate_slope"]) == 4 and min(r["costate_corr"]) > 0.5 for r in records)
    assert "costate slope per state component" in (tmp_path / "summary.md").read_text()


@pytest.mark.parametrize("algo", ["kdhp", "dhp"])
def test_batched_runs_equal_sequential_runs(algo):
    # Runs are independent elements of one batch, so run r of a batch is the run learned alone, up to
    # rounding: batched BLAS kernels block a batch of 3 differently from a batch of 1 (5e-17 relative after
    # one step here, 1e-14 after 400). So the comparison is relative to each parameter's scale, on seeds
    # whose runs do not amplify rounding over the horizon (DHP's seed 7 has weights of 1e27 by step 400, and
    # its batched and lone runs differ at 3e-9); leaking one run's data into another moves it at O(1).
    cfg = config(f"algo={algo}", "env.max_steps=150")
    seeds = [5, 6, 15]

    def learn(run_seeds):
        env = build_env(cfg, run_seeds)
        agent = build_agent(cfg, env, run_seeds)
        state = run_protocol(env, agent.policy, agent.learner, max_trials=50, max_total_steps=400)
        return state, [p.detach().clone() for p in agent.actor.parameters()]

    batched, params = learn(seeds)
    for r, s in enumerate(seeds):
        alone, alone_params = learn([s])
        assert batched.trial_lengths[r] == alone.trial_lengths[0]
        for p, q in zip(params, alone_params):
            torch.testing.assert_close(p[r : r + 1], q, rtol=0, atol=1e-9 * float(q.abs().max()))


def test_finished_runs_stop_learning():
    cfg = config("env.max_steps=100")
    env = build_env(cfg, [0, 1, 2, 3])
    agent = build_agent(cfg, env, [0, 1, 2, 3])
    snapshots = {}

    def on_finished(idx, state):
        for i in idx.tolist():
            snapshots[i] = ([p.detach()[i].clone() for p in agent.actor.parameters()], agent.critic.alpha[i].clone())

    state = run_protocol(env, agent.policy, agent.learner, max_trials=200, max_total_steps=1500, on_finished=on_finished)
    assert state.finished.all() and len(snapshots) == 4
    for i, (params, alpha) in snapshots.items():
        for p, q in zip(agent.actor.parameters(), params):
            assert torch.equal(p.detach()[i], q)
        assert torch.equal(agent.critic.alpha[i], alpha)


def test_interrupted_experiment_keeps_finished_runs_and_resumes(tmp_path, monkeypatch):
    cfg = config("runs=4", "env.max_steps=100", "eval.balance_steps=300", "eval.states=3")
    real = experiment.run_protocol

    def interrupted(*args, on_step=None, **kwargs):
        def step(t, metrics, state):
            on_step(t, metrics, state)
            if 0 < int(state.finished.sum()) < 4:
                raise KeyboardInterrupt

        return real(*args, on_step=step, **kwargs)

    monkeypatch.setattr(experiment, "run_protocol", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(cfg, tmp_path)
    first = ResultsFile(tmp_path / "results.jsonl").read()
    assert 0 < len(first) < 4
    for r in first:
        assert r["trials"] == len(r["trial_lengths"]) and r["steps"] == sum(r["trial_lengths"])
        assert all(r[k] is not None for k in ("J", "J_lqr", "dict_size", "wall_s"))
    monkeypatch.setattr(experiment, "run_protocol", real)
    run_experiment(cfg, tmp_path)
    runs = [r["run"] for r in ResultsFile(tmp_path / "results.jsonl").read()]
    assert sorted(runs) == [0, 1, 2, 3]
    assert (tmp_path / "summary.md").exists()
    assert any((tmp_path / "checkpoints").iterdir())


def test_finished_runs_tested_together_get_the_records_of_runs_tested_alone(tmp_path):
    # eval.batch_runs: finished runs wait and are tested in one batch; their records must not depend on it
    records = []
    for batch in (1, 100):
        cfg = config("runs=4", "env.max_steps=100", "eval.balance_steps=300", "eval.states=3", f"eval.batch_runs={batch}")
        run_experiment(cfg, tmp_path / str(batch))
        records.append(sorted(ResultsFile(tmp_path / str(batch) / "results.jsonl").read(), key=lambda r: r["run"]))
    alone, together = records
    assert len(alone) == len(together) == 4
    for a, b in zip(alone, together, strict=True):
        assert a.keys() == b.keys()
        for key in ("run", "seed", "success", "trials", "steps", "dict_size", "trial_lengths", "balanced"):
            assert a[key] == b[key], key
        for key in ("J", "J_theta", "drift", "J_lqr"):
            assert a[key] == pytest.approx(b[key], rel=1e-12, abs=1e-15), key


@pytest.mark.parametrize(
    "override, key",
    [
        ("gamma=1.5", "gamma"),
        ("runs=0", "runs"),
        ("algo.actor_lr=-1", "algo.actor_lr"),
        ("kernel.sigma=0", "kernel.sigma"),
        ("algo.critic.forgetting=1.2", "algo.critic.forgetting"),
        ("algo.critic.td_mode=exact", "algo.critic.td_mode"),
        ("algo.critic.trace_decay=1", "algo.critic.trace_decay"),
        ("algo.critic.growth=engel", "algo.critic.growth"),
        ("algo.critic.odd=yes", "algo.critic.odd"),
        ("kernel=linear_gaussian kernel.weight=-1", "kernel.weight"),
        ("env.theta_limit_deg=-3", "env.theta_limit_deg"),
        ("eval.balance_steps=10", "eval.balance_steps"),
    ],
)
def test_bad_config_is_rejected_before_training(tmp_path, override, key):
    cfg = config(*override.split())
    with pytest.raises(ValueError, match=f"config key {key} must be"):
        run_experiment(cfg, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_dhp_and_double_link_configs_are_valid():
    for overrides in (["algo=dhp"], ["algo=lqr"], ["env=double_cartpole"], ["algo=kdhp_paper", "kernel=sigmoid"]):
        validate(config(*overrides))


def test_cli_runs_from_any_directory_and_sweeps(tmp_path):
    common = ["runs=1", "env.max_steps=100", "max_trials=3", "eval.balance_steps=300", "eval.states=2", "progress=false"]
    run_dir = tmp_path / "run"
    subprocess.run(
        [sys.executable, "-m", "torchrl_kdhp.cli", "algo=lqr", *common, f"hydra.run.dir={run_dir}"],
        cwd=tmp_path, check=True, capture_output=True,
    )  # fmt: skip
    record = json.loads((run_dir / "results.jsonl").read_text().splitlines()[0])
    assert record["success"] and record["trials"] == 1
    sweep_dir = tmp_path / "sweep"
    subprocess.run(
        [sys.executable, "-m", "torchrl_kdhp.cli", "-m", "kernel.sigma=1.2,1.8", *common, f"hydra.sweep.dir={sweep_dir}"],
        cwd=tmp_path, check=True, capture_output=True,
    )  # fmt: skip
    summaries = sorted(Path(sweep_dir).glob("*/summary.md"))
    assert len(summaries) == 2


def test_scheme_1_deploys_the_frozen_policy_on_the_rig(tmp_path):
    cfg = config(
        "algo=lqr", "runs=1", "env.max_steps=100", "eval.balance_steps=300", "eval.states=2",
        "eval.deploy=cartpole_real",
    )  # fmt: skip
    run_experiment(cfg, tmp_path)
    record = ResultsFile(tmp_path / "results.jsonl").read()[0]
    assert record["deploy_env"] == "cartpole_real" and record["accepted"] and record["balanced_disturbed"] == 1.0
    assert record["J_deploy"] == record["J_lqr_deploy"] != record["J"]  # LQR itself, on the rig's dynamics
    with pytest.raises(ValueError, match="config key eval.deploy must be null or one of"):
        validate(config("eval.deploy=double_cartpole_real"))


def test_scheme_1_rejects_a_policy_that_falls_under_disturbances(tmp_path):
    cfg = config(
        "algo=lqr", "runs=1", "env.max_steps=100", "eval.balance_steps=300", "eval.states=2",
        "eval.deploy=cartpole_real", "eval.validate_impulses.rate=50", "eval.validate_impulses.std=20",
    )  # fmt: skip
    run_experiment(cfg, tmp_path)
    record = ResultsFile(tmp_path / "results.jsonl").read()[0]
    assert record["success"] and record["balanced_disturbed"] < 1.0 and not record["accepted"]


def test_records_name_a_learner_whose_weights_became_non_finite():
    # what the record's `nonfinite` reads: each run's parameters and the critic's own buffers
    from torchrl_kdhp.actors import MLPActor
    from torchrl_kdhp.critics import KernelCritic
    from torchrl_kdhp.kernels import GaussianKernel

    actor = MLPActor(in_dim=4, batch_shape=(4,), odd=True)
    critic = KernelCritic(kernel=GaussianKernel(scale=[1.0, 1.0, 1.0, 1.0]), in_dim=4, out_dim=4, capacity=5,
                          batch_shape=(4,))
    assert experiment._finite_runs(actor, 4).all() and experiment._finite_runs(critic, 4).all()
    with torch.no_grad():
        next(actor.parameters())[1].view(-1)[0] = float("nan")
    critic.alpha[2, 0, 0] = float("inf")
    assert experiment._finite_runs(actor, 4).tolist() == [True, False, True, True]
    assert experiment._finite_runs(critic, 4).tolist() == [True, True, False, True]  # not fooled by scale (4,)
