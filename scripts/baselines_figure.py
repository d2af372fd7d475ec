"""Learning curves of the TorchRL baselines beside KDHP: steps balanced from the test states vs interaction steps.

    python scripts/baselines_figure.py --runs sac=/tmp/meas/bl_sac td3=/tmp/meas/bl_td3 ddpg=/tmp/meas/bl_ddpg \
        --kdhp /tmp/meas/kdhp100 --out docs/results/figures/baselines_learning.png

Each ``--runs`` directory is a ``kdhp-train algo=ddpg|td3|sac`` run directory; every record's ``curve`` is one
line (the mean, over the check states, of the steps the deterministic policy stayed within the limits, at
most ``env.max_steps``). ``--kdhp`` marks the interaction steps of KDHP's successful runs (a box over the
range, a line at the mean). Needs only matplotlib (reads the JSON records).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLORS = {"sac": "tab:blue", "td3": "tab:orange", "ddpg": "tab:green", "td3-scaled": "tab:purple"}


def records(run_dir: str) -> list[dict]:
    return [json.loads(line) for line in (Path(run_dir) / "results.jsonl").read_text().splitlines() if line.strip()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", required=True, help="name=run_dir for each baseline")
    parser.add_argument("--kdhp", help="a kdhp-train algo=kdhp run directory")
    parser.add_argument("--max-steps", type=int, default=10_000, help="env.max_steps: the success length")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    fig, ax = plt.subplots(figsize=(10, 4.2))
    for spec in args.runs:
        name, run_dir = spec.split("=", 1)
        for i, r in enumerate(sorted(records(run_dir), key=lambda r: r["run"])):
            steps, balanced = zip(*r["curve"]) if r["curve"] else ((), ())
            label = f"{name.upper()} (seed {r['seed']})"
            ax.plot(steps, balanced, color=COLORS.get(name), marker="o", ms=3, lw=1.2,
                    ls=("-", "--", ":", "-.")[i % 4], label=label)  # fmt: skip
    if args.kdhp:
        ok = [r["steps"] for r in records(args.kdhp) if r["success"]]
        if ok:
            ax.axvspan(min(ok), max(ok), color="tab:red", alpha=0.12, lw=0)
            ax.axvline(sum(ok) / len(ok), color="tab:red", lw=1.5,
                       label=f"KDHP, {len(ok)} successful runs: mean (line), range (band)")  # fmt: skip
    ax.axhline(args.max_steps, color="gray", lw=0.8, ls=":")
    ax.set_xlabel("interaction steps")
    ax.set_ylabel("steps balanced from the test states (mean)")
    ax.set_yscale("symlog", linthresh=100)
    ax.set_ylim(0, 1.5 * args.max_steps)
    ax.set_title("Single-link pendulum (nominal): first balance for 10,000 steps")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=130)


if __name__ == "__main__":
    main()
