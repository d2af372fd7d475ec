"""Settings tables: KDHP's default against the paper's literal settings one difference at a time
(``--group kdhp``), and the learning-rate grid MLP DHP was tuned on (``--group dhp``).

Runs each setting of the group as a ``kdhp-train`` experiment (same code path, resumable: rerun to
continue) under ``--out/<group>/<setting>``, then writes the table to ``docs/results/<group>_settings.md``.

    python scripts/ablation.py --group kdhp --runs 20 --seed 6000 [--only name1,name2]
    python scripts/ablation.py --group dhp --runs 20 --seed 7000
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from hydra import compose, initialize_config_module

from torchrl_kdhp.training import ResultsFile, run_experiment, summarize

# group -> name -> (what differs from the group's default, overrides)
KDHP = {
    "default": ("our default (algo=kdhp)", []),
    "paper": ("all of the paper's literal settings (algo=kdhp_paper)", ["algo=kdhp_paper"]),
    "actor_lr_0.3": ("actor learning rate 0.3 (paper) instead of 30", ["algo.actor_lr=0.3"]),
    "raw_actor_inputs": ("raw states into the actor", ["algo.actor.scale_inputs=false"]),
    "raw_kernel_inputs": ("raw states into the kernel", ["algo.critic.scale_inputs=false"]),
    "plain_actor": ("a plain (not odd) actor with an output bias", ["algo.actor.odd=false"]),
    "ald_1e-3": ("ALD threshold 1e-3 instead of 1e-2", ["algo.critic.ald_threshold=0.001"]),
    "lstd_critic": ("the exact vector LSTD critic (capacity 100)", ["algo.critic.td_mode=lstd", "algo.critic.capacity=100"]),
    "prebuilt_dictionary": ("a dictionary prebuilt from 2,000 sampled states (Step 1)", ["algo.critic.dictionary=prebuilt"]),
}
DHP = {
    f"actor_{a}_critic_{c}": (
        f"actor rate {a}, critic rate {c}" + (" (the default, algo=dhp)" if (a, c) == (3, 0.1) else ""),
        ["algo=dhp", f"algo.actor_lr={a}", f"algo.critic_lr={c}"],
    )
    for a in (1, 3, 10)
    for c in (0.03, 0.1, 0.3)
}
GROUPS = {"kdhp": (KDHP, "KDHP settings: ours against the paper's, one difference at a time"),
          "dhp": (DHP, "MLP DHP: the learning-rate grid its default was chosen on")}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--group", choices=sorted(GROUPS), default="kdhp")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=6000)
    parser.add_argument("--out", type=Path, default=Path("outputs/ablation"))
    parser.add_argument("--only", type=str, default=None, help="comma-separated setting names")
    parser.add_argument("--table", type=Path, default=None, help="default docs/results/<group>_settings.md")
    args = parser.parse_args()
    settings, title = GROUPS[args.group]
    out = args.out / args.group
    table = args.table or Path(f"docs/results/{args.group}_settings.md")
    unknown = set(args.only.split(",")) - set(settings) if args.only else set()
    if unknown:
        raise ValueError(f"--only names must be among {sorted(settings)}, got {sorted(unknown)}")
    names = list(settings) if args.only is None else args.only.split(",")
    for name in names:
        overrides = [f"runs={args.runs}", f"seed={args.seed}", "threads=1", "progress=false", *settings[name][1]]
        with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
            cfg = compose(config_name="config", overrides=overrides)
        run_experiment(cfg, out / name)
    rows = [
        "| setting | differs from the default | success | avg trials (min-max) | J / J_lqr (finite J) | diverged | dictionary | wall (s) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, (what, _) in settings.items():
        records = ResultsFile(out / name / "results.jsonl").read()
        if len(records) < args.runs:
            rows.append(f"| {name} | {what} | not run | | | | | |")
            continue
        s = summarize(records)
        trials = "-" if not s["trials_min"] else f"{s['trials_mean']:.1f} ({s['trials_min']}-{s['trials_max']})"
        ratio = "-" if math.isnan(s["J_over_J_lqr"]) else f"{s['J_over_J_lqr']:.3f}"
        rows.append(
            f"| {name} | {what} | {100 * s['success_rate']:.0f}% | {trials} | {ratio} | {s['diverged']} | "
            f"{'-' if math.isnan(s['dict_size_mean']) else round(s['dict_size_mean'])} | {s['wall_s_max']:.0f} |"
        )
    header = (
        f"# {title}\n\n"
        f"Single-link pendulum, {args.runs} runs per setting, seeds {args.seed} to {args.seed + args.runs - 1} "
        f"(no test uses them). Command: `python scripts/ablation.py --group {args.group} --runs {args.runs} "
        f"--seed {args.seed}`. Wall time is the batched experiment's, on a shared 2-core machine. \"diverged\": "
        f"successful runs whose frozen policy drives some test state to a non-finite value (no J; left out of "
        f"J / J_lqr).\n\n"
    )
    table.parent.mkdir(parents=True, exist_ok=True)
    table.write_text(header + "\n".join(rows) + "\n")
    print(table.read_text())


if __name__ == "__main__":
    main()
