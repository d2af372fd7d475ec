"""KDHP learning online against the wall clock: the emulated rig driven at its control period (50 Hz).

Each control period ``k`` starts at ``t0 + k dt`` (``dt`` = the plant's 0.02 s). The controller reads the
rig's measured state, computes its action (the actor's forward pass: the *action latency*), the emulated
rig moves over the period (``env.step_and_maybe_reset``; a real rig would move on its own), and the
learner takes its step on the transition with plain tensors (``OnlineLearner.learn_tensors``, the
library's fused KDHP step: the same numbers as ``kdhp-train``'s). Then the loop sleeps until the next
period. A trial that fails resets the rig (as the operator would) and learning goes on; it never stops at
a success (``algo.critic.bounded_forgetting=true`` by default: forgetting without windup, which a run that
learns for hours needs, docs/results/soak.md).

Reported, in milliseconds: the action latency and the learning step (p50 / p99 / max), the controller's
compute per period (both), the wake-up jitter (actual start minus scheduled start), and the deadline
misses: periods whose work (action, the rig's emulation and the learning step) ended after the next
period's scheduled start. With ``--ahead-of-time`` the learning step is the package of
``torchrl_kdhp.training.export.compile_learner_step``, called at each period's start on the last transition
and returning the action: the action latency then holds the learning step, and "learning step" only the
trials' last transitions (learned at once). Written to ``--out`` as JSON (the summary, with the machine's load average at the
start and the end) beside ``<out>.npz`` (every period's timings).

    python scripts/realtime.py --periods 100000                       # about 33 minutes
    python scripts/realtime.py --periods 3000 --no-compile            # eager, a minute
    python scripts/realtime.py --periods 100000 --ahead-of-time       # the step compiled by AOTInductor
    chrt -f 50 python scripts/realtime.py --periods 100000 --ahead-of-time   # as a real-time process (SCHED_FIFO 50)
    chrt -f 50 python scripts/realtime.py --periods 100000 --ahead-of-time --prewarm   # and a masked call before each period
    python scripts/realtime.py --periods 5000 env=cartpole algo.lr_actor=10   # overrides as kdhp-train takes them
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_module

from torchrl_kdhp.actors import acting_function
from torchrl_kdhp.algorithms import build_agent
from torchrl_kdhp.experiment import code_commit, validate
from torchrl_kdhp.training import build_env

DEFAULTS = ["env=cartpole_real", "algo=kdhp", "algo.critic.bounded_forgetting=true"]
SPIN_S = 5e-4  # the last half millisecond before a period's start is waited by spinning, not sleeping
PREWARM_S = 3e-3  # with --prewarm: the masked call this long before a period's start


def make(overrides: list[str], compile: bool, seed: int):
    """The rig, the learner and the actor of ``kdhp-train`` with ``overrides`` (one run, seeded ``seed``)."""
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", overrides=[*DEFAULTS, *overrides, "runs=1", f"seed={seed}", f"compile={compile}"])
    validate(cfg)
    env = build_env(cfg, [seed])
    agent = build_agent(cfg, env, [seed])
    if agent.learner is None or agent.critic is None:
        raise ValueError(f"algo={cfg.algo.name} does not learn online with a critic; realtime.py runs KDHP or DHP")
    if agent.learner.fused_step is None and compile:
        raise RuntimeError("compiling the learning step failed (see the warning); rerun with --no-compile")
    return cfg, env, agent


def wait_until(t: float) -> None:
    """Sleep until ``SPIN_S`` before ``t`` (perf_counter seconds), then spin to it."""
    rest = t - time.perf_counter() - SPIN_S
    if rest > 0:
        time.sleep(rest)
    while time.perf_counter() < t:
        pass


def drive(env, periods: int, dt: float, warmup: int, act, learn, prewarm=None) -> dict[str, np.ndarray]:
    """Drive the rig for ``warmup`` periods as fast as it goes (compiling, untimed), then ``periods`` at
    ``dt``: each period ``u = act(x)`` on the measurement, the rig's move, then ``learn(x, u, x_next, done)``.
    ``prewarm()``, if given, is called ``PREWARM_S`` before each timed period's start (untimed), and in each
    warm-up period."""
    td = env.reset()
    t = np.zeros((periods, 5))  # scheduled start, actual start, action ready, rig moved, learned (perf_counter s)
    failures = 0
    t0 = None
    for k in range(-warmup, periods):
        if k == 0:
            t0 = time.perf_counter() + dt
        if k >= 0:
            if prewarm is not None:
                wait_until(t0 + k * dt - PREWARM_S)
                prewarm()
            wait_until(t0 + k * dt)
        elif prewarm is not None:  # its first calls untimed too (a first timed period waited 31.6 ms for the first one)
            prewarm()
        start = time.perf_counter()
        x = td["observation"]
        u = act(x)
        acted = time.perf_counter()
        td.set("action", u)
        td, td_next = env.step_and_maybe_reset(td)
        moved = time.perf_counter()
        learn(x, td["action"], td["next", "observation"], td["next", "done"].reshape(env.batch_size))
        learned = time.perf_counter()
        if k >= 0:
            t[k] = (t0 + k * dt, start, acted, moved, learned)
            failures += int(td["next", "terminated"].sum())
        td = td_next
    return {"scheduled": t[:, 0], "start": t[:, 1], "acted": t[:, 2], "moved": t[:, 3], "learned": t[:, 4],
            "failures": failures}  # fmt: skip


def run(env, agent, periods: int, dt: float, warmup: int, acting=None) -> dict[str, np.ndarray]:
    """:func:`drive` with the actor acting (``acting``: :func:`~torchrl_kdhp.actors.acting_function`'s, built once;
    default the eager ``actor.act``), then ``OnlineLearner.learn_tensors`` on the transition."""
    acting, learner = acting_function(agent.actor) if acting is None else acting, agent.learner

    @torch.no_grad()
    def act(x):
        return acting(x)

    return drive(env, periods, dt, warmup, act, lambda x, u, x_next, done: learner.learn_tensors(x, u, x_next, done=done))


class AheadOfTimeLearner:
    """The learner's step compiled ahead of time (:func:`~torchrl_kdhp.training.export.compile_learner_step`,
    an AOTInductor package written into ``directory``): the learner's state is kept here and passed to the
    package, which learns on a transition and returns the updated actor's action at its next state.

    In :func:`drive`: :meth:`act` learns on the last period's transition and acts on the new measurement
    in one call (so the action latency holds the learning step); :meth:`learn` keeps the transition for
    that, except a trial's last one, learned at once (the next measurement is the reset's, whose first action
    is the package's with learning masked off, which leaves the state as it is); :meth:`flush` learns the
    last period's. The same learning steps on the same transitions as :func:`run`."""

    def __init__(self, agent, directory: Path) -> None:
        from torchrl_kdhp.training.export import compile_learner_step

        path, state_path = compile_learner_step(agent.learner, directory / "learner.pt2")
        self.step = torch._inductor.aoti_load_package(str(path))
        saved = torch.load(state_path)
        self.names, self.state = saved["names"], saved["state"]
        self.pending = None  # the transition to learn on at the next period's start
        B, weight = agent.actor.batch_shape, next(agent.actor.parameters())
        self.zero = torch.zeros(*B, agent.actor.net.out_dim, dtype=weight.dtype)  # no action to learn from
        self.yes, self.no = torch.ones(B, dtype=torch.bool), torch.zeros(B, dtype=torch.bool)

    def __call__(self, x, u, x_next, learn, done) -> torch.Tensor:
        *self.state, u_next = self.step(*self.state, x, u, x_next, learn, done)
        return u_next

    def act(self, x: torch.Tensor) -> torch.Tensor:
        if self.pending is None:  # a trial's first period: act only
            return self(x, self.zero, x, self.no, self.no)
        return self(*self.pending, self.yes, self.no)  # its next state is x

    def prewarm(self) -> None:
        """A call with learning masked off, its results dropped: the state is left as it is (a masked step
        changes nothing, bitwise), but the package's code and the state are back in the caches, which the
        processes that ran while this one slept have evicted (the period's call then took 0.68 ms instead of
        0.86, medians over 10^5 periods: docs/benchmarks.md)."""
        if self.pending is not None:  # a trial's first period has no transition yet: nothing to warm with
            x = self.pending[2]
            self.step(*self.state, x, self.zero, x, self.no, self.no)

    def learn(self, x, u, x_next, done) -> None:
        self.pending = (x, u, x_next)
        if bool(done.any()):
            self.flush(done)

    def flush(self, done: torch.Tensor | None = None) -> None:
        if self.pending is not None:
            self(*self.pending, self.yes, self.no if done is None else done)
            self.pending = None

    def critic_size(self) -> torch.Tensor | None:
        """The kernel critic's dictionary size in the state (None for another critic)."""
        name = "loss.critic_network.count"
        return self.state[self.names.index(name)] if name in self.names else None


