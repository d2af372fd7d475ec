"""Micro-benchmarks of torchrl-kdhp, one section per subcommand.

    python scripts/bench.py critic            # kernel critic: ALD test + RLS-TD step
    python scripts/bench.py critic --write    # ... and update docs/benchmarks.md
    python scripts/bench.py learner           # all three learner parts below (add --compiled, --write)
    python scripts/bench.py learner step      # one complete online learning step, one run, d = 25/100/400
    python scripts/bench.py learner throughput  # learner-steps/s for R = 1, 10, 100, 1000 batched runs, memory
    python scripts/bench.py learner bound     # flops per step, this CPU's flop rate, our ratio to the bound
    python scripts/bench.py learner aoti      # the learning step compiled ahead of time (AOTInductor) vs compile=true
    python scripts/bench.py learner deferred  # the compiled step with K^-1's update deferred vs in place, R = 100
    python scripts/bench.py rig               # the emulated rig's control period: TorchRL step, advance, compiled
    python scripts/bench.py --quick           # a short step + throughput, compile=true and false; last line: JSON

Each section prints a markdown table; ``--write`` replaces that section of
docs/benchmarks.md (its ``## <title>`` heading up to the next ``## ``), leaving the
other sections alone.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_module

import realtime  # scripts/realtime.py (scripts/ is on sys.path when this file runs)
from torchrl_kdhp.actors import acting_function
from torchrl_kdhp.algorithms import build_agent
from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.kernels import GaussianKernel
from torchrl_kdhp.training import build_env
from torchrl_kdhp.training.protocol import run_protocol

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
F64 = torch.float64


# ------------------------------------------------------------------ helpers
def machine() -> str:
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    nproc = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (
        f"{model}; nproc {nproc}; default torch threads {torch.get_num_threads()}; "
        f"torch {torch.__version__}; Python {platform.python_version()}; "
        f"load average at start {os.getloadavg()[0]:.2f}"
    )


def stats_us(samples: list[float]) -> tuple[float, float]:
    a = np.asarray(samples) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def write_section(title: str, body: str) -> None:
    """Replace (or append) the ``## title`` section of docs/benchmarks.md."""
    DOC.parent.mkdir(parents=True, exist_ok=True)
    text = DOC.read_text() if DOC.exists() else "# Benchmarks\n"
    section = f"## {title}\n\n{body.rstrip()}\n"
    pattern = re.compile(rf"^## {re.escape(title)}\n.*?(?=^## |\Z)", re.S | re.M)
    if pattern.search(text):
        text = pattern.sub(lambda _: section + "\n", text).rstrip() + "\n"
    else:
        text = text.rstrip() + "\n\n" + section
    DOC.write_text(text)


def finish_section(title: str, text: str, command: str, host: str, header: str, rows: list[str], write: bool) -> str:
    """A section's body (``text``, the command, the date, the machine line ``host``, the table), printed, and
    with ``write`` written to docs/benchmarks.md under ``## title``."""
    body = "\n".join([text, "", f"- command: `{command}`", f"- date: {datetime.date.today().isoformat()}",
                      f"- machine: {host}", "", header, *rows])  # fmt: skip
    print(body, flush=True)
    if write:
        write_section(title, body)
    return body


# ------------------------------------------------------------ kernel critic
STATE_SCALE = [0.2, 0.2, 0.1, 0.5]  # the pendulum's kernel input scale (env.kernel_scale of conf/env/cartpole.yaml)


def prefilled_critic(size: int, R: int, td_mode: str, seed: int) -> KernelCritic:
    """A full dictionary of ``size`` points per learner, built by the ALD test itself."""
    batch = (R,) if R > 1 else ()
    critic = KernelCritic(
        kernel=GaussianKernel(sigma=1.8, scale=STATE_SCALE), in_dim=4, out_dim=4, capacity=size,
        ald_threshold=1e-3, batch_shape=batch, td_mode=td_mode,
    )
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor(STATE_SCALE, dtype=F64)
    samples = 3.0 * scale * torch.randn(*batch, 4 * size, 4, generator=g, dtype=F64)
    critic.build_dictionary(samples)
    if not bool((critic.size == size).all()):
        raise RuntimeError(f"could not prefill the dictionary to {size}: {critic.size.min()}")
    return critic


def time_critic(size: int, R: int, td_mode: str, repeats: int, seed: int = 0) -> dict[str, float]:
    critic = prefilled_critic(size, R, td_mode, seed)
    batch = critic.batch_shape
    g = torch.Generator().manual_seed(seed + 1)
    scale = torch.tensor(STATE_SCALE, dtype=F64)
    x = scale * torch.randn(repeats + 10, *batch, 4, generator=g, dtype=F64)
    x_next = x + 0.02 * scale * torch.randn(x.shape, generator=g, dtype=F64)
    grad_cost = 0.5 * x
    D = torch.eye(4, dtype=F64) + 0.02 * torch.randn(*x.shape, 4, generator=g, dtype=F64)
    ald, td, total = [], [], []
    for i in range(repeats + 10):
        t0 = time.perf_counter()
        critic.add_to_dictionary(x[i])  # full dictionary: the ALD test, no insertion
        t1 = time.perf_counter()
        critic.td_update(x[i], x_next[i], grad_cost[i], D=D[i], gamma=0.95)
        t2 = time.perf_counter()
        if i >= 10:  # warm-up
            ald.append(t1 - t0)
            td.append(t2 - t1)
            total.append(t2 - t0)
    out = {}
    for name, samples in (("ald", ald), ("td", td), ("total", total)):
        out[f"{name}_med"], out[f"{name}_p99"] = stats_us(samples)
    out["per_run"] = out["total_med"] / R
    return out


