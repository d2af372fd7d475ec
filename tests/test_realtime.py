"""The real-time path: a learning step on plain tensors, and scripts/realtime.py's wall-clock loop."""
from __future__ import annotations

import sys

import numpy as np
import pytest
import torch

from torchrl_kdhp.training import OnlineLearner, run_protocol

from script_loader import load_script

realtime = load_script("realtime")

SMALL = ["env.max_steps=100", "eval.states=2"]


def realtime_config(overrides):
    from hydra import compose, initialize_config_module

    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        return compose(config_name="config", overrides=overrides)


def _state(agent):
    return [p.detach().clone() for p in agent.actor.parameters()] + [agent.critic.alpha.clone(), agent.critic.size.clone()]


def test_the_real_time_loop_learns_what_the_protocol_learns():
    """scripts/realtime.py's loop (raw tensors, learn_tensors) and run_protocol with the fused learner
    (TensorDicts) run the same fused step on the same transitions: bitwise the same weights, on the rig
    (its noise, lag and resets included) and through failed trials. Bitwise on any CPU: one run each, so
    the same operations run on tensors of the same shapes (the same kernels, each element in the same
    place), and the policy's action is the actor's (``act`` and the policy's straight-through clamp give
    the same value)."""
    steps = 100
    _, env, agent = realtime.make(SMALL, compile=False, seed=3)
    t = realtime.run(env, agent, periods=steps - 20, dt=1e-4, warmup=20)  # a short period: the test's time
    assert t["failures"] >= 1  # trials failed and the rig reset within the run
    _, env2, agent2 = realtime.make(SMALL, compile=False, seed=3)
    learner = OnlineLearner(agent2.learner.loss, agent2.learner.optimizer, fused=True)
    run_protocol(env2, agent2.policy, learner, max_trials=1000, max_total_steps=steps)
    for a, b in zip(_state(agent), _state(agent2)):
        assert torch.equal(a, b)


def test_learn_tensors_is_the_fused_learning_step():
    """learn_tensors(x, u, x_next, done=...) = learn(td) of a fused learner, bitwise: both call the loss's
    fused_step on the same tensors (learn(td) reads them from the TensorDict), so the arithmetic is one."""
    _, env, agent = realtime.make(["env=cartpole", *SMALL], compile=False, seed=5)
    _, _, agent2 = realtime.make(["env=cartpole", *SMALL], compile=False, seed=5)
    fused = OnlineLearner(agent2.learner.loss, agent2.learner.optimizer, fused=True)
    td = env.reset()
    for _ in range(40):
        with torch.no_grad():
            td = agent.policy(td)
        td, td_next = env.step_and_maybe_reset(td)
        agent.learner.learn_tensors(td["observation"], td["action"], td["next", "observation"],
                                    done=td["next", "done"].reshape(1))  # fmt: skip
        fused.learn(td)
        td = td_next
    for a, b in zip(_state(agent), _state(agent2)):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match=r"batch shape \(1,\), got \(4,\)"):
        agent.learner.learn_tensors(td["observation"][0], torch.zeros(1, 1, dtype=torch.float64), td["observation"][0])


def test_the_summary_counts_deadline_misses_and_reports_latencies():
    """The timings are read from the loop's own clock: a period whose work ends after the next period's
    start is a miss; every latency is a difference of those times."""
    t = {"scheduled": np.array([0.0, 0.02, 0.04]), "start": np.array([0.0001, 0.0201, 0.0405]),
         "acted": np.array([0.0002, 0.0203, 0.0406]), "moved": np.array([0.0010, 0.0210, 0.0500]),
         "learned": np.array([0.0030, 0.0230, 0.0650]), "failures": 0}  # fmt: skip
    s = realtime.summarize(t, 0.02)
    assert s["periods"] == 3 and s["deadline_misses"] == 1  # the third ends at 0.065 > 0.06
    assert abs(s["action_latency_ms"]["max"] - 0.2) < 1e-9 and abs(s["learning_step_ms"]["max"] - 15.0) < 1e-9
    assert abs(s["wakeup_jitter_ms"]["max"] - 0.5) < 1e-9