def run_ahead_of_time(
    env, learner: AheadOfTimeLearner, periods: int, dt: float, warmup: int, prewarm: bool = False
) -> dict[str, np.ndarray]:
    """:func:`drive` with the package (:class:`AheadOfTimeLearner`), with ``prewarm`` its masked call before
    each period; its last transition learned after the timed periods."""
    t = drive(env, periods, dt, warmup, learner.act, learner.learn, learner.prewarm if prewarm else None)
    learner.flush()
    return t


def stats(ms: np.ndarray) -> dict:
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)), "max": float(ms.max()),
            "mean": float(ms.mean())}  # fmt: skip


def summarize(t: dict, dt: float) -> dict:
    ms = lambda a, b: 1e3 * (t[b] - t[a])
    action, learn = ms("start", "acted"), ms("moved", "learned")
    late = t["learned"] > t["scheduled"] + dt  # the work ran into the next period
    return {
        "periods": len(t["start"]),
        "action_latency_ms": stats(action),
        "learning_step_ms": stats(learn),
        "controller_ms": stats(action + learn),
        "rig_emulation_ms": stats(ms("acted", "moved")),
        "wakeup_jitter_ms": stats(ms("scheduled", "start")),
        "deadline_misses": int(late.sum()),
        "trials_failed": t["failures"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--periods", type=int, default=100_000)
    parser.add_argument("--warmup", type=int, default=200, help="untimed periods first (compiling happens there)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--no-compile", dest="compile", action="store_false", help="the eager learning step")
    parser.add_argument("--ahead-of-time", action="store_true",
                        help="the learning step compiled by AOTInductor (compile_learner_step, about a minute first): "
                             "learning and acting in one call at each period's start")
    parser.add_argument("--prewarm", action="store_true",
                        help="with --ahead-of-time: a masked call of the package 3 ms before each period's start "
                             "(untimed; it changes nothing), so that the period's call finds it in the caches")
    parser.add_argument("--out", type=Path, default=Path("outputs/realtime/realtime.json"))
    parser.add_argument("overrides", nargs="*", help="kdhp-train overrides (default: env=cartpole_real algo=kdhp)")
    args = parser.parse_args()
    if args.periods < 1 or args.warmup < 0 or args.threads < 1:
        raise ValueError(f"--periods and --threads must be >= 1 and --warmup >= 0, got {args.periods}, {args.threads}, {args.warmup}")
    if args.prewarm and not args.ahead_of_time:
        raise ValueError("--prewarm needs --ahead-of-time (it warms the package's call)")
    torch.set_num_threads(args.threads)
    cfg, env, agent = make(args.overrides, args.compile, args.seed)
    dt = float(env.plant.dt)
    load_start = os.getloadavg()
    if args.ahead_of_time:
        learner = AheadOfTimeLearner(agent, args.out.parent)
        t = run_ahead_of_time(env, learner, args.periods, dt, args.warmup, prewarm=args.prewarm)
        size = learner.critic_size()
    else:
        t = run(env, agent, args.periods, dt, args.warmup, acting_function(agent.actor, compile=args.compile))
        size = getattr(agent.critic, "size", None)
    summary = {
        "command": " ".join(["python", "scripts/realtime.py", *sys.argv[1:]]),
        "commit": code_commit(), "env": cfg.env.name, "algo": cfg.algo.name, "compile": args.compile,
        "ahead_of_time": args.ahead_of_time, "prewarm": args.prewarm, "period_ms": 1e3 * dt, "dictionary": None if size is None else int(size.max()),
        "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
        "load_average_start": load_start, "load_average_end": os.getloadavg(), "scheduler": scheduler(),
        **summarize(t, dt),
    }  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=1) + "\n")
    np.savez_compressed(args.out.with_suffix(".npz"), **{k: v for k, v in t.items() if k != "failures"})
    print(json.dumps(summary, indent=1))


def scheduler() -> str:
    """This process's scheduling policy and priority as Linux names them (``chrt -f 50 python ...`` runs the loop
    as SCHED_FIFO 50: it preempts ordinary processes as soon as its period starts), or "unknown" elsewhere."""
    try:
        policy = os.sched_getscheduler(0)
    except (AttributeError, OSError):
        return "unknown"
    names = {getattr(os, k): k.removeprefix("SCHED_") for k in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
             if hasattr(os, k)}  # fmt: skip
    return f"SCHED_{names.get(policy, policy)} {os.sched_getparam(0).sched_priority}"


if __name__ == "__main__":
    main()
