"""Reproduce the paper's Tables I to V (and the kernel-choice table): run, resume, and write the tables.

Each table is a config in ``conf/experiment/`` whose ``experiment.cells`` list the rows (the
overrides that make each row, and the paper's numbers). Every row runs as a ``kdhp-train`` experiment
(``run_experiment``, same code path as the CLI) in ``--out/runs/<algo>_<env>_<hash of its settings>``:
rows with the same settings share one directory (Table I's sigma = 1.8 is Table III's KDHP), and a rerun
resumes where it stopped (every finished run is in its ``results.jsonl``). Then it computes J_opt, the
optimal discounted cost from the same test states (``torchrl_kdhp.control.optimal_cost``, cached under
``--out/j_opt``), and writes ``<docs>/<table>.md`` with the paper's numbers beside ours: ``--docs`` is
``outputs/paper/tables`` unless asked to update the committed tables (``--docs docs/results``).

    python scripts/reproduce_paper.py                          # all tables
    python scripts/reproduce_paper.py --tables table3,table5   # some
    python scripts/reproduce_paper.py --tables table1 --runs 10   # a quick look: the first 10 runs per row
    python scripts/reproduce_paper.py --report-only            # rewrite the tables from what has run
    python scripts/reproduce_paper.py --docs docs/results      # and replace the committed docs/results/*.md
    python scripts/reproduce_paper.py --tables table5 --compile   # torch.compile the learning step (faster)

Delete ``--out`` to start afresh (e.g. after a change to the code that alters results).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import subprocess
import time
from importlib.resources import files
from pathlib import Path

import torch
from hydra import compose, initialize_config_module
from omegaconf import DictConfig, OmegaConf

from torchrl_kdhp.algorithms import get_algorithm
from torchrl_kdhp.control import LQRPolicy, optimal_cost
from torchrl_kdhp.experiment import run_experiment, validate
from torchrl_kdhp.training import ResultsFile, build_env, summarize
from torchrl_kdhp.training.config import NEUTRAL_KEYS
from torchrl_kdhp.training.evaluate import test_states

TABLES = ("table1", "table2", "table3", "table4", "table5", "kernels")
TARGETS = {  # our goals for KDHP (README); the table says whether each is met
    "table3": {"success": 0.99, "trials_mean": 10.0, "J_over_J_opt": 1.05},
    "table5": {"success": 0.90},
}


def experiment_spec(table: str) -> DictConfig:
    return OmegaConf.load(files("torchrl_kdhp.conf").joinpath(f"experiment/{table}.yaml")).experiment


def cell_config(table: str, overrides: list[str], runs: int | None) -> DictConfig:
    extra = ["threads=1", "progress=false"] + ([] if runs is None else [f"runs={runs}"])
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        return compose(config_name="config", overrides=[f"+experiment={table}", *overrides, *extra])


def run_dir(out: Path, cfg: DictConfig) -> Path:
    """``out/runs/<algo>_<env>_<hash>``: one directory per distinct setting, shared by the tables that use it (the
    settings that do not change a run's results, ``NEUTRAL_KEYS``, are left out of the hash)."""
    settings = {k: v for k, v in OmegaConf.to_container(cfg, resolve=True).items() if k not in NEUTRAL_KEYS}
    digest = hashlib.sha1(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:10]
    return out / "runs" / f"{cfg.algo.name}_{cfg.env.name}_{digest}"


def j_opt(cfg: DictConfig, out: Path) -> dict:
    """J_opt over the experiment's test states (cached): the optimum on the env's plant (a rig's true plant)."""
    key = f"{cfg.env.name}_g{cfg.gamma}_s{cfg.eval.states}_seed{cfg.eval.seed}_b{cfg.env.action_bound}_ilqr"
    path = out / "j_opt" / f"{key}.json"
    if path.exists():
        return json.loads(path.read_text())
    torch.set_num_threads(1)
    env = build_env(cfg, [cfg.eval.seed])
    plant = getattr(env, "true_plant", env.plant)
    x0 = test_states(env, cfg.eval.states, seed=cfg.eval.seed)
    lqr = LQRPolicy(env.plant, R=cfg.env.lqr_R, action_bound=env.action_bound)
    start = time.perf_counter()
    opt = optimal_cost(plant, x0, gamma=cfg.gamma, action_bound=env.action_bound, feedback=lqr.module)
    result = {
        "J_opt": float(opt.J.mean()),
        "J_opt_per_state": opt.J.tolist(),
        "J_warm_start": float(opt.J_init.mean()),
        "plant": type(plant).__name__,
        "rig": hasattr(env, "true_plant"),
        "iterations": opt.iterations,
        "wall_s": time.perf_counter() - start,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1))
    return result


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _f(v, fmt: str) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def _ours(s: dict, ref: dict) -> list[str]:
    ok = s["success_rate"]
    trials = "-" if s["trials_min"] is None else f"{s['trials_mean']:.1f} ({s['trials_min']}-{s['trials_max']})"
    return [
        f"{100 * ok:.0f}%", trials, _f(s["J_mean"], ".4g"), _f(s["J_mean"] / ref["J_opt"], ".3f"),
        _f(s["J_over_J_lqr"], ".3f"), _f(s["balanced_mean"], ".3f"), str(s["diverged"]), _f(s["dict_size_mean"], ".0f"),
        _f(s["wall_s_max"], ".0f"),
    ]  # fmt: skip