def bench_critic(args: argparse.Namespace) -> str:
    host = machine()  # before the runs, so the load average is other jobs', not ours
    rows = []
    header = (
        "| threads | td_mode | d | R | ALD test median / p99 (us) | RLS-TD step median / p99 (us) "
        "| ALD + TD median / p99 (us) | per run-step (us) | repeats |\n"
        "| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )
    default_threads = torch.get_num_threads()
    threads = [int(t) for t in args.threads.split(",")] if args.threads else [default_threads]
    skipped = [
        "lstd at d = 400, R = 100: P is (d n)^2 = 1600^2 float64 = 20 MB per learner, "
        "2 GB for 100 learners; not run."
    ]
    configs = [
        (th, td_mode, size, R)
        for th in threads
        for td_mode in ("bootstrap", "lstd")
        for size in (25, 100, 400)
        for R in (1, 100)
        if not (td_mode == "lstd" and size == 400 and R == 100)
    ]
    for th, td_mode, size, R in configs:
        torch.set_num_threads(th)
        work = size * size * (4 if td_mode == "lstd" else 1) ** 2 * R
        repeats = int(np.clip(args.budget / max(work, 1), 30, args.repeats))
        r = time_critic(size, R, td_mode, repeats)
        row = (
            f"| {th} | {td_mode} | {size} | {R} | {r['ald_med']:.1f} / {r['ald_p99']:.1f} "
            f"| {r['td_med']:.1f} / {r['td_p99']:.1f} | {r['total_med']:.1f} / {r['total_p99']:.1f} "
            f"| {r['per_run']:.2f} | {repeats} |"
        )
        print(row if rows else header + "\n" + row, flush=True)
        rows.append(row)
    torch.set_num_threads(default_threads)
    command = "PYTHONPATH=. python scripts/bench.py critic" + (f" --threads {args.threads}" if args.threads else "")
    command += " --write" if args.write else ""
    body = "\n".join(
        [
            "One ALD test (`add_to_dictionary` on a full dictionary, so the test without insertion) "
            "followed by one RLS-TD step (`td_update` with a 4 x 4 `D`), Gaussian kernel (sigma 1.8, "
            f"input scale {STATE_SCALE}), in_dim = out_dim = 4, float64, CPU; capacity = d, the "
            "dictionary prefilled by ALD. R = 1 is `batch_shape=()`, R = 100 one batched critic of "
            "100 independent learners. Times per call, median and 99th percentile over the repeats "
            "(after 10 warm-up calls); \"per run-step\" is the ALD + TD median divided by R.",
            "",
            f"- command: `{command}`",
            f"- date: {datetime.date.today().isoformat()}",
            f"- machine: {host}",
            "- note: the machine is shared with other jobs (see the load average): medians and p99 include "
            "their interference; compare rows of one run, not across runs.",
            "- threads: with another busy process on the 2-core machine, the 2-thread rows were 10x to 50x "
            "slower in an earlier run (OpenMP threads waiting for a descheduled peer), the 1-thread rows "
            "unchanged: with concurrent runs, use one torch thread per process.",
            "",
            header,
            *rows,
            "",
            *[f"Skipped: {s}" for s in skipped],
        ]
    )
    if args.write:
        write_section("Kernel critic", body)
        print(f"wrote the 'Kernel critic' section of {DOC}")
    return body


# ------------------------------------------------------- complete learning step
def learner_config(*overrides: str):
    """The experiment config with ``overrides`` (the algo is among them)."""
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        return compose(config_name="config", overrides=["progress=false", *overrides])


KDHP = "kdhp_v0"  # the KDHP settings docs/benchmarks.md was measured with (RLS-TD(0), no forgetting)
TABLE3_DICT = 54  # the mean dictionary size at the end of Table III's KDHP runs: the throughput's starting size
THROUGHPUT_RUNS = (1, 10, 100, 1000)  # the batch sizes of `learner throughput` (its --runs default)


def build_learner(R: int, *, algo: str = KDHP, dtype: str = "float64", capacity: int | None = None,
                  fill: int | None = None, compiled: bool = False, seed: int = 0, extra: tuple[str, ...] = ()):
    """Env and agent of the default config for R runs; with ``capacity``, a dictionary of that capacity, prefilled
    by ALD to ``fill`` elements (default: full); ``fill`` alone prefills the config's capacity that far. ``extra``:
    more config overrides (``key=value``), last."""
    overrides = [f"algo={algo}", f"dtype={dtype}", f"compile={str(compiled).lower()}"]
    if capacity is not None:
        overrides.append(f"algo.critic.capacity={capacity}")
    cfg = learner_config(*overrides, *extra)
    seeds = list(range(seed, seed + R))
    env = build_env(cfg, seeds)
    agent = build_agent(cfg, env, seeds)
    fill = capacity if fill is None else fill
    if fill is not None:
        critic = agent.critic
        g = torch.Generator().manual_seed(seed)
        scale = torch.tensor(list(cfg.env.kernel_scale), dtype=critic.points.dtype)
        for _ in range(200):  # ALD on wide random states, a few at a time, until every dictionary has ``fill``
            short = critic.size < fill
            if not bool(short.any()):
                break
            draws = 3.0 * scale * torch.randn(R, 4, 4, generator=g, dtype=scale.dtype)
            for j in range(draws.shape[1]):
                critic.add_to_dictionary(draws[:, j], mask=critic.size < fill)
        if not bool((critic.size == fill).all()):
            raise RuntimeError(f"could not prefill the dictionary to {fill}: {int(critic.size.min())} to {int(critic.size.max())}")
    return env, agent


def time_protocol(env, agent, steps: int, after_step=None, tensor_loop: bool | None = None) -> np.ndarray:
    """Seconds of each complete protocol step as ``run_protocol`` runs it (policy, env step and resets, learn, trial
    bookkeeping; on plain tensors where it can, ``tensor_loop``: False for TorchRL's ``step_and_maybe_reset`` and
    ``learn(td)``); ``after_step()``, if given, runs after each step's time stamp (its cost falls in the next
    step's interval)."""
    stamps = [time.perf_counter()]

    def on_step(t, metrics, state):
        stamps.append(time.perf_counter())
        if after_step is not None:
            after_step()

    run_protocol(env, agent.policy, agent.learner, max_total_steps=steps, on_step=on_step, tensor_loop=tensor_loop)
    return np.diff(np.asarray(stamps))[1:]  # the first interval includes the reset


def time_realtime(env, agent, steps: int, acting=None) -> np.ndarray:
    """Seconds of the controller's part of each step on the real-time path, ``scripts/realtime.py``'s loop with no
    wall clock to wait for: the actor on the state tensor (``acting``, :func:`~torchrl_kdhp.actors.acting_function`'s;
    default the eager one), then ``OnlineLearner.learn_tensors`` on the transition; the env's step in between (the
    plant, on a rig the world) is not timed."""
    t = realtime.run(env, agent, steps, dt=0.0, warmup=0, acting=acting)
    return (t["acted"] - t["start"]) + (t["learned"] - t["moved"])


def bench_step(args: argparse.Namespace) -> str:
    host = machine()
    sizes = (100,) if args.quick else (25, 100, 400)
    dtypes = ("float64",) if args.quick else ("float64", "float32")
    modes = (False, True) if args.compiled else (False,)
    steps = 300 if args.quick else args.steps
    header = (
        "| path | dtype | compile | d | p10 (ms) | median (ms) | p99 (ms) | steps |\n"
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |"
    )
    rows, results = [], {}
    timers = {  # (env, agent, steps, acting) -> seconds of each step
        "protocol": lambda e, a, n, acting: time_protocol(e, a, n),
        "protocol, TorchRL step": lambda e, a, n, acting: time_protocol(e, a, n, tensor_loop=False),
        "real-time": lambda e, a, n, acting: time_realtime(e, a, n, acting),
    }
    for path, time_path in timers.items():
        for dtype in dtypes:
            for compiled in modes:
                if path == "protocol, TorchRL step" and not compiled:
                    continue  # compile=false has no fused step: its protocol steps through TorchRL anyway
                for d in sizes:
                    env, agent = build_learner(1, dtype=dtype, capacity=d, compiled=compiled)
                    acting = acting_function(agent.actor, compile=compiled)  # the real-time path's, as realtime.py's
                    timer = lambda e, a, n: time_path(e, a, n, acting)  # noqa: E731
                    timer(env, agent, 30)  # warm-up (and compilation)
                    dts = timer(env, agent, steps) * 1e3
                    p10, med, p99 = (float(v) for v in np.percentile(dts, [10, 50, 99]))
                    results[(path, dtype, compiled, d)] = (med, p99)
                    row = (f"| {path} | {dtype} | {'true' if compiled else 'false'} | {d} | {p10:.3f} | {med:.3f} "
                           f"| {p99:.3f} | {len(dts)} |")  # fmt: skip
                    print(row if rows else header + "\n" + row, flush=True)
                    rows.append(row)
    args.results["step"] = results
    body = "\n".join([
        "path = protocol: one complete online learning step of one run (R = 1), as `run_protocol` runs it: the policy, "
        "the env's step (resets included; with compile = true on plain tensors, `run_protocol`'s `tensor_loop`, "
        "else TorchRL's `env.step_and_maybe_reset`), the plant's Jacobians and cost gradient, the ALD test, "
        "the kernel RLS-TD step, the actor's forward/backward and SGD step, the trial bookkeeping. KDHP, default "
        "config of its time (`algo=kdhp_v0`: Gaussian sigma 1.8, bootstrap RLS-TD(0) critic, odd 4-5-1 actor) with the dictionary "
        "prefilled by ALD to its capacity d (so every step runs the full ALD test, without insertion). "
        "compile = true: the same step with `compile=true` (the critic's step and the actor's gradient fused "
        "in `KDHPLoss.fused_step` through `torch.compile`, the acting policy and the env's dynamics compiled; "
        "the SGD step eager). path = protocol, TorchRL step: the same with `tensor_loop=False` (TorchRL's "
        "`step_and_maybe_reset` and `learn(td)`, TensorDicts each step). "
        "Wall time between consecutive protocol steps after 30 warm-up steps. path = real-time: the controller's "
        "part of a step on `scripts/realtime.py`'s path (the actor on the state tensor, then "
        "`OnlineLearner.learn_tensors`: no TensorDict inside; the env's step between them not timed). "
        "One torch thread. On the shared "
        "2-core machine the distribution is bimodal: steps that kept the CPU (about p10 to the median) and "
        "steps preempted by the other jobs for a few ms (the upper quartile and p99).",
        "",
        f"- command: `python scripts/bench.py learner step{' --compiled' if args.compiled else ''} --steps {steps}`",
        f"- date: {datetime.date.today().isoformat()}",
        f"- machine: {host}",
        "",
        header,
        *rows,
    ])
    if args.write:
        write_section("Complete learning step", body)
    return body


def state_bytes(env, agent) -> int:
    """Bytes of the learner's state: actor parameters and gradients, critic parameters/buffers, env state."""
    tensors = [p for p in agent.actor.parameters()] + [p.grad for p in agent.actor.parameters() if p.grad is not None]
    if agent.critic is not None:
        tensors += list(agent.critic.parameters()) + list(agent.critic.buffers())
        tensors += [p.grad for p in agent.critic.parameters() if p.grad is not None]
    tensors.append(env.state)
    return sum(t.numel() * t.element_size() for t in tensors)


def time_batched(env, agent, R: int, steps: int, tensor_loop: bool | None = None) -> tuple[float, np.ndarray]:
    """The median seconds of a batched protocol step of R runs over steps 100 to 100 + n (n = ``steps``, fewer for
    R = 1000), and the timed steps' seconds; the first 100 (warm-up, compilation) untimed."""
    n = max(50, steps // max(1, R // 100))
    dts = time_protocol(env, agent, n + 100, tensor_loop=tensor_loop)[100:]
    return float(np.median(dts)), dts


def bench_throughput(args: argparse.Namespace) -> str:
    host = machine()
    Rs = (1, 100) if args.quick else args.runs
    kdhp = KDHP if args.quick else args.kdhp
    algos = (kdhp,) if args.quick else (kdhp, "dhp")
    modes = (False, True) if args.compiled else (False,)
    steps = 200 if args.quick else args.steps
    rate64, bandwidth = matmul_rate(torch.float64), memory_bandwidth()
    header = (
        "| algo | compile | R | ms per batched step (median) | learner-steps/s | mean dictionary "
        "| learner state (MB) | steps | bound: MFLOP / MB per batched step | bound learner-steps/s | measured / bound |"
        "\n| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )
    rows, results = [], {}
    for algo in algos:
        for compiled in modes:
            for R in Rs:
                env, agent = build_learner(R, algo=algo, compiled=compiled, fill=TABLE3_DICT if algo == kdhp else None,
                                           extra=tuple(args.set) if algo == kdhp else ())
                med, dts = time_batched(env, agent, R, steps)
                rate = R / med
                results[(algo, compiled, R)] = rate
                size = f"{float(agent.critic.size.double().mean()):.0f}" if algo == kdhp else "-"
                if algo == kdhp and R == 100:
                    args.results["dict_R100"] = round(float(agent.critic.size.double().mean()), 1)
                bound = "| - | - | - |"
                if algo == kdhp:  # the arithmetic and the memory traffic at the mean dictionary, whichever is slower
                    d = round(float(agent.critic.size.double().mean()))
                    flops, moved = R * step_flops(d)["total"], R * step_bytes(d)
                    best = R / max(flops / rate64, moved / bandwidth)
                    bound = f"| {flops / 1e6:.2f} / {moved / 1e6:.2f} | {best:,.0f} | {best / rate:,.0f} |"
                    if R == 100:
                        args.results["bound_R100"] = round(best, 1)
                row = (f"| {algo} | {'true' if compiled else 'false'} | {R} | {med * 1e3:.3f} | {rate:,.0f} "
                       f"| {size} | {state_bytes(env, agent) / 1e6:.2f} | {len(dts)} {bound}")
                print(row if rows else header + "\n" + row, flush=True)
                rows.append(row)
    if args.quick:  # dictionaries of Table III's size that stay there (full: every step's ALD test, no insertion);
        # and the R = 100 row's learner stepped through TorchRL (tensor_loop=False), for the ratio
        for name, capacity, fill, loop in (("full54", TABLE3_DICT, None, None), ("torchrl", None, TABLE3_DICT, False)):
            env, agent = build_learner(100, compiled=True, capacity=capacity, fill=fill)
            med, _ = time_batched(env, agent, 100, steps, tensor_loop=loop)
            args.results[f"R100_{name}"] = 100 / med
            what = f"dictionaries full at {TABLE3_DICT}" if name == "full54" else "TorchRL's step (tensor_loop=false)"
            print(f"{KDHP}, compile=true, R = 100, {what}: {med * 1e3:.3f} ms, {100 / med:,.0f} learner-steps/s", flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    args.results["throughput"] = results
    body = "\n".join([
        "Learner-steps per second (runs x steps / s) of R runs batched in one learner (one env of batch size R, "
        f"one actor/critic of batch shape (R,)), default config with KDHP as `algo={kdhp}`, its dictionaries prefilled by ALD to "
        f"{TABLE3_DICT} elements (Table III's runs end at about that size) and growing online from there as in "
        f"`kdhp-train` (capacity 300); timed over steps 100 to 100 + n of a fresh learner (n = {steps}, "
        f"{max(50, steps // 10)} for R = 1000), median time per batched step; one torch thread; compile = true as "
        "in \"Complete learning step\" (DHP: its plant derivatives, acting and env dynamics compiled). "
        "\"learner state\" counts the actor's "
        "parameters and gradients, the critic's parameters and buffers (the dictionary and alpha padded to the "
        "capacity, K^-1 and P to their allocated slots) and the env state. The bound (KDHP) is the batched "
        "step's arithmetic, R times "
        "`step_flops` at the mean dictionary, over this CPU's float64 matmul rate "
        f"({rate64 / 1e9:.1f} GFLOP/s, one thread), or its memory traffic, R times `step_bytes` (K^-1 read, P "
        "read and written, the dictionary and alpha), over its copy bandwidth "
        f"({bandwidth / 1e9:.1f} GB/s read plus written, one thread), whichever takes longer; \"measured / "
        "bound\" is how many times slower the measured step is than that.",
        "",
        f"- command: `python scripts/bench.py learner throughput{' --compiled' if args.compiled else ''} --steps {steps}"
        f"{'' if args.quick or tuple(args.runs) == THROUGHPUT_RUNS else ' --runs ' + ','.join(map(str, args.runs))}"
        f"{'' if kdhp == KDHP else ' --kdhp ' + kdhp}{''.join(' --set ' + o for o in args.set)}`",
        f"- date: {datetime.date.today().isoformat()}",
        f"- machine: {host}",
        f"- peak memory of the whole benchmark process (`ru_maxrss`, torch + hydra + torchrl imported, every "
        f"configuration above): {peak:.0f} MiB",
        "",
        header,
        *rows,
    ])
    if args.write:
        write_section("Throughput and memory", body)
    return body


def step_flops(d: int, n: int = 4, m: int = 1, hidden: int = 5) -> dict[str, int]:
    """Floating-point operations of one KDHP learning step of one run (bootstrap critic, dictionary d).

    Counted from the formulas (a multiply-add is 2 flops; exp, sin, cos count 1): what any implementation
    must compute, whatever its overheads.
    """
    kernel = d * (3 * n + 2)                      # one Gaussian feature row: diff, square, sum, scale, exp
    critic = (
        3 * kernel                                # k(x_t) for ALD, k(x_t) and k(x_{t+1}) for TD
        + 2 * d * d + 2 * d                       # ALD: c = K^-1 k, delta = k_tt - k.c (eqs. 11, 12)
        + 2 * 2 * d * n + 2 * n * n               # lambda(x_t), lambda(x_{t+1}), D^T lambda
        + 2 * d * d + 2 * d + d                   # P k, k^T P k, the gain (eq. 15)
        + 2 * d * n                               # alpha += g err^T (eq. 16)
        + 2 * d * d                               # P -= v v^T (eq. 17)
        + kernel + 2 * d * n                      # lambda(x_{t+1}) again for the actor (eq. 19)
    )
    deriv = 4 * (n + 10)                          # one evaluation of eq. (28)
    rk4 = 4 * deriv + 4 * 2 * n                   # an RK4 step
    plant = rk4 + (n + 1) * 2 * rk4 + 2 * n * n   # the env's step, the replicated reverse pass (F, G, dc)
    net = 2 * hidden * n + hidden + 4 * hidden + 2 * hidden * m  # one net: layer 1, sigmoid, layer 2
    actor = (
        2 * 2 * net                               # the policy's forward (odd: net(s) - net(-s))
        + 2 * 2 * net * 3                         # forward + input-gradient backward for du/dx
        + 2 * 2 * net * 3                         # forward + parameter backward for eq. (19)
        + 2 * (n * hidden + 2 * hidden + hidden * m)  # the SGD step
    )
    D = 2 * n * m * n + 2 * n * m                 # D = F + G du/dx, total dc/dx
    return {"critic": critic, "plant": plant, "actor": actor + D, "total": critic + plant + actor + D}


def matmul_rate(dtype: torch.dtype, size: int = 1024, repeats: int = 10) -> float:
    """This CPU's flop rate on a large matmul with the current thread count (best of ``repeats``)."""
    a, b = torch.randn(size, size, dtype=dtype), torch.randn(size, size, dtype=dtype)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * size**3 / best


def step_bytes(d: int, n: int = 4) -> int:
    """Bytes one KDHP learning step of one run must move at least (bootstrap critic, float64, dictionary d):
    K^-1 read for the ALD test, P read and written by the rank-1 update (eqs. 15, 17), the dictionary read for
    the three feature rows and alpha read and written; the actor's and the plant's few hundred bytes aside.
    The critic's d x d matrices dominate from d of about 10 on."""
    return 8 * (d * d + 2 * d * d + 3 * d * n + 2 * d * n)


def memory_bandwidth(megabytes: int = 256, repeats: int = 5) -> float:
    """This CPU's copy bandwidth, bytes read plus written per second, one thread (best of ``repeats``)."""
    src = torch.ones(megabytes * 2**20 // 8, dtype=torch.float64)
    dst = torch.empty_like(src)
    dst.copy_(src)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        dst.copy_(src)
        best = min(best, time.perf_counter() - t0)
    return 2 * src.numel() * 8 / best


def bench_bound(args: argparse.Namespace) -> str:
    host = machine()
    rate64, rate32 = matmul_rate(torch.float64), matmul_rate(torch.float32)
    measured = args.results.get("step", {})
    header = (
        "| d | flops per step (critic / plant / actor / total) | bound f64 (us) | measured median f64, compile "
        "false / true (ms) | ratio measured / bound, false / true |\n| ---: | --- | ---: | ---: | ---: |"
    )
    rows = []
    for d in (25, 100, 400):
        f = step_flops(d)
        bound_us = f["total"] / rate64 * 1e6
        med = [measured.get(("float64", c, d), (float("nan"),))[0] for c in (False, True)]
        ratio = [m * 1e3 / bound_us for m in med]
        rows.append(f"| {d} | {f['critic']:,} / {f['plant']:,} / {f['actor']:,} / {f['total']:,} | {bound_us:.2f} "
                    f"| {med[0]:.3f} / {med[1]:.3f} | {ratio[0]:,.0f} / {ratio[1]:,.0f} |")
    print(header + "\n" + "\n".join(rows), flush=True)
    body = "\n".join([
        "The arithmetic lower bound of one learning step of one run: its flops (counted from the formulas, "
        "`step_flops` in scripts/bench.py; KDHP bootstrap critic at dictionary d, the RK4 plant, its "
        "Jacobians by one replicated reverse pass, the 4-5-1 odd actor) over this CPU's flop rate on a "
        f"1024 x 1024 matmul, one thread: {rate64 / 1e9:.1f} GFLOP/s float64, {rate32 / 1e9:.1f} GFLOP/s float32. "
        "The measured medians are the float64 rows of \"Complete learning step\" (same process; nan where "
        "that part ran without `--compiled`).",
        "",
        "- command: `python scripts/bench.py learner step bound`",
        f"- date: {datetime.date.today().isoformat()}",
        f"- machine: {host}",
        "",
        header,
        *rows,
        "",
        "At these sizes a step is a few hundred small tensor operations of 4 to 400 elements: the time goes to "
        "the per-operation cost of eager PyTorch (Python, dispatch, autograd bookkeeping, about 2 to 10 us per "
        "operation on this CPU), not to arithmetic. `compile=true` fuses the learner's part of the step into "
        "one generated function; what is left is TorchRL's env-step bookkeeping, the SGD step, the protocol's "
        "counters and the compiled functions' call overhead (\"Learning step: profile and optimizations\").",
    ])
    if args.write:
        write_section("Arithmetic lower bound", body)
    return body


# ------------------------------------------------- ahead-of-time compiled step
def bench_aoti(args: argparse.Namespace) -> str:
    """The real-time path's learning step compiled ahead of time (``compile_learner_step``) beside the
    ``compile=true`` one, one run at d = 100, the dictionary full (the rows "real-time" of "Complete learning step")."""
    import tempfile

    host, d, steps = machine(), 100, args.steps
    env, agent = build_learner(1, capacity=d, compiled=True)
    acting = acting_function(agent.actor, compile=True)
    time_realtime(env, agent, 30, acting)  # warm-up and compilation
    compiled = time_realtime(env, agent, steps, acting) * 1e3
    start = time.perf_counter()
    step = realtime.AheadOfTimeLearner(agent, Path(tempfile.mkdtemp()))  # the package and the state it keeps
    build_s = time.perf_counter() - start
    pause_s = 0.018  # the 50 Hz loop's idle time between two calls (a period of 20 ms less the work)

    def steps_of_package(pause: float) -> np.ndarray:
        """Milliseconds per call of the package over ``steps`` learning steps (30 untimed first), each call
        ``pause`` seconds after the last one returned."""
        x = env.reset()["observation"]
        mask, dts = torch.ones(1, dtype=torch.bool), []
        with torch.no_grad():
            u = agent.actor.act(x)
            for k in range(steps + 30):
                x_next = env.plant(x, u)  # the plant: not timed
                done = env.failed(x_next)
                if pause:
                    time.sleep(pause)
                begin = time.perf_counter()
                u = step(x, u, x_next, mask, done)
                if k >= 30:
                    dts.append(time.perf_counter() - begin)
                x = torch.where(done.unsqueeze(-1), env.plant.sample_initial_state((1,)).to(x), x_next)
                if bool(done.any()):  # a reset: the current weights' action at the new state, learning masked off
                    u = step(x, torch.zeros_like(u), x, ~mask, ~mask)
        return np.asarray(dts) * 1e3

    aoti, paused = steps_of_package(0.0), steps_of_package(pause_s)
    header = "| learning step | p10 (ms) | median (ms) | p99 (ms) | steps |\n| --- | ---: | ---: | ---: | ---: |"
    rows = []
    for label, dt in (("compile=true (`learn_tensors` after the actor, real-time path)", compiled),
                      ("AOTInductor (`compile_learner_step`: the step and the next action)", aoti),
                      (f"AOTInductor, each call {1e3 * pause_s:.0f} ms after the last (sleeping, as between two periods at 50 Hz)",
                       paused)):
        p10, med, p99 = (float(v) for v in np.percentile(dt, [10, 50, 99]))
        rows.append(f"| {label} | {p10:.3f} | {med:.3f} | {p99:.3f} | {len(dt)} |")
    text = (
        f"One KDHP run (`algo={KDHP}`, as \"Complete learning step\"), dictionary prefilled to its capacity d = {d}, "
        "one torch thread. compile=true: the real-time path's controller part (the actor, then "
        "`OnlineLearner.learn_tensors`, the fused step through `torch.compile`, SGD eager). AOTInductor: the package "
        "`torchrl_kdhp.training.export.compile_learner_step` writes, called with the learner's state and the "
        "transition, returning the new state and the updated actor's next action (so the actor is inside). "
        f"Building the package took {build_s:.0f} s. The last row sleeps before each call, as the 50 Hz loop "
        "does between periods: what the call costs when other processes have run in between (caches, the core's "
        "wake-up), which `scripts/realtime.py`'s action latency includes."
    )
    return finish_section("Learning step compiled ahead of time", text, f"python scripts/bench.py learner aoti --steps {steps}",
                          f"{host}; load average at the end {os.getloadavg()[0]:.2f}; scheduler {realtime.scheduler()}",
                          header, rows, args.write)  # fmt: skip


# ------------------------------------------------------------ emulated rig
def time_rig(name: str, states: int, runs: int, steps: int, path: str) -> float:
    """Mean seconds per control period of rig ``name`` with ``states x runs`` elements under LQR on the
    measurement, stepped by ``path``: ``"torchrl"`` (``env.step`` + ``step_mdp``), ``"advance"``, each eager
    or compiled (``"torchrl compiled"``, ``"advance compiled"``: after ``compile_dynamics``); 20 untimed periods first. With one
    state, each run has its own noise stream (a training batch); with more, the runs of a state share its
    stream (a frozen check's layout, :func:`~torchrl_kdhp.training.evaluate.frozen_steps`)."""
    from tensordict import TensorDict
    from torchrl.envs.utils import step_mdp

    from torchrl_kdhp import make_env
    from torchrl_kdhp.control import LQRPolicy
    from torchrl_kdhp.training.evaluate import test_states

    N = states * runs
    env = make_env(name, batch_size=[N], seed=0, max_steps=steps + 100)
    if states > 1:
        env.seed_elements([i // runs for i in range(N)])
    if path.endswith("compiled"):
        env.compile_dynamics()
    policy = LQRPolicy(env.plant, R=1.0, action_bound=env.action_bound).module
    x0 = test_states(env, states, seed=0).repeat_interleave(runs, 0)
    td = env.reset(TensorDict(observation=x0, batch_size=[N]), set_state=True)
    obs, dts = td["observation"], []
    with torch.no_grad():
        for k in range(steps + 20):
            start = time.perf_counter()
            u = policy(obs)
            if path.startswith("torchrl"):
                td = step_mdp(env.step(td.set("action", u)))
                obs = td["observation"]
            else:
                _, obs = env.advance(u)
            if k >= 20:
                dts.append(time.perf_counter() - start)
    return float(np.mean(dts))


def bench_rig(args: argparse.Namespace) -> str:
    host = machine()
    paths = ("torchrl", "torchrl compiled", "advance", "advance compiled")
    header = ("| rig | elements | TorchRL step (ms) | TorchRL step, compiled (ms) | advance (ms) | advance, compiled (ms) "
              "| TorchRL step / advance, compiled |\n| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    layouts = {(1, 1): "1 run", (1, 100): "100 runs (a training batch)", (20, 100): "20 states x 100 runs (a frozen check)"}
    rows = []
    for name in ("cartpole_real", "double_cartpole_real"):
        for (states, runs), label in layouts.items():
            ms = [1e3 * time_rig(name, states, runs, args.steps, path) for path in paths]
            row = f"| {name} | {label} | " + " | ".join(f"{t:.3f}" for t in ms) + f" | {ms[0] / ms[3]:.1f}x |"
            print(row if rows else header + "\n" + row, flush=True)
            rows.append(row)
    body = "\n".join([
        "One control period of the emulated rig (every imperfection of its preset: the servo's lag, noise, "
        "impulses, quantized sensors, friction) under LQR on the measurement, mean of "
        f"{args.steps} periods after 20 untimed ones, one torch thread. \"TorchRL step\": `env.step` and "
        "`step_mdp`, as a collector or `run_protocol` steps it; \"advance\": `RealPendulumEnv.advance`, the same "
        "period on the env's tensors alone (what the frozen tests and checks run, one element per test state "
        "and run, the runs of a state sharing its noise stream); \"compiled\": after "
        "`compile_dynamics()` (what `compile=true` does: the period's arithmetic in generated kernels; the "
        "TorchRL step keeps its eager bookkeeping). The "
        "noise is drawn in blocks of 512 periods, one generator call per stream (in these means).",
        "",
        f"- command: `python scripts/bench.py rig --steps {args.steps}`",
        f"- date: {datetime.date.today().isoformat()}",
        f"- machine: {host}; load average at the end {os.getloadavg()[0]:.2f}",
        "",
        header,
        *rows,
    ])
    if args.write:
        write_section("Emulated rig: one control period", body)
    return body


# ------------------------------------------------- K^-1's update deferred or in place
DEFERRED_WINDOWS = {"while the dictionaries grow (steps 150-450)": (150, 450),
                    "after they have grown (steps 900-1400)": (900, 1400)}


def bench_deferred(args: argparse.Namespace) -> str:
    """The compiled learner with K^-1's update deferred (``OnlineLearner``'s: applied at the fused step's end, or
    after it, to the runs that added an element only) against in place (the loss's ``fused_step`` compiled as it is, every
    run's K^-1 rewritten on every step), R runs of ``--kdhp`` prefilled to 54 elements as in "Throughput and
    memory"; fresh learners on the same seeds, the two alternated ``--repeats`` times; median ms per batched
    protocol step in two windows of the same runs, and their ratio."""
    from torchrl_kdhp._compile import compile_step

    host, R = machine(), args.runs[0] if args.runs != THROUGHPUT_RUNS else 100
    last = max(b for _, b in DEFERRED_WINDOWS.values())
    times = {mode: {w: [] for w in DEFERRED_WINDOWS} for mode in ("in place", "deferred")}
    added = {}
    for rep in range(args.repeats):
        for mode in times:
            env, agent = build_learner(R, algo=args.kdhp, fill=TABLE3_DICT, compiled=True, extra=tuple(args.set))
            if mode == "in place":
                agent.learner._fused = compile_step(agent.learner.loss.fused_step)
            sizes = []
            dt = time_protocol(env, agent, last + 1, after_step=lambda: sizes.append(agent.critic.size.clone()))
            grew = (torch.stack(sizes)[1:] > torch.stack(sizes)[:-1]).any(-1)
            for w, (a, b) in DEFERRED_WINDOWS.items():
                times[mode][w].append(1e3 * np.percentile(dt[a:b], [10, 50]))
                added[w] = float(grew[a:b].float().mean())
            print(f"{mode}, repeat {rep + 1}: " + ", ".join(f"p10 {t[-1][0]:.3f} / median {t[-1][1]:.3f} ms"
                                                            for t in times[mode].values()), flush=True)  # fmt: skip
    header = ("| window | steps where a run added | in place, p10 / median ms (each repeat's median) | deferred, p10 / "
              "median ms (each repeat's median) | in place / deferred, p10 / median |\n| --- | ---: | --- | --- | ---: |")
    rows = []
    for w in DEFERRED_WINDOWS:
        (a10, a50), (b10, b50) = (np.median(np.stack(times[m][w]), axis=0) for m in times)  # medians over repeats
        each = [" / ".join(f"{t[1]:.3f}" for t in times[m][w]) for m in times]
        rows.append(f"| {w} | {100 * added[w]:.0f}% | {a10:.3f} / {a50:.3f} ({each[0]}) | {b10:.3f} / {b50:.3f} "
                    f"({each[1]}) | {a10 / b10:.3f}x / {a50 / b50:.3f}x |")
    text = (
        f"The compiled learning step of `algo={args.kdhp}` at R = {R} with the kernel critic's K^-1 update (the ALD "
        "test's rank-1 update, eqs. 9-12) deferred, as `OnlineLearner` runs it (`KDHPLoss.fused_step(defer_kinv=True)`: "
        "the runs that added an element only, on the block kernel at the step's end, or eagerly after it in "
        "`finish_fused_step` where that kernel does not run), against in place (the "
        "fused step rewriting every run's K^-1 on every step, zero where a run adds nothing). Fresh learners on the "
        f"same seeds, dictionaries prefilled to {TABLE3_DICT}, the two alternated {args.repeats} times in one "
        "process; the 10th percentile (the least disturbed by other processes) and the median of the ms per batched "
        "protocol step in each window, each the median over the repeats; one torch thread."
    )
    command = (f"python scripts/bench.py learner deferred --repeats {args.repeats}"
               + (f" --kdhp {args.kdhp}" if args.kdhp != KDHP else "") + "".join(f" --set {o}" for o in args.set))
    return finish_section("K^-1's update deferred", text, command, f"{host}; load average at the end "
                          f"{os.getloadavg()[0]:.2f}", header, rows, args.write)  # fmt: skip


SECTIONS = {"step": bench_step, "throughput": bench_throughput, "bound": bench_bound, "aoti": bench_aoti,
            "deferred": bench_deferred}

# ---------------------------------------------------------------------- cli
def positive_runs(value: str) -> list[int]:
    """``--runs``: a comma list of batch sizes, each a positive integer."""
    try:
        runs = [int(v) for v in value.split(",")]
    except ValueError:
        runs = []
    if not runs or min(runs) < 1:
        raise argparse.ArgumentTypeError(f"--runs takes a comma list of positive integers, got {value!r}")
    return runs


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true",
                        help="short step (d = 100) and throughput (R = 1, 100) runs, compile=true (the JSON's "
                             "headline keys) and false (keys ending _eager); last line: JSON")
    sub = parser.add_subparsers(dest="section")
    p = sub.add_parser("critic", help="kernel critic: one ALD test + one RLS-TD step")
    p.add_argument("--repeats", type=int, default=1000, help="most repeats per configuration")
    p.add_argument("--budget", type=float, default=2e8, help="repeats ~ budget / (R (d n)^2), clipped")
    p.add_argument("--threads", default="", help="comma list of torch thread counts; default: torch's default")
    p.add_argument("--write", action="store_true", help="update docs/benchmarks.md")
    p.set_defaults(run=bench_critic)
    p = sub.add_parser("rig", help="the emulated rig's control period: TorchRL step, advance, compiled")
    p.add_argument("--steps", type=int, default=1000, help="timed periods per configuration")
    p.add_argument("--write", action="store_true", help="update docs/benchmarks.md")
    p.set_defaults(run=bench_rig)
    p = sub.add_parser("learner", help="complete learning step, throughput and the lower bound")
    p.add_argument("parts", nargs="*", metavar="part", help=f"any of {list(SECTIONS)}; default: all")
    p.add_argument("--steps", type=int, default=1000, help="timed steps per configuration")
    p.add_argument("--compiled", action="store_true", help="also the rows with compile=true (the fused, compiled step)")
    p.add_argument("--runs", type=lambda v: tuple(positive_runs(v)), default=THROUGHPUT_RUNS,
                   help=f"throughput: comma list of batch sizes R (default {','.join(map(str, THROUGHPUT_RUNS))})")
    p.add_argument("--kdhp", default=KDHP, metavar="ALGO",
                   help=f"throughput: the KDHP algo config (default {KDHP}, the settings these benchmarks have used; "
                        "kdhp: the default, with the single link's RLS-TD(0.8) and forgetting)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="throughput: a config override for the KDHP learner (repeatable), e.g. algo.critic.forgetting=1.0")
    p.add_argument("--repeats", type=int, default=2, help="deferred: how many times the two learners alternate")
    p.add_argument("--write", action="store_true", help="update docs/benchmarks.md")
    p.set_defaults(run=None)
    args = parser.parse_args(argv)
    if args.section in ("critic", "rig"):
        if args.section == "rig":
            torch.set_num_threads(1)
        args.run(args)
        return
    if args.section is None and not args.quick:
        parser.error("name a section (critic, learner) or pass --quick")
    torch.set_num_threads(1)
    args.results = {}
    if args.quick:
        args.parts, args.steps, args.compiled, args.write, args.set = ["step", "throughput"], 300, True, False, []
    else:
        unknown = [p for p in args.parts if p not in SECTIONS]
        if unknown:
            parser.error(f"unknown learner part(s) {unknown}; choose from {list(SECTIONS)}")
        args.parts = args.parts or [p for p in SECTIONS if p not in ("aoti", "deferred")]  # minutes each: asked by name
    if getattr(args, "repeats", 1) < 1:
        parser.error(f"--repeats must be a positive integer, got {args.repeats}")
    for part in args.parts:
        SECTIONS[part](args)
    if args.quick:
        step, thr = args.results["step"], args.results["throughput"]
        out = {}  # the headline keys: compile=true (the fast path); "_eager": the default compile=false
        for compiled, suffix in ((True, ""), (False, "_eager")):
            out |= {  # the step on the real-time path; "_protocol": the whole protocol step around it
                f"step_median_ms_d100{suffix}": round(step[("real-time", "float64", compiled, 100)][0], 4),
                f"step_p99_ms_d100{suffix}": round(step[("real-time", "float64", compiled, 100)][1], 4),
                f"step_p99_ms_d100_protocol{suffix}": round(step[("protocol", "float64", compiled, 100)][1], 4),
                f"batched_steps_per_s_R1{suffix}": round(thr[(KDHP, compiled, 1)], 1),
                f"batched_steps_per_s_R100{suffix}": round(thr[(KDHP, compiled, 100)], 1),
            }
        out["step_p99_ms_d100_protocol_torchrl"] = round(step[("protocol, TorchRL step", "float64", True, 100)][1], 4)
        out["batched_steps_per_s_R100_full54"] = round(args.results["R100_full54"], 1)  # compiled, as the rest below
        out["batched_steps_per_s_R100_torchrl"] = round(args.results["R100_torchrl"], 1)
        size = args.results.get("dict_R100")
        print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}; mean dictionary at R = 100: {size}")
        extra = {"bound_steps_per_s_R100": args.results.get("bound_R100"), "mean_dict_R100": size}
        print(json.dumps(out | extra | {"load_average": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    sys.exit(main())
