"""The online protocol and the experiment: learning, batching, frozen finished runs, records, config checks."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_module
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch._dynamo.eval_frame import _debug_get_cache_entry_list
from torchrl.envs import TransformedEnv

import torchrl_kdhp.training.online as online
from torchrl_kdhp import make_env
from torchrl_kdhp.algorithms import ALGORITHMS, build_agent
from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.envs import Estimator
from torchrl_kdhp.experiment import run_experiment, validate
from torchrl_kdhp.training import ResultsFile, build_env, run_protocol, summarize
from torchrl_kdhp.training.evaluate import steps_balanced
from torchrl_kdhp.training.frozen import FrozenTest
from torchrl_kdhp.training.protocol import plain_sgd_problem

from script_loader import load_script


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
    # the final critic's costate points the exact costate's way in every component (a sign error would not),
    # on the test states, where a critic has data only if its run explored there: a run that balances within
    # two trials saw that region in their first steps only and its Gaussian critic stays near 0 there (here
    # run 0: 2 trials, 19 elements; docs/results/critic_trace.md: 5 of 20 tuning runs), so the check is of
    # the runs whose dictionaries reached 30 elements, and there must be one
    assert all(len(r["costate_slope"]) == 4 for r in records)
    explored = [r for r in records if r["dict_size"] >= 30]
    assert explored and all(min(r["costate_corr"]) > 0.5 for r in explored)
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


def test_a_run_learns_on_past_its_first_success_when_asked_and_its_record_keeps_the_first(tmp_path):
    # success_trials=3: up to the first success every run learns exactly as with the protocol's 1 (runs are
    # independent, and the first success's trials and steps are recorded), then it learns on: its trials go on
    # until it has balanced three of them, and its learned tensors move on from where the protocol's run ended
    cfg = config("env.max_steps=100")
    seeds = [0, 1, 2, 3]
    states, actors = {}, {}
    for k in (1, 3):
        env = build_env(cfg, seeds)
        agent = build_agent(cfg, env, seeds)
        states[k] = run_protocol(env, agent.policy, agent.learner, max_trials=200, success_trials=k)
        actors[k] = [p.detach().clone() for p in agent.actor.parameters()]
    one, three = states[1], states[3]
    assert bool(one.success.all()) and bool(three.success.all())
    assert torch.equal(three.success_trials, one.trials) and torch.equal(three.success_steps, one.steps)
    assert torch.equal(one.success_trials, one.trials) and torch.equal(one.success_steps, one.steps)
    for i in range(len(seeds)):
        n = len(one.trial_lengths[i])
        assert three.trial_lengths[i][:n] == one.trial_lengths[i]
        assert three.trial_lengths[i][-1] == 100 and sum(t == 100 for t in three.trial_lengths[i]) == 3
        assert int(three.trials[i]) == len(three.trial_lengths[i]) and int(three.steps[i]) == sum(three.trial_lengths[i])
    assert int(three.successes.min()) == 3 and bool((three.steps >= one.steps + 200).all())
    assert all(not torch.equal(p, q) for p, q in zip(actors[1], actors[3]))
    with pytest.raises(ValueError, match=r"success_trials must be an integer in \[1, max_trials=2\], got 3"):
        run_protocol(env, agent.policy, agent.learner, max_trials=2, success_trials=3)
    # the experiment's records: trials and steps of the first success, learned_trials and learned_steps of all
    run_experiment(config("env.max_steps=100", "runs=2", "success_trials=2", "eval.states=3", "checkpoint=false"), tmp_path)
    records = sorted(ResultsFile(tmp_path / "results.jsonl").read(), key=lambda r: r["run"])
    for r, i in zip(records, range(2)):
        assert r["success"] and (r["trials"], r["steps"]) == (int(one.trials[i]), int(one.steps[i]))
        assert r["learned_trials"] == len(r["trial_lengths"]) and r["learned_steps"] == sum(r["trial_lengths"])
        assert r["learned_steps"] >= r["steps"] + 100
    assert "learned in all, past the first success" in (tmp_path / "summary.md").read_text()
    # records that did not learn on (an off-policy baseline's have no learned_* values) get no such row
    assert "learned_steps_mean" not in summarize([dict(r, learned_trials=None, learned_steps=None) for r in records])
    assert "learned_steps_mean" not in summarize([dict(r, learned_trials=r["trials"], learned_steps=r["steps"]) for r in records])


@pytest.mark.parametrize("overrides", [("algo=kdhp",), ("algo=dhp",), ("algo=adhdp",), ("algo=kdhp", "model=learned"),
                                       ("algo=kdhp", "compile=true")])
def test_finished_runs_leave_the_batch_and_the_others_learn_as_in_the_whole_batch(overrides):
    # shrink: the learner and the policy keep only the runs still learning; each run's learned tensors when it
    # finishes, its trials and steps must be those of the same batch learned without shrinking (the policy's
    # exploration noise, a learned model's P, go with their runs; Adam's moments: tests/test_models.py).
    # Batched BLAS may block a narrower batch differently (test_batched_runs_equal_sequential_runs), and
    # learning amplifies that: measured here up to 5e-10 of a tensor's scale (a run learned alone differs from
    # itself in the batch by 8e-10), so the tensors are compared to 1e-6 of their scale, the trials exactly;
    # a run given another's tensors, or noise, differs at O(1). compile=true: the compiled step and acting go on
    # in graphs dynamic in the batch (tests/test_actors.py counts them) and must learn the same
    cfg = config(*overrides, "env.max_steps=100")
    seeds = [0, 1, 2, 3, 4]

    def learn(shrink):
        env = build_env(cfg, seeds)
        agent = build_agent(cfg, env, seeds)
        modules = [m for m in (agent.actor, agent.critic, agent.model) if m is not None]
        snapshots, batches = {}, []

        def on_finished(idx, state):
            pos = state.positions(idx)
            for i, j in zip(idx.tolist(), pos.tolist()):
                snapshots[i] = [t.detach().clone() for m in modules for t in m.select_runs(torch.tensor([j])).state_dict().values()
                                if torch.is_tensor(t)]  # fmt: skip

        state = run_protocol(env, agent.policy, agent.learner, max_trials=200, max_total_steps=2000, shrink=shrink,
                             on_finished=on_finished, on_shrink=lambda state: batches.append(state.rows))  # fmt: skip
        return state, snapshots, batches, agent.actor.batch_shape[0]

    whole, expected, none, width = learn(None)
    narrowed, got, batches, last = learn(0.5)
    assert not none and width == len(seeds)
    assert batches and last < len(seeds)  # it did shrink
    assert narrowed.trial_lengths == whole.trial_lengths and torch.equal(narrowed.steps, whole.steps)
    assert torch.equal(narrowed.success, whole.success) and sorted(got) == sorted(expected) == list(range(len(seeds)))
    for i in expected:
        assert len(got[i]) == len(expected[i])
        for a, b in zip(got[i], expected[i]):
            if b.is_floating_point():
                torch.testing.assert_close(a, b, rtol=0, atol=1e-6 * max(float(b.abs().max()), 1.0))
            else:  # counts, masks
                assert torch.equal(a, b)


@pytest.mark.parametrize("overrides, shrink", [
    (("algo=kdhp", "compile=true"), 0.5), (("algo=dhp", "compile=true"), None),
    (("algo=kdhp", "compile=true", "env=cartpole_real"), None), (("algo=kdhp", "compile=true", "model=learned"), 0.5),
    (("algo=lqr",), None),
])  # fmt: skip
def test_the_tensor_loop_learns_bitwise_as_torchrls_step(overrides, shrink):
    # run_protocol's tensor_loop (the default wherever it applies) steps the env, acts and learns on plain tensors:
    # the same dynamics, draws, resets and fused step as TorchRL's step_and_maybe_reset and learn(td), so every
    # trial, metric, learned tensor and the env's final state and generators must be bitwise the same. And the
    # learner's plain SGD step (its arithmetic alone, without optimizer.step()'s wrappers) must be the optimizer's:
    # TorchRL's run has a step hook, which makes the learner call optimizer.step() itself
    cfg = config(*overrides, "env.max_steps=120")
    seeds = [3, 4, 5, 6]

    def learn(tensor_loop):
        env = build_env(cfg, seeds)
        agent = build_agent(cfg, env, seeds)
        calls = []
        if agent.learner is not None:
            assert plain_sgd_problem(agent.learner.optimizer) is None
            if not tensor_loop:
                agent.learner.optimizer.register_step_pre_hook(lambda opt, args, kwargs: calls.append(1))
        metrics = []
        state = run_protocol(env, agent.policy, agent.learner, max_trials=200, max_total_steps=700, shrink=shrink,
                             tensor_loop=tensor_loop, on_step=lambda t, m, s: metrics.append(dict(m)))  # fmt: skip
        modules = [m for m in (agent.actor, agent.critic, agent.model) if m is not None]
        tensors = [t for m in modules for t in m.state_dict().values() if torch.is_tensor(t)]
        hooked = agent.learner is not None and not tensor_loop
        assert len(calls) == (int(state.steps.max()) if hooked else 0)  # optimizer.step() each period, or never
        return state, metrics, tensors, env

    torchrl, tensors = learn(False), learn(True)
    (a, ma, ta, ea), (b, mb, tb, eb) = torchrl, tensors
    assert a.trial_lengths == b.trial_lengths
    assert "algo=lqr" in overrides or len(a.trial_lengths[0]) > 1  # a learner's trials failed and the env reset
    assert torch.equal(a.steps, b.steps) and torch.equal(a.success, b.success) and torch.equal(a.diverged_step, b.diverged_step)
    assert len(ma) == len(mb) and all(ma[i].keys() == mb[i].keys() for i in range(len(ma)))
    assert all(torch.equal(ma[i][k], mb[i][k]) for i in range(len(ma)) for k in ma[i])
    assert len(ta) == len(tb) and all(torch.equal(x, y) for x, y in zip(ta, tb))
    assert torch.equal(ea.state, eb.state) and torch.equal(ea.observation, eb.observation)
    assert all(torch.equal(x, y) for x, y in zip(ea.rng_state(), eb.rng_state()))


def test_plain_sgd_problem_names_what_is_not_plain():
    w = [torch.nn.Parameter(torch.zeros(3))]
    assert plain_sgd_problem(torch.optim.SGD(w, lr=0.1)) is None
    assert plain_sgd_problem(torch.optim.Adam(w, lr=0.1)) == "the optimizer Adam"
    assert plain_sgd_problem(torch.optim.SGD(w, lr=0.1, momentum=0.9)) == "{'momentum': 0.9}"
    assert plain_sgd_problem(torch.optim.SGD(w, lr=0.1, foreach=True)) == "{'foreach': True}"
    assert "lr" in plain_sgd_problem(torch.optim.SGD(w, lr=torch.tensor(0.1)))


def test_the_tensor_loop_says_what_it_needs():
    cfg = config("algo=kdhp", "env.max_steps=50")  # compile=false: the learner has no fused step
    env = build_env(cfg, [0, 1])
    agent = build_agent(cfg, env, [0, 1])
    with pytest.raises(ValueError, match="tensor_loop=True needs .*OnlineLearner with a fused step"):
        run_protocol(env, agent.policy, agent.learner, max_total_steps=5, tensor_loop=True)
    with pytest.raises(ValueError, match="the env is a TransformedEnv"):
        run_protocol(TransformedEnv(env), agent.policy, None, max_total_steps=5, tensor_loop=True)
    clipped = TensorDictSequential(agent.policy, TensorDictModule(lambda u: u.clamp(-1, 1), in_keys=["action"], out_keys=["action"]))
    with pytest.raises(ValueError, match="not GaussianExploration on 'action'"):
        run_protocol(env, clipped, None, max_total_steps=5, tensor_loop=True)
    state = run_protocol(env, clipped, agent.learner, max_total_steps=5)  # None: TorchRL's step, quietly
    assert int(state.steps.sum()) == 10


def test_the_compiled_step_compiles_once_for_every_batch_width_and_allocation(monkeypatch):
    # compile=true: the fused step's first call compiles it with the runs, the critic's width and its K^-1 / P
    # allocation symbolic (OnlineLearner.varying_sizes), so that the dictionaries' growth (allocations from 8
    # slots), the widths and the batches left as runs finish all reuse that graph (the batch keeps two runs at
    # least: dynamo would give a single run a graph of its own). Counted as the compiled step's cache entries.
    monkeypatch.setattr(KernelCritic, "_FIRST_ALLOCATION", 8)
    cfg = config("algo=kdhp", "compile=true", "env.max_steps=100")
    seeds = [0, 1, 2, 3, 4]
    env = build_env(cfg, seeds)
    agent = build_agent(cfg, env, seeds)
    compiled = agent.learner.fused_step._torchdynamo_orig_callable
    code = getattr(compiled, "__func__", compiled).__code__
    seen = []
    run_protocol(env, agent.policy, agent.learner, max_trials=200, max_total_steps=1500, shrink=0.5,
                 on_step=lambda t, metrics, state: seen.append((agent.actor.batch_shape[0], agent.critic.allocated,
                                                                 len(_debug_get_cache_entry_list(code)))))  # fmt: skip
    batches, allocations = {b for b, _, _ in seen}, {a for _, a, _ in seen}
    assert len(batches) >= 2 and min(batches) == 2 and len(allocations) >= 3  # it shrank and grew
    assert {g for _, _, g in seen} == {1}


def test_interrupted_experiment_keeps_finished_runs_and_resumes(tmp_path, monkeypatch):
    cfg = config("runs=4", "env.max_steps=100", "eval.balance_steps=300", "eval.states=3")
    real = online.run_protocol

    def interrupted(*args, on_step=None, **kwargs):
        def step(t, metrics, state):
            on_step(t, metrics, state)
            if 0 < int(state.finished.sum()) < 4:
                raise KeyboardInterrupt

        return real(*args, on_step=step, **kwargs)

    monkeypatch.setattr(online, "run_protocol", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_experiment(cfg, tmp_path)
    first = ResultsFile(tmp_path / "results.jsonl").read()
    assert 0 < len(first) < 4
    for r in first:
        assert r["trials"] == len(r["trial_lengths"]) and r["steps"] == sum(r["trial_lengths"])
        assert all(r[k] is not None for k in ("J", "J_lqr", "dict_size", "wall_s"))
    from torchrl_kdhp import load_agent

    for r in first:  # a run whose record is written has its checkpoint: nothing of it is lost to the interrupt
        assert int(load_agent(tmp_path, r["run"])[1].size) == r["dict_size"]
    monkeypatch.setattr(online, "run_protocol", real)
    run_experiment(cfg, tmp_path)
    records = ResultsFile(tmp_path / "results.jsonl").read()
    assert sorted(r["run"] for r in records) == [0, 1, 2, 3]
    for r in records:
        assert int(load_agent(tmp_path, r["run"])[1].size) == r["dict_size"]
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


def test_an_experiment_whose_batch_shrinks_writes_the_records_and_checkpoints_of_one_that_does_not(tmp_path, monkeypatch):
    # the experiment's callbacks (frozen tests, the baselines' check, checkpoints, the costate in the log)
    # index the agent's modules by where each run sits in the narrowed batch: a wrong position would give a
    # run another run's record or checkpoint
    from torchrl_kdhp.experiment import load_agent

    common = ("runs=5", "env.max_steps=100", "eval.balance_steps=300", "eval.states=3", "eval.check_every=50", "log_every=20")
    from torchrl_kdhp.training import OnlineLearner

    kept, keep_runs_ = [], OnlineLearner.keep_runs_
    monkeypatch.setattr(OnlineLearner, "keep_runs_", lambda self, index, also=(): (kept.append(len(index)), keep_runs_(self, index, also)))
    records, actors = {}, {}
    for shrink in ("null", "0.5"):
        out = tmp_path / shrink
        run_experiment(config(*common, f"shrink={shrink}"), out)
        records[shrink] = sorted(ResultsFile(out / "results.jsonl").read(), key=lambda r: r["run"])
        actors[shrink] = [load_agent(out, run)[0] for run in range(5)]
    for a, b in zip(records["null"], records["0.5"], strict=True):
        for key in ("run", "seed", "success", "trials", "steps", "dict_size", "trial_lengths", "balanced", "steps_to_frozen_success"):
            assert a[key] == b[key], key
        for key in ("J", "J_theta", "drift"):
            assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-15), key
        for key in ("costate_slope", "costate_corr"):
            assert (a[key] is None) == (b[key] is None) and (a[key] is None or a[key] == pytest.approx(b[key], rel=1e-6, abs=1e-9))
    assert kept and max(kept) < 5  # the batch shrank (only with shrink=0.5)
    for x, y in zip(actors["null"], actors["0.5"]):
        for p, q in zip(x.parameters(), y.parameters()):
            torch.testing.assert_close(p, q, rtol=0, atol=1e-6 * max(float(q.abs().max()), 1.0))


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
        ("algo.critic.actor_on_dictionary=-0.5", "algo.critic.actor_on_dictionary"),
        ("algo.critic.odd=yes", "algo.critic.odd"),  # a wrong type: TypeError
        ("runs=2.5", "runs"),
        ("+algo.max_trials=5", "algo.max_trials"),  # not a key of the algo block (max_trials is top-level)
        ("+wrong=1", "wrong"),
        ("algo.algorithm=dhpp", "algo.algorithm"),
        ("env.actor_scale=[1,2,3]", "env.actor_scale"),  # one per state component
        ("eval.validate_impulses.rate=60", "eval.validate_impulses.rate"),  # at most 1/dt = 50 per s
        ("env=cartpole_real env.real.delay=-1", "env.real.delay"),
        ("kernel=linear_gaussian kernel.weight=-1", "kernel.weight"),
        ("env.theta_limit_deg=-3", "env.theta_limit_deg"),
        ("eval.balance_steps=10", "eval.balance_steps"),
        ("gamma=1", "gamma"),  # the frozen test's J is discounted: no horizon for gamma = 1
        ("gamma=0.99 eval.balance_steps=300", "eval.balance_steps"),  # 0.99^T < 1e-6 needs T >= 1375
        ("success_trials=0", "success_trials"),
        ("max_trials=5 success_trials=6", "success_trials"),  # more successes than trials
        ("algo=ddpg success_trials=2", "success_trials"),  # a baseline has no trials: its first check ends it
    ],
)
def test_bad_config_is_rejected_before_training(tmp_path, override, key):
    cfg = config(*override.split())
    wrong_type = override in ("algo.critic.odd=yes", "runs=2.5")
    with pytest.raises(TypeError if wrong_type else ValueError, match=f"config key {key} (must be|is not a setting)"):
        run_experiment(cfg, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_dhp_and_double_link_configs_are_valid():
    for overrides in (["algo=dhp"], ["algo=hdp"], ["algo=khdp", "env=double_cartpole"], ["algo=lqr"],
                      ["algo=mppi", "env=double_cartpole_real"], ["env=double_cartpole"], ["algo=kdhp_paper", "kernel=sigmoid"],
                      ["algo=kdhp_v0", "env=double_cartpole_real"], ["env=double_cartpole", "kernel=linear"]):
        validate(config(*overrides))


def test_kdhp_takes_each_plants_settings_and_the_command_line_still_wins():
    critic = lambda cfg: {k: cfg.algo.critic[k] for k in ("trace_decay", "forgetting", "p0", "ald_threshold")}
    single = config()
    assert critic(single) == {"trace_decay": 0.8, "forgetting": 0.999, "p0": 1.0, "ald_threshold": 0.01}
    assert single.kernel.sigma == 1.8
    assert critic(config("env=cartpole_real")) == {"trace_decay": 0.6, "forgetting": 1.0, "p0": 1.0, "ald_threshold": 0.01}
    for env in ("double_cartpole", "double_cartpole_real"):
        double = config(f"env={env}")
        assert critic(double) == {"trace_decay": 0.8, "forgetting": 1.0, "p0": 100.0, "ald_threshold": 0.05}
        assert double.kernel.sigma == 3.6
    # the kernel's width is the Gaussian's: another kernel gets no stray key
    assert "sigma" not in config("env=double_cartpole", "kernel=polynomial").kernel
    mine = config("env=double_cartpole", "kernel.sigma=2.0", "algo.critic.p0=5")
    assert mine.kernel.sigma == 2.0 and mine.algo.critic.p0 == 5 and mine.algo.critic.trace_decay == 0.8
    # the earlier default is the same on every plant, and the paper's settings are its own
    earlier = [config("algo=kdhp_v0", f"env={env}") for env in ("cartpole", "double_cartpole_real")]
    assert critic(earlier[0]) == critic(earlier[1]) == {"trace_decay": 0.0, "forgetting": 1.0, "p0": 1.0,
                                                       "ald_threshold": 0.01}
    assert earlier[0].kernel.sigma == earlier[1].kernel.sigma == 1.8
    assert critic(config("algo=kdhp_paper", "env=double_cartpole"))["p0"] == 1.0
    # the previous per-plant defaults stay runnable by name: the paper's lambda = 0.6 on every plant
    assert critic(config("algo=kdhp_v1")) == {"trace_decay": 0.6, "forgetting": 0.999, "p0": 1.0, "ald_threshold": 0.01}
    assert critic(config("algo=kdhp_v1", "env=cartpole_real")) == critic(config("env=cartpole_real"))
    for env in ("double_cartpole", "double_cartpole_real"):
        previous = config("algo=kdhp_v1", f"env={env}")
        assert critic(previous) == {"trace_decay": 0.6, "forgetting": 1.0, "p0": 100.0, "ald_threshold": 0.05}
        assert previous.kernel.sigma == 3.6


@pytest.mark.parametrize("env", ["cartpole", "cartpole_real", "double_cartpole", "double_cartpole_real"])
def test_kdhp_bounds_its_actors_step_on_every_plant_and_the_previous_default_keeps_its_name(env):
    from torchrl_kdhp.experiment import run_settings

    now, before = config(f"env={env}"), config("algo=kdhp_v3", f"env={env}")
    assert now.algo.actor.max_grad_norm == 0.03 and now.algo.actor.bound_mode == "projected"
    assert now.algo.actor.jacobian_at_bound == "straight_through"
    # algo=kdhp_v3 is today's algo=kdhp without the bound and the projection (the double link's exact du/dx back)
    # and without the bounded forgetting
    double = env.startswith("double")
    undo = ["algo.actor.max_grad_norm=null", "algo.actor.bound_mode=straight_through", "algo.critic.bounded_forgetting=false",
            f"algo.actor.jacobian_at_bound={'zero' if double else 'straight_through'}"]  # fmt: skip
    expected = run_settings(config(f"env={env}", *undo))
    got = run_settings(before)
    assert got.pop("algo.name") == "kdhp_v3" and expected.pop("algo.name") == "kdhp"
    assert got == expected


@pytest.mark.parametrize("env", ["cartpole", "cartpole_real", "double_cartpole", "double_cartpole_real"])
def test_kdhp_bounds_its_forgetting_and_the_default_before_keeps_its_name(env):
    from torchrl_kdhp.experiment import run_settings

    now, before = config(f"env={env}"), config("algo=kdhp_v4", f"env={env}")
    # forgetting below 1 (the single link's) is bounded; where nothing is forgotten there is nothing to bound
    assert now.algo.critic.bounded_forgetting == (now.algo.critic.forgetting < 1)
    assert (env == "cartpole") == (now.algo.critic.forgetting < 1)
    expected = run_settings(config(f"env={env}", "algo.critic.bounded_forgetting=false"))
    got = run_settings(before)
    assert got.pop("algo.name") == "kdhp_v4" and expected.pop("algo.name") == "kdhp"
    assert got == expected


def test_every_per_plant_settings_file_names_an_algo_and_an_env():
    # Hydra skips an optional file whose name matches no choice: a misspelt one would be ignored silently
    from importlib.resources import files

    conf = files("torchrl_kdhp.conf")
    algos = {p.name.removesuffix(".yaml") for p in conf.joinpath("algo").iterdir()}
    envs = {p.name.removesuffix(".yaml") for p in conf.joinpath("env").iterdir()}
    kernels = {p.name.removesuffix(".yaml") for p in conf.joinpath("kernel").iterdir()}
    names = {f"{a}_{e}" for a in algos for e in envs}
    for group, valid in (("algo_env", names), ("algo_env_kernel", {f"{n}_{k}" for n in names for k in kernels})):
        found = [p.name.removesuffix(".yaml") for p in conf.joinpath(group).iterdir() if p.name.endswith(".yaml")]
        assert found and set(found) <= valid, (group, sorted(set(found) - valid))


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


def test_scheme_1_deploys_on_the_rig_with_the_controllers_estimator_when_asked(tmp_path):
    common = ("algo=lqr", "runs=1", "env.max_steps=100", "eval.balance_steps=300", "eval.states=2", "eval.deploy=cartpole_real")
    cfg = config(*common, "eval.deploy_estimator={kind: kalman, process_std: 0.3}")
    test = FrozenTest(cfg, build_env(cfg, [cfg.seed]))
    assert test.deploy.estimator == Estimator(process_std=0.3) and not hasattr(test.env, "estimator")  # the nominal env: none
    assert FrozenTest(config(*common), build_env(cfg, [cfg.seed])).deploy.estimator is None
    run_experiment(cfg, tmp_path / "estimate")
    run_experiment(config(*common), tmp_path / "measurement")
    on_estimate, on_measurement = (ResultsFile(tmp_path / d / "results.jsonl").read()[0] for d in ("estimate", "measurement"))
    assert on_estimate["J_deploy"] == on_estimate["J_lqr_deploy"]  # LQR itself, on the rig through the estimator
    assert on_estimate["J"] == on_measurement["J"] and on_estimate["J_deploy"] != on_measurement["J_deploy"]
    with pytest.raises(ValueError, match=r"config key eval\.deploy_estimator applies only to a rig"):
        validate(config("eval.deploy_estimator={kind: kalman}"))
    with pytest.raises(ValueError, match=r"config key eval\.deploy_estimator\.process_std must be"):
        validate(config("eval.deploy=cartpole_real", "eval.deploy_estimator={kind: kalman, process_std: -1}"))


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
    assert online.finite_runs(actor, 4).all() and online.finite_runs(critic, 4).all()
    with torch.no_grad():
        next(actor.parameters())[1].view(-1)[0] = float("nan")
    critic.alpha[2, 0, 0] = float("inf")
    assert online.finite_runs(actor, 4).tolist() == [True, False, True, True]
    assert online.finite_runs(critic, 4).tolist() == [True, True, False, True]  # not fooled by scale (4,)


def _three_kdhp_runs(actor_lr: float, compile: bool = False):
    """Three KDHP runs on the single link: their env, actor, critic, loss, learner and acting policy (``compile``:
    the learner's step and its divergence check compiled)."""
    from torchrl_kdhp.actors import MLPActor, make_actor_policy
    from torchrl_kdhp.critics import KernelCritic
    from torchrl_kdhp.kernels import GaussianKernel
    from torchrl_kdhp.objectives import KDHPLoss
    from torchrl_kdhp.training import OnlineLearner

    env = make_env("cartpole", batch_size=[3], seed=0, max_steps=50)
    actor = MLPActor(in_dim=4, batch_shape=(3,), odd=True, input_scale=[0.2, 0.2, 0.05, 0.25], action_bound=10.0,
                     generator=[torch.Generator().manual_seed(i) for i in range(3)])
    critic = KernelCritic(kernel=GaussianKernel(sigma=1.8, scale=[0.2, 0.2, 0.1, 0.5]), in_dim=4, out_dim=4,
                          capacity=50, batch_shape=(3,))
    loss = KDHPLoss(actor, critic, env.plant)
    learner = OnlineLearner(loss, torch.optim.SGD(actor.parameters(), lr=actor_lr), compile=compile)
    return env, actor, critic, loss, learner, make_actor_policy(actor)


def test_a_run_whose_weights_become_non_finite_stops_there_and_the_others_go_on():
    env, actor, critic, loss, learner, policy = _three_kdhp_runs(actor_lr=1.0)
    assert loss.finite_runs().tolist() == [True, True, True]
    critic.P[1] = float("inf")  # P feeds alpha: the critic's next step makes run 1's weights non-finite
    finished = []
    state = run_protocol(env, policy, learner, max_trials=3,
                         on_finished=lambda idx, s: finished.append(idx.tolist()))
    assert finished[0] == [1] and state.diverged_step.tolist() == [-1, 1, -1]
    assert not state.success[1] and state.trials[1] == 0 and state.steps[1] == 1
    assert state.divergence(1).startswith("actor and critic diverged at step 1, in trial 1") and state.divergence(0) is None
    # an inf P makes the critic's weights NaN, and the actor, stepping on that critic in the same step, NaN too
    assert state.diverged_parts == [[], ["actor", "critic"], []]
    assert (state.steps[[0, 2]] > 1).all() and loss.finite_runs()[[0, 2]].all()


def test_divergence_is_inf_nan_or_past_the_square_root_of_the_dtypes_largest_value():
    from torchrl_kdhp.nets import any_part, divergence_bound, diverged

    for dtype in (torch.float64, torch.float32):
        bound = divergence_bound(dtype)
        assert bound == torch.finfo(dtype).max ** 0.5
        below = torch.tensor(bound, dtype=dtype) * 0.99
        assert torch.isinf(torch.tensor(bound, dtype=dtype) * 1.01 * torch.tensor(bound, dtype=dtype) * 1.01)
        t = torch.zeros(5, 3, dtype=dtype)
        t[1, 0], t[2, 1], t[3, 2], t[4, 0] = below, below * 1.02, float("nan"), -float("inf")
        assert diverged([t], 1).tolist() == [False, False, True, True, True]
        w = torch.zeros(5, 2, 2, dtype=dtype)
        w[0, 1, 1] = -below * 1.02  # the magnitude counts, not the sign
        assert diverged([t, w, torch.zeros(5, dtype=torch.long)], 1).tolist() == [True, False, True, True, True]
    assert diverged([torch.zeros(3, dtype=torch.long)], 1) is None  # no floating tensor: nothing to check
    # tensors of two dtypes, each against its own bound: 1e30 is past float32's (1.8e19), not float64's (1.3e154)
    f64, f32 = torch.zeros(3, 4, dtype=torch.float64), torch.zeros(3, 2, 2, dtype=torch.float32)
    f64[0, 1], f32[1, 0, 1] = 1e30, 1e30
    assert diverged([f64, f32], 1).tolist() == [False, True, False]
    assert diverged([f32.double(), f64], 1).tolist() == [False, False, False]
    parts = {"actor": torch.tensor([True, False, False]), "critic": torch.tensor([False, False, True])}
    assert any_part(parts, (3,)).tolist() == [True, False, True] and not any_part({}, (3,)).any()


@pytest.mark.parametrize("compile", [False, True])
def test_a_critic_that_diverges_stops_its_run_before_its_weights_become_inf_and_is_named_first(compile):
    # a finite but huge weight (past the bound, in run 1): the run stops at once, the critic named, nothing inf yet;
    # compiled, the divergence check is a generated function of its own (OnlineLearner's, with compile=True)
    env, actor, critic, loss, learner, policy = _three_kdhp_runs(actor_lr=0.0, compile=compile)  # the actor does not move
    assert (learner._check is not None) == compile
    with torch.no_grad():
        critic.alpha[1] = 1e160  # finite, past float64's bound of 1.3e154
    state = run_protocol(env, policy, learner, max_trials=2)
    assert state.diverged_step.tolist() == [-1, 1, -1] and state.diverged_parts == [[], ["critic"], []]
    assert online.finite_runs(critic, 3).all() and online.finite_runs(actor, 3).all()  # stopped before inf
    assert "past the square root of the dtype's largest value" in state.divergence(1)


def test_records_say_which_runs_diverged_and_why(tmp_path, monkeypatch):
    kdhp = ALGORITHMS["kdhp"]
    build = kdhp.build

    def poisoned(cfg, env, seeds):  # run 1's critic starts with an infinite P
        agent = build(cfg, env, seeds)
        agent.critic.P[1] = float("inf")
        return agent

    monkeypatch.setattr(kdhp, "build", poisoned)
    cfg = config("runs=2", "max_trials=3", "env.max_steps=100", "eval.balance_steps=300", "eval.states=2")
    run_experiment(cfg, tmp_path)
    records = {r["run"]: r for r in ResultsFile(tmp_path / "results.jsonl").read()}
    assert records[0]["diverged"] is None and records[0]["nonfinite"] == [] and records[0]["trials"] >= 1
    bad = records[1]
    assert not bad["success"] and bad["trials"] == 0 and bad["steps"] == 1 and "critic" in bad["nonfinite"]
    assert bad["diverged"].startswith("actor and critic diverged at step 1, in trial 1")
    assert bad["costate_slope"] is None and not math.isfinite(bad["J"])
    assert summarize(list(records.values()))["nonfinite_runs"] == 1


def test_records_appended_after_a_torn_line_never_join_it(tmp_path):
    # a process killed in the middle of a write leaves part of a line; the next append sets it aside
    results = ResultsFile(tmp_path / "results.jsonl")
    record = lambda run: {"run": run, "seed": run, "success": True, "trials": 1, "steps": 5, "J": 0.1,
                          "J_lqr": 0.1, "wall_s": 1.0}  # fmt: skip
    results.append([record(0), record(1)])
    line = json.dumps(record(2)) + "\n"
    with results.path.open("a") as f:
        f.write(line[: len(line) // 2])  # torn inside the record
    assert [r["run"] for r in results.read()] == [0, 1]
    results.append([record(3)])
    assert [r["run"] for r in results.read()] == [0, 1, 3]
    assert (tmp_path / "results.jsonl.torn").read_text() == line[: len(line) // 2] + "\n"
    with results.path.open("a") as f:
        f.write(line[:-1])  # torn between a complete record and its newline: the record is kept
    results.append([record(4)])
    assert [r["run"] for r in results.read()] == [0, 1, 3, 2, 4]
    assert results.path.read_text().endswith("\n") and (tmp_path / "results.jsonl.torn").read_text().count("\n") == 1


def test_a_frozen_policy_whose_cost_blows_up_counts_as_diverged():
    base = {"run": 0, "seed": 0, "success": True, "trials": 3, "steps": 10, "J_lqr": 0.02, "wall_s": 1.0}
    records = [dict(base, run=i, J=J) for i, J in enumerate((0.021, 0.03, float("inf"), 3e256, 0.02 * 1e6 * 0.99))]
    s = summarize(records)
    assert s["diverged"] == 2 and s["success_rate"] == 1.0
    assert s["J_mean"] == pytest.approx((0.021 + 0.03 + 0.02 * 1e6 * 0.99) / 3)


def test_resuming_with_other_settings_is_refused_and_with_more_runs_goes_on(tmp_path):
    tiny = ["env.max_steps=100", "max_trials=2", "eval.balance_steps=300", "eval.states=2"]
    run_experiment(config("runs=2", *tiny), tmp_path)
    with pytest.raises(ValueError, match=r"holds runs of other settings, so resuming there would mix them \(seed: 0 there, 100 now\)"):
        run_experiment(config("runs=3", "seed=100", *tiny), tmp_path)
    with pytest.raises(ValueError, match=r"algo.algorithm: 'kdhp' there, 'dhp' now"):
        run_experiment(config("runs=3", "algo=dhp", *tiny), tmp_path)
    assert len(ResultsFile(tmp_path / "results.jsonl").read()) == 2  # nothing added, nothing lost
    run_experiment(config("runs=3", "threads=1", *tiny), tmp_path)  # more runs, another thread count: the same settings
    assert sorted(r["run"] for r in ResultsFile(tmp_path / "results.jsonl").read()) == [0, 1, 2]


def test_a_second_experiment_in_a_directory_in_use_stops_at_once(tmp_path):
    import fcntl

    with open(tmp_path / ".lock", "a+") as held:  # another process's experiment holds the directory
        fcntl.flock(held, fcntl.LOCK_EX)
        held.write("pid 12345\n")
        held.flush()
        with pytest.raises(RuntimeError, match=r"is in use by another experiment \(pid 12345\)"):
            run_experiment(config("runs=1", "env.max_steps=100", "max_trials=1", "eval.balance_steps=300"), tmp_path)
    assert not (tmp_path / "results.jsonl").exists()


def test_a_config_error_on_the_command_line_is_one_line_and_leaves_no_directory(tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "torchrl_kdhp", "gamma=1.5", f"hydra.run.dir={run_dir}"],
                          cwd=tmp_path, capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 2 and not run_dir.exists()
    assert proc.stderr.strip().splitlines() == ["kdhp-train: config key gamma must be a number in (0, 1), got 1.5"]


def test_a_resume_logs_in_a_folder_of_its_own(tmp_path):
    cfg = config("runs=2", "env.max_steps=100", "max_trials=2", "eval.balance_steps=300", "log_every=20")
    run_experiment(cfg, tmp_path)
    (tmp_path / "results.jsonl").write_text((tmp_path / "results.jsonl").read_text().splitlines()[0] + "\n")
    run_experiment(cfg, tmp_path)  # run 1 again: its steps count from 0 again
    attempts = sorted(p.name for p in (tmp_path / "csv").iterdir())
    assert attempts == ["attempt_0", "attempt_1"]
    for a in attempts:
        rows = (tmp_path / "csv" / a / "scalars" / "trials_mean.csv").read_text().splitlines()
        steps = [int(float(r.split(",")[0])) for r in rows]
        assert steps == sorted(set(steps)) and steps[0] == 0  # no step twice in one attempt's log


@pytest.mark.parametrize("kind", ["csv", "tensorboard", "none"])
def test_the_logger_is_chosen_by_config(tmp_path, kind):
    cfg = config("runs=2", "env.max_steps=100", "max_trials=2", "eval.balance_steps=300", "log_every=20", f"logger={kind}")
    run_experiment(cfg, tmp_path)
    logged = {p.name for p in tmp_path.iterdir()} & {"csv", "tensorboard", "wandb"}
    assert logged == (set() if kind == "none" else {kind})
    if kind == "csv":
        rows = (tmp_path / "csv" / "attempt_0" / "scalars" / "trials_mean.csv").read_text().splitlines()
        assert [int(float(r.split(",")[0])) for r in rows[:2]] == [0, 20]
    if kind == "tensorboard":  # read back by tensorboard's own reader
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        events = EventAccumulator(str(tmp_path / "tensorboard" / "attempt_0"))
        events.Reload()
        steps = [e.step for e in events.Scalars("trials_mean")]
        assert steps[:2] == [0, 20] and "td_residual" in events.Tags()["scalars"]


def test_a_logger_that_is_not_installed_is_refused_before_any_work(monkeypatch):
    from torchrl_kdhp.training import results

    monkeypatch.setitem(results.LOGGERS, "wandb", "a_module_that_is_not_installed")
    with pytest.raises(ValueError, match=r"logger='wandb' needs the a_module_that_is_not_installed package.*\[wandb\]"):
        validate(config("logger=wandb"))
    with pytest.raises(ValueError, match=r"config key logger must be one of"):
        validate(config("logger=mlflow"))


def test_kdhp_train_help_keys_prints_the_keys_instead_of_training(monkeypatch, capsys):
    from torchrl_kdhp import cli

    monkeypatch.setattr(sys, "argv", ["kdhp-train", "--help-keys", "algo=dhp"])
    monkeypatch.setattr(cli, "_hydra_main", lambda: pytest.fail("--help-keys must not train"))
    cli.main()
    help_text = capsys.readouterr().out
    assert "algo.critic_lr = 0.1" in help_text and "SGD on the MLP critic" in help_text


@pytest.mark.parametrize("algo", ["kdhp", "kdhp_v1", "kdhp_v0", "kdhp_paper", "dhp", "dhp_paper", "gdhp", "adhdp", "lqr", "ddpg", "td3", "sac"])
def test_help_keys_gives_every_key_a_meaning(algo):
    from torchrl_kdhp.cli import key_help

    for env in ("cartpole", "double_cartpole_real"):
        lines = [line for line in key_help([f"algo={algo}", f"env={env}"]).splitlines() if " = " in line]
        assert len(lines) > 30 and [line for line in lines if "#" not in line] == []
        assert any(line.startswith(f"algo.name = '{algo}'") for line in lines)


def test_the_same_command_again_resumes_in_its_own_directory(tmp_path):
    common = ["algo=lqr", "env.max_steps=100", "max_trials=1", "eval.balance_steps=300", "eval.states=2", "progress=false"]

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "torchrl_kdhp", *common, *args], cwd=tmp_path, capture_output=True,
                              text=True, check=True).stdout  # fmt: skip

    first = cli("runs=1")
    again = cli("runs=2", "threads=1")  # more runs, a neutral key changed: the same directory
    run_dir = tmp_path / "outputs" / "lqr_cartpole" / "env.max_steps=100,eval.balance_steps=300,eval.states=2,max_trials=1"
    assert f"1 of 1 runs to do; run directory {run_dir}" in first
    assert f"1 of 2 runs to do, 1 kept from an earlier attempt; run directory {run_dir}" in again
    assert f"records: {run_dir / 'results.jsonl'}" in again and (run_dir / "cli.log").read_text().count("runs to do") == 2
    assert len((run_dir / "results.jsonl").read_text().splitlines()) == 2


def test_a_sweep_runs_on_hydras_submitit_launcher_resumes_there_and_makes_its_table(tmp_path, monkeypatch):
    small = ["env.max_steps=100", "max_trials=1", "eval.balance_steps=300", "eval.states=2", "seed=0"]
    sweep = ["-m", "hydra/launcher=submitit_local", "+experiment=table3", "algo=lqr", "runs=1", *small, "progress=false",
             f"hydra.sweep.dir={tmp_path / 'sweep'}"]  # fmt: skip
    for attempt in range(2):
        subprocess.run([sys.executable, "-m", "torchrl_kdhp", *sweep], cwd=tmp_path, check=True, capture_output=True)
        jobs = sorted(p for p in (tmp_path / "sweep").iterdir() if (p / "results.jsonl").exists())
        assert len(jobs) == 1
        records = [json.loads((job / "results.jsonl").read_text()) for job in jobs]
        assert [r["seed"] for r in records] == [0]  # once: the second sweep resumed, adding nothing
        logs = [(job / "cli.log").read_text() for job in jobs]
        assert all(log.count("1 of 1 runs to do") == 1 and log.count("runs to do") == attempt + 1 for log in logs)
    # reproduce_paper.py writes Table III from the sweep's job (its LQR row; the others have not run) ...
    script = load_script("reproduce_paper")
    # J_opt (iLQR, a minute) is not what this checks: a stand-in value, printed in the table's J / J_opt column
    monkeypatch.setattr(script, "j_opt", lambda cfg, out: {"J_opt": 0.5, "plant": "CartPole", "iterations": 0, "J_warm_start": 1.0})
    found = script.find_run_dirs([tmp_path / "sweep"])
    text = script.write_table("table3", tmp_path / "paper", tmp_path / "tables", 1, small, found)
    rows = {line.split(" | ")[0][2:]: line.split(" | ") for line in text.splitlines() if line.startswith("| ")}
    J = records[0]["J"]
    assert rows["LQR"][1] == "1" and rows["LQR"][6] == "100%" and rows["LQR"][8] == f"{J:.4g}" and rows["LQR"][9] == f"{J / 0.5:.3f}"
    assert all(rows[name][6] == "not run" for name in ("DHP", "KDHP", "KDHP, earlier default"))
    commit = (jobs[0] / "commit").read_text().strip()
    assert commit and f"runs made on commit {commit}," in text
    # ... and a sweep with other settings is not taken for the row: nothing matches without seed=0
    assert "not run" in script.write_table("table3", tmp_path / "paper", tmp_path / "tables", 1, small[:-1], found).split("| LQR")[1]


def test_the_baselines_frozen_check_while_learning_records_the_first_step_it_is_met(tmp_path):
    """eval.check_every: every N steps (and before learning, and at a run's last step) each learning run's
    policy is checked on the baselines' criterion; the record's step is the first check met, as found here
    by hand from the same runs learned again (each policy checked at those steps with steps_balanced), and
    checking changes nothing in the learning (the same trials as the runs learned here)."""
    every = 25
    cfg = config("runs=2", "seed=1000", "env.max_steps=100", "max_trials=40", "eval.states=4", "eval.balance_steps=300",
                 "checkpoint=false", f"eval.check_every={every}")  # fmt: skip
    summary = run_experiment(cfg, tmp_path)
    assert summary["frozen_checked"] == 2 and summary["frozen_check_every"] == [every]
    ours = sorted(ResultsFile(tmp_path / "results.jsonl").read(), key=lambda r: r["run"])
    assert all(r["frozen_check_every"] == every for r in ours)
    # by hand: the same runs learned again, each policy checked at steps 0, N, 2N, ... and at its last step
    seeds = [1000, 1001]
    env = build_env(cfg, seeds)
    agent = build_agent(cfg, env, seeds)
    states = FrozenTest(cfg, env).states
    first, ended = {}, {}

    def at(i, steps):
        held = steps_balanced(env, agent.actor[i], states, cfg.env.max_steps, seed=cfg.eval.seed)
        if i not in first and bool((held >= cfg.env.max_steps).all()):
            first[i] = steps

    def on_step(t, metrics, state):
        if (t + 1) % every == 0:
            for i in (~state.finished).nonzero().flatten().tolist():
                at(i, t + 1)

    def on_finished(idx, state):
        for i in idx.tolist():
            ended[i] = int(state.steps[i])
            at(i, ended[i])

    for i in range(2):
        at(i, 0)
    state = run_protocol(env, agent.policy, agent.learner, max_trials=cfg.max_trials, on_finished=on_finished, on_step=on_step)
    assert [r["trial_lengths"] for r in ours] == state.trial_lengths  # the same learning
    # the experiment checks the runs batched (balances_all), this by hand one run at a time (steps_balanced):
    # the trajectories may differ in the last bits, the verdicts do not (a failing state leaves the limits
    # exponentially, a balancing one stays well inside them)
    assert [r["steps_to_frozen_success"] for r in ours] == [first.get(i) for i in range(2)]
    # these seeds: run 0 meets it while learning (at a multiple of N, before its last step)
    assert first[0] % every == 0 and first[0] < ended[0]