def write_table(table: str, out: Path, docs: Path, runs: int | None) -> str:
    spec = experiment_spec(table)
    base = cell_config(table, list(spec.cells[0].overrides), runs)
    ref = j_opt(base, out)
    subsets = list(spec.get("subsets", [base.runs]))
    cols = list(spec.paper_columns)
    names = {"trials_min": "min trials", "trials_max": "max trials", "trials_mean": "avg trials",
             "success": "success", "J": "J"}  # fmt: skip
    head = ["row", "runs"] + [f"paper: {names[c]}" for c in cols]
    head += ["ours: success", "avg trials (min-max)", "J", "J / J_opt", "J / J_lqr", "balanced", "diverged", "dictionary", "wall (s)"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    measured, lqr_ratio, seeds, commits = {}, None, (base.seed, base.seed + base.runs - 1), set()
    for cell in spec.cells:
        cfg = cell_config(table, list(cell.overrides), runs)
        directory = run_dir(out, cfg)
        records = sorted(ResultsFile(directory / "results.jsonl").read(), key=lambda r: r["run"])
        if (directory / "commit").exists():
            commits.add((directory / "commit").read_text().strip())
        for n in subsets:
            subset = [r for r in records if r["run"] < n]
            paper = [_f(cell.paper.get(c), "g") + ("%" if c == "success" and c in cell.paper else "") for c in cols]
            if not subset:
                lines.append("| " + " | ".join([cell.name, f"0 of {n}", *paper] + ["not run"] + [""] * 8) + " |")
                continue
            s = summarize(subset)
            if not get_algorithm(cfg).learns:
                lqr_ratio = s["J_mean"] / ref["J_opt"]
            count = f"{len(subset)}" + ("" if len(subset) == n else f" of {n}")
            lines.append("| " + " | ".join([cell.name, count, *paper, *_ours(s, ref)]) + " |")
            measured[(cell.name, n)] = s
    notes = [
        f"Seeds {seeds[0]} to {seeds[1]} (run i is seeded seed + i; the same seeds in every row), "
        f"{base.max_trials} trials at most per run, a success is one trial of {base.env.max_steps} steps balanced.",
        f"J: the frozen final policy's discounted cost (gamma = {base.gamma}) from {base.eval.states} test states "
        f"(seed {base.eval.seed}), mean over successful runs whose frozen policy does not diverge (\"diverged\" counts "
        f"the others: J not finite, or over 1e6 times LQR's); \"balanced\": the fraction of test states the frozen policy keeps within the limits for "
        f"{base.eval.balance_steps} steps, mean over the same runs. J_opt = {ref['J_opt']:.5g}: the minimum over control sequences within the action bound from "
        f"the same states, by trajectory optimization through the {ref['plant']} model "
        f"(`torchrl_kdhp.control.optimal_cost`: control-limited iLQR, {ref['iterations']} iterations, warm-started at LQR's "
        f"{ref['J_warm_start']:.5g})" + (f"; LQR's J / J_opt = {lqr_ratio:.3f}." if lqr_ratio else "."),
        "The paper's J is on a scale of its own (its definition is not given in a form we can match); compare "
        "ratios and ranks across rows, not its values with ours.",
        "Wall time: the longest run's time in the batched experiment on a 2-core CPU shared with other work.",
    ]
    notes += list(spec.get("notes", []))
    if ref.get("rig"):
        notes.append("On the rig, J is measured on the true state with the rig's noise, lag and impulses; J_opt is "
                     "the optimum of its true plant (mismatch and friction) without them. Coulomb friction (a sign "
                     f"function) makes that cost non-smooth (iLQR sees the smooth part of its derivatives; "
                     f"{ref['iterations']} iterations), so this J_opt estimates the optimum from above (it is below "
                     "LQR's cost on the same noise-free plant, where it started).")
    if table in ("table1", "table2"):
        notes.append("Our kernel sees states divided by env.kernel_scale (README), so its parameters are in those units.")
    for key, goal in TARGETS.get(table, {}).items():
        s = measured.get(("KDHP", base.runs))
        if s is None:
            continue
        value = {"success": s["success_rate"], "trials_mean": s["trials_mean"], "J_over_J_opt": s["J_mean"] / ref["J_opt"]}[key]
        met = value >= goal if key == "success" else value <= goal
        notes.append(f"Target KDHP {key} {'>=' if key == 'success' else '<='} {goal}: measured {value:.3g}, {'met' if met else 'missed'}.")
    text = (
        f"# {spec.title}\n\n"
        f"Command: `python scripts/reproduce_paper.py --tables {table}"
        + ("" if runs is None else f" --runs {runs}")
        + f"` (config `conf/experiment/{table}.yaml`); runs made on commit "
        + (", ".join(sorted(commits)) or "unknown") + f", table written on {_commit()}.\n\n"
        + "\n".join(lines) + "\n\n" + "\n".join(f"- {n}" for n in notes) + "\n"
    )  # fmt: skip
    path = docs / f"{table}.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tables", type=str, default=",".join(TABLES), help=f"comma-separated, among {list(TABLES)}")
    parser.add_argument("--runs", type=int, default=None, help="runs per row (default: the config's, 100)")
    parser.add_argument("--out", type=Path, default=Path("outputs/paper"))
    parser.add_argument("--docs", type=Path, default=Path("outputs/paper/tables"),
                        help="where the tables go (docs/results: the committed ones)")
    parser.add_argument("--report-only", action="store_true", help="write the tables from what has run; run nothing")
    parser.add_argument("--compile", action="store_true",
                        help="run the KDHP rows with compile=true (faster; the eager results to rounding)")
    args = parser.parse_args()
    tables = args.tables.split(",")
    unknown = sorted(set(tables) - set(TABLES))
    if unknown:
        raise ValueError(f"--tables must be among {list(TABLES)}, got {unknown}")
    if args.runs is not None and args.runs < 1:
        raise ValueError(f"--runs must be >= 1, got {args.runs}")
    cells = [(t, cell_config(t, list(c.overrides), args.runs)) for t in tables for c in experiment_spec(t).cells]
    for _, cfg in cells:  # every row's config composes and validates before the first run starts
        validate(cfg)
    if not args.report_only:
        for table, cfg in cells:
            directory = run_dir(args.out, cfg)
            directory.mkdir(parents=True, exist_ok=True)
            (directory / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
            if not (directory / "commit").exists():  # the code the runs start on (a resume keeps the first)
                (directory / "commit").write_text(_commit() + "\n")
            print(f"== {table}: {cfg.algo.name} on {cfg.env.name} -> {directory}", flush=True)
            if args.compile and get_algorithm(cfg).compile_exact:  # neutral: the same directory either way
                cfg = OmegaConf.merge(cfg, {"compile": True})
            run_experiment(cfg, directory)
    for table in tables:
        print(write_table(table, args.out, args.docs, args.runs))


if __name__ == "__main__":
    main()
