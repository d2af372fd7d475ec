"""Micro-benchmarks of torchrl-kdhp, one section per subcommand.

    python scripts/bench.py critic            # kernel critic: ALD test + RLS-TD step
    python scripts/bench.py critic --write    # ... and update docs/benchmarks.md

Each section prints a markdown table; ``--write`` replaces that section of
docs/benchmarks.md (its ``## <title>`` heading up to the next ``## ``), leaving the
other sections alone.
"""
from __future__ import annotations

import argparse
import datetime
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np
import torch

from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.kernels import GaussianKernel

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


# ------------------------------------------------------------ kernel critic
STATE_SCALE = [0.2, 0.2, 0.1, 0.5]  # the pendulum's kernel input scale (DESIGN, prototype findings)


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


# ---------------------------------------------------------------------- cli
def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="section", required=True)
    p = sub.add_parser("critic", help="kernel critic: one ALD test + one RLS-TD step")
    p.add_argument("--repeats", type=int, default=1000, help="most repeats per configuration")
    p.add_argument("--budget", type=float, default=2e8, help="repeats ~ budget / (R (d n)^2), clipped")
    p.add_argument("--threads", default="", help="comma list of torch thread counts; default: torch's default")
    p.add_argument("--write", action="store_true", help="update docs/benchmarks.md")
    p.set_defaults(run=bench_critic)
    args = parser.parse_args(argv)
    args.run(args)


if __name__ == "__main__":
    sys.exit(main())
