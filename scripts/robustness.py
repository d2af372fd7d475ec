"""Robustness sweep on the emulated rig: success and J against sensor noise and parameter mismatch.

For each level, KDHP, DHP and LQR learn online on (LQR: run on) ``env=cartpole_real`` with one preset
value changed, through ``kdhp-train``'s code path (resumable), and the figure and table go to
``docs/results/robustness.md`` and ``docs/results/figures/robustness.png``.

    python scripts/robustness.py --runs 5 --seed 9000 [--only noise|mismatch] [--algos kdhp,dhp,lqr]
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from hydra import compose, initialize_config_module  # noqa: E402

from torchrl_kdhp.envs import PRESETS  # noqa: E402
from torchrl_kdhp.experiment import run_experiment  # noqa: E402
from torchrl_kdhp.training import ResultsFile, summarize  # noqa: E402

PRESET_NOISE = list(PRESETS["cartpole_real"].sensor_noise_std)
# axis -> (label, levels, overrides for a level)
AXES = {
    "noise": (
        "sensor noise (x the preset's 0.1 mm, 0.2 mrad)",
        [0.0, 3.0, 10.0],
        lambda k: [f"env.real.sensor_noise_std=[{','.join(str(k * s) for s in PRESET_NOISE)}]"],
    ),
    "mismatch": (
        "true pole half-length (m; nominal 0.25)",
        [0.25, 0.22, 0.20],
        lambda l: [f"env.real.mismatch.half_length={l}"],
    ),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--seed", type=int, default=9000)
    parser.add_argument("--only", choices=sorted(AXES), default=None)
    parser.add_argument("--algos", default="kdhp,dhp,lqr")
    parser.add_argument("--out", type=Path, default=Path("outputs/robustness"))
    parser.add_argument("--report", action="store_true", help="only write the table and figure")
    args = parser.parse_args()
    algos = args.algos.split(",")
    axes = [args.only] if args.only else list(AXES)
    for axis in axes if not args.report else []:
        _, levels, overrides = AXES[axis]
        for level in levels:
            for algo in algos:
                cfg_overrides = ["env=cartpole_real", f"algo={algo}", f"runs={args.runs}", f"seed={args.seed}",
                                 "threads=1", "progress=false", *overrides(level)]  # fmt: skip
                with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
                    cfg = compose(config_name="config", overrides=cfg_overrides)
                run_experiment(cfg, args.out / axis / f"{level}" / algo)
    report(args, algos)


def report(args, algos) -> None:
    rows = ["| axis | level | algo | success | avg trials | J on the rig (finite) | diverged | balanced |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    fig, axs = plt.subplots(2, len(AXES), figsize=(5 * len(AXES), 6), squeeze=False)
    for col, (axis, (label, levels, _)) in enumerate(AXES.items()):
        for algo in algos:
            success, J = [], []
            for level in levels:
                path = args.out / axis / f"{level}" / algo / "results.jsonl"
                records = ResultsFile(path).read()
                if len(records) < args.runs:
                    success.append(math.nan)
                    J.append(math.nan)
                    continue
                s = summarize(records)
                success.append(100 * s["success_rate"])
                J.append(s["J_mean"])
                trials = "-" if s["trials_min"] is None else f"{s['trials_mean']:.1f}"
                rows.append(f"| {axis} | {level} | {algo} | {100 * s['success_rate']:.0f}% | {trials} | "
                            f"{s['J_mean']:.4g} | {s['diverged']} | {s['balanced_mean']:.2f} |")  # fmt: skip
            style = {"kdhp": dict(marker="o", ms=9, lw=2.5), "dhp": dict(marker="s"), "lqr": dict(marker="^", ls="--")}
            axs[0][col].plot(levels, success, label=algo, **style.get(algo, {}))
            axs[1][col].plot(levels, J, label=algo, **style.get(algo, {}))
        axs[0][col].set_ylabel("success rate (%)")
        axs[1][col].set_ylabel("J of frozen policies on the rig")
        axs[1][col].set_xlabel(label)
        axs[0][col].legend()
    fig.suptitle(f"cartpole_real, {args.runs} runs per point, seeds {args.seed}+")
    fig.tight_layout()
    figure = Path("docs/results/figures/robustness.png")
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=100)
    text = (
        "# Robustness on the emulated rig\n\n"
        f"`python scripts/robustness.py --runs {args.runs} --seed {args.seed}`: KDHP and DHP learn online on "
        "`env=cartpole_real` (scheme 2) with one preset value changed; LQR runs on it. J is the frozen "
        "policies' on the rig (successful runs with a finite J, so DHP's J is over its few successes), beside "
        "the success rate; the preset's other imperfections (friction, servo lag, action noise, encoders, "
        "impulses) stay on. \"balanced\": the fraction of the 20 test states the frozen policies keep within "
        "the limits for 2,000 steps on the rig. 5 runs per point: a coarse picture.\n\n"
        + "\n".join(rows) + "\n\n![robustness](figures/robustness.png)\n"
    )
    Path("docs/results/robustness.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