def test_an_exported_policy_runs_without_the_package_and_acts_as_the_module(tmp_path):
    """scripts/export_policy.py on a KDHP run directory: a process with torch alone (torchrl_kdhp not
    imported) loads the program and gives the actions of the run's actor, bitwise: the exported graph is
    the ATen operations ``act`` runs (not decomposed further), on the same shapes and dtype, so each runs
    the kernel the eager call does on that CPU."""
    import json
    import subprocess

    from torchrl_kdhp import load_agent
    from torchrl_kdhp.experiment import run_experiment

    run_dir = tmp_path / "run"
    run_experiment(realtime_config(["env=cartpole", "runs=1", "max_trials=1", "env.max_steps=20", "eval.balance_steps=300",
                                    "eval.states=2", "progress=false"]), run_dir)  # fmt: skip
    script = load_script("export_policy")
    path = script.main([str(run_dir), "--run", "0", "--out", str(tmp_path / "policy.pt2")])
    x = torch.randn(7, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * torch.tensor([0.5, 0.5, 0.2, 0.5])
    code = ("import json, sys, torch; m = torch.export.load(sys.argv[1]).module(); "
            "u = m(torch.tensor(json.loads(sys.argv[2]), dtype=torch.float64)); "
            "assert 'torchrl_kdhp' not in sys.modules; print(json.dumps(u.tolist()))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code, str(path), json.dumps(x.tolist())], capture_output=True, text=True,
                         check=True, cwd=tmp_path)  # fmt: skip
    actor, _ = load_agent(run_dir, run=0)
    assert torch.equal(torch.tensor(json.loads(out.stdout), dtype=torch.float64), actor.act(x).detach())  # JSON round-trips float64


def test_an_exported_batched_learner_step_calls_no_op_of_this_package(tmp_path):
    """A batch's critic runs the block kernels (this package's ops), which a process without the package cannot
    call: the traced program has the dense tensor code instead, and takes the learner's step to rounding."""
    from torchrl_kdhp.algorithms import build_agent
    from torchrl_kdhp.critics import blocks
    from torchrl_kdhp.training import build_env
    from torchrl_kdhp.training.export import export_learner_step

    if not blocks.available():
        pytest.skip("no C compiler: the critic runs its dense code anyway")
    cfg = realtime_config(["env=cartpole", "algo=kdhp", "runs=2", "seed=5", *SMALL])
    env = build_env(cfg, [5, 6])
    agent = build_agent(cfg, env, [5, 6])
    assert agent.critic.applies_pending_in_step()  # the learner's own steps run the kernels
    step = torch.export.load(export_learner_step(agent.learner, tmp_path / "learner.pt2"))
    assert "torchrl_kdhp" not in step.graph_module.code
    g = torch.Generator().manual_seed(0)
    x = 0.05 * torch.randn(2, 4, generator=g, dtype=torch.float64)
    u, x_next = 0.5 * torch.randn(2, 1, generator=g, dtype=torch.float64), 1.1 * x
    flags = torch.ones(2, dtype=torch.bool), torch.zeros(2, dtype=torch.bool)
    u_next = step.module()(x, u, x_next, *flags)
    agent.learner.learn_tensors(x, u, x_next)
    torch.testing.assert_close(u_next, agent.actor.act(x_next).detach(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("algo", ["kdhp", pytest.param("dhp", marks=pytest.mark.slow)])  # dhp: 20 s more, one mechanism
def test_an_exported_learner_step_learns_what_the_learner_learns(tmp_path, algo):
    """export_learner_step: the program, loaded by torch alone, takes the learner's steps on the same
    transitions (through the ends of trials) and returns the updated actor's next action. The kernel critic's
    program works on the whole capacity, the learner on its filled block: the same sums in other blocking,
    so equal to rounding (measured: actions and weights within 1e-15 of their scale over these 60 steps;
    K^-1 of the near-singular Gram matrix within 2e-9 of its largest entry, its conditioning times
    rounding; a wrong sign or a missed update moves them by far more)."""
    import json
    import subprocess

    from torchrl_kdhp.algorithms import build_agent
    from torchrl_kdhp.training import build_env
    from torchrl_kdhp.training.export import export_learner_step, load_state_names

    cfg = realtime_config(["env=cartpole", f"algo={algo}", "runs=1", "seed=5", *SMALL, "env.max_steps=25"])
    env = build_env(cfg, [5])
    agent = build_agent(cfg, env, [5])
    path = export_learner_step(agent.learner, tmp_path / "learner.pt2")
    step = torch.export.load(path).module()
    td, mask, failures = env.reset(), torch.ones(1, dtype=torch.bool), 0
    for k in range(60):
        with torch.no_grad():
            td = agent.policy(td)
        td, td_next = env.step_and_maybe_reset(td)
        x, u, x_next, done = td["observation"], td["action"], td["next", "observation"], td["next", "done"].reshape(1)
        if k == 0 and algo == "kdhp":  # a process with torch alone runs the same program on the same first transition
            code = ("import json, sys, torch; m = torch.export.load(sys.argv[1]).module(); "
                    "a = [torch.tensor(v, dtype=torch.float64) for v in json.loads(sys.argv[2])]; "
                    "u = m(*a, torch.tensor([True]), torch.tensor([False])); "
                    "assert 'torchrl_kdhp' not in sys.modules; print(json.dumps(u.tolist()))")  # fmt: skip
            args = json.dumps([x.tolist(), u.tolist(), x_next.tolist()])
            out = subprocess.run([sys.executable, "-c", code, str(path), args], capture_output=True, text=True, check=True,
                                 cwd=tmp_path)  # fmt: skip
            alone = torch.tensor(json.loads(out.stdout), dtype=torch.float64)
        agent.learner.learn_tensors(x, u, x_next, done=done)
        u_next = step(x, u, x_next, mask, done)
        if k == 0 and algo == "kdhp":
            assert torch.equal(alone, u_next)
        scale = float(agent.actor.act(x_next).abs().max())
        torch.testing.assert_close(u_next, agent.actor.act(x_next), rtol=0, atol=1e-12 * max(scale, 1.0))
        failures += int(done)
        td = td_next
    assert failures >= 2  # trials ended (25 steps balanced, or failed) and the traces were cleared
    ours = dict(agent.learner.loss.named_parameters()) | dict(agent.learner.loss.named_buffers())
    exported = step.state_dict()
    for i, name in enumerate(load_state_names(path)):
        a, b = exported[f"state_{i}"], ours[name.removeprefix("loss.")].detach()
        if not a.is_floating_point():
            assert torch.equal(a, b), name
            continue
        tol = (1e-6 if name.endswith("Kinv") else 1e-12) * float(b.abs().max().clamp_min(1e-300))
        torch.testing.assert_close(a, b, rtol=0, atol=tol, msg=name)


def test_export_learner_step_refuses_what_it_cannot_export(tmp_path):
    from torchrl_kdhp.algorithms import build_agent
    from torchrl_kdhp.training import build_env
    from torchrl_kdhp.training.export import export_learner_step

    cfg = realtime_config(["env=cartpole", "runs=1", *SMALL])
    env = build_env(cfg, [0])
    agent = build_agent(cfg, env, [0])
    adam = OnlineLearner(agent.learner.loss, torch.optim.Adam(agent.actor.parameters(), lr=0.1))
    with pytest.raises(ValueError, match="plain SGD steps .*got the optimizer Adam"):
        export_learner_step(adam, tmp_path / "a.pt2")
    momentum = OnlineLearner(agent.learner.loss, torch.optim.SGD(agent.actor.parameters(), lr=0.1, momentum=0.9))
    with pytest.raises(ValueError, match=r"no momentum.*got \{'momentum': 0.9\}"):
        export_learner_step(momentum, tmp_path / "m.pt2")
    cfg = realtime_config(["env=cartpole", "runs=1", "model=learned", *SMALL])
    learned = build_agent(cfg, env, [0])
    with pytest.raises(ValueError, match="a learned model's update is not in the fused step"):
        export_learner_step(learned.learner, tmp_path / "l.pt2")
    assert not any(tmp_path.iterdir())  # refused before any work


@pytest.mark.slow  # AOTInductor builds the package for about a minute
def test_a_learner_step_compiled_ahead_of_time_learns_what_the_learner_learns(tmp_path):
    """compile_learner_step: the package, a function of the saved state and the transition, takes the
    learner's steps (through the ends of trials) and returns the updated actor's next action, to rounding
    (generated kernels sum in their own order; measured within 1e-13 of the actions' scale over 60 steps)."""
    from torchrl_kdhp.algorithms import build_agent
    from torchrl_kdhp.training import build_env
    from torchrl_kdhp.training.export import compile_learner_step

    cfg = realtime_config(["env=cartpole", "runs=1", "seed=5", *SMALL, "env.max_steps=25", "algo.critic.capacity=60"])
    env = build_env(cfg, [5])
    agent = build_agent(cfg, env, [5])
    path, state_path = compile_learner_step(agent.learner, tmp_path / "learner.pt2")
    step = torch._inductor.aoti_load_package(str(path))
    saved = torch.load(state_path)
    state, mask, ends = saved["state"], torch.ones(1, dtype=torch.bool), 0
    td = env.reset()
    for _ in range(60):
        with torch.no_grad():
            td = agent.policy(td)
        td, td_next = env.step_and_maybe_reset(td)
        x, u, x_next, done = td["observation"], td["action"], td["next", "observation"], td["next", "done"].reshape(1)
        agent.learner.learn_tensors(x, u, x_next, done=done)
        *state, u_next = step(*state, x, u, x_next, mask, done)
        torch.testing.assert_close(u_next, agent.actor.act(x_next), rtol=0, atol=1e-12)
        ends += int(done)
        td = td_next
    assert ends >= 2
    ours = dict(agent.learner.loss.named_parameters()) | dict(agent.learner.loss.named_buffers())
    for name, value in zip(saved["names"], state):
        b = ours[name.removeprefix("loss.")].detach()
        if value.is_floating_point():
            tol = (1e-6 if name.endswith("Kinv") else 1e-12) * float(b.abs().max().clamp_min(1e-300))
            torch.testing.assert_close(value, b, rtol=0, atol=tol, msg=name)
        else:
            assert torch.equal(value, b), name


@pytest.mark.slow  # AOTInductor builds the package for about a minute
@pytest.mark.parametrize("prewarm", [False, True])
def test_the_ahead_of_time_loop_learns_what_the_real_time_loop_learns(tmp_path, prewarm):
    """scripts/realtime.py --ahead-of-time: learning at each period's start on the last transition, then
    acting, takes the same learning steps on the same transitions as the loop that acts and then learns,
    through the trials' ends: the same weights to rounding (generated kernels); with ``--prewarm``'s masked
    call before each period too (it changes nothing). On the nominal plant: on the rig an encoder count
    that a last bit flips changes the measured velocity by a count over dt, and the two runs' trajectories
    part."""
    steps, small = 100, ["env=cartpole", *SMALL, "env.max_steps=30"]
    _, env, agent = realtime.make(small, compile=False, seed=3)
    realtime.run(env, agent, periods=steps - 20, dt=1e-4, warmup=20)
    _, env2, agent2 = realtime.make(small, compile=False, seed=3)
    learner = realtime.AheadOfTimeLearner(agent2, tmp_path)
    realtime.run_ahead_of_time(env2, learner, periods=steps - 20, dt=1e-4, warmup=20, prewarm=prewarm)
    ours = dict(zip(learner.names, learner.state))
    assert agent.critic.size.item() > 3  # the dictionary grew: it learned
    for name, p in agent.learner.loss.named_parameters():
        torch.testing.assert_close(ours[f"loss.{name}"], p.detach(), rtol=0, atol=1e-10 * float(p.abs().max()))
    assert torch.equal(learner.critic_size(), agent.critic.size)
