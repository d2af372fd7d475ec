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
    python scripts/reproduce_paper.py --tables table1 --report-only --from multirun/table1
                                  # the table from a Hydra multirun's jobs (``kdhp-train -m +experiment=table1``, any launcher)
    python scripts/reproduce_paper.py --tables table3 --runs 2 max_trials=5   # overrides for every row, as kdhp-train takes them

A row's records are read from its directory under ``--out/runs`` and from every run directory under the
``--from`` directories (a multirun's jobs) whose ``config.yaml`` gives the same settings
(:func:`torchrl_kdhp.experiment.run_settings`: every key that changes results), so a table can be run on
any of Hydra's launchers and written here; where two directories hold the same run, ``--out``'s is used.

Delete ``--out`` to start afresh (e.g. after a change to the code that alters results).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import time
from importlib.resources import files
from pathlib import Path

import torch
from hydra import compose, initialize_config_module
from omegaconf import DictConfig, OmegaConf

from torchrl_kdhp.algorithms import get_algorithm
from torchrl_kdhp.control import LQRPolicy, optimal_cost
from torchrl_kdhp.experiment import code_commit, run_config, run_experiment, run_settings, validate
from torchrl_kdhp.training import ResultsFile, build_env, summarize
from torchrl_kdhp.training.config import result_settings
from torchrl_kdhp.training.evaluate import test_states
from torchrl_kdhp.training.results import j_opt_path

TABLES = ("table1", "table2", "table3", "table4", "table5", "kernels")
TARGETS = {  # our goals for KDHP (README); the table says whether each is met
    "table3": {"success": 0.99, "trials_mean": 5.0, "J_over_J_opt": 1.05},
    "table5": {"success": 0.90},
}


def experiment_spec(table: str) -> DictConfig:
    return OmegaConf.load(files("torchrl_kdhp.conf").joinpath(f"experiment/{table}.yaml")).experiment


def cell_config(table: str, overrides: list[str], runs: int | None, extra: list[str] = ()) -> DictConfig:
    """A row's config: the table's experiment, the row's ``overrides``, then ``extra`` (the command line's)."""
    neutral = ["threads=1", "progress=false"] + ([] if runs is None else [f"runs={runs}"])
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        return compose(config_name="config", overrides=[f"+experiment={table}", *overrides, *extra, *neutral])


def find_run_dirs(roots: list[Path]) -> list[tuple[Path, dict]]:
    """Every run directory under ``roots`` (a ``results.jsonl`` beside a ``config.yaml``: what ``kdhp-train``
    writes in each job of a multirun, on any launcher) with its :func:`run_settings`."""
    found = []
    for root in roots:
        if not root.is_dir():
            raise FileNotFoundError(f"--from {root}: no such directory")
        for results in sorted(root.rglob("results.jsonl")):
            if (results.parent / "config.yaml").exists():
                found.append((results.parent, run_settings(run_config(results.parent))))
    return found


def row_records(directory: Path, settings: dict, found: list[tuple[Path, dict]]) -> tuple[list[dict], set[str]]:
    """A row's records, one per run (``directory``'s first, then those of the ``found`` run directories with the
    row's ``settings``), sorted by run, and the commits their directories started on."""
    by_run, commits = {}, set()
    for d in [directory, *(d for d, s in found if s == settings and d.resolve() != directory.resolve())]:
        records = ResultsFile(d / "results.jsonl").read()
        for r in records:
            by_run.setdefault(r["run"], r)
        if records and (d / "commit").exists():
            commits.add((d / "commit").read_text().strip())
    return [by_run[k] for k in sorted(by_run)], commits


def run_dir(out: Path, cfg: DictConfig) -> Path:
    """``out/runs/<algo>_<env>_<hash>``: one directory per distinct setting, shared by the tables that use it (the
    settings that do not change a run's results, ``NEUTRAL_KEYS``, are left out of the hash)."""
    digest = hashlib.sha1(json.dumps(result_settings(cfg), sort_keys=True).encode()).hexdigest()[:10]
    return out / "runs" / f"{cfg.algo.name}_{cfg.env.name}_{digest}"


def j_opt(cfg: DictConfig, out: Path) -> dict:
    """J_opt over the experiment's test states (cached): the optimum on the env's plant (a rig's true plant)."""
    path = j_opt_path(cfg, out / "j_opt")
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


def write_table(
    table: str, out: Path, docs: Path, runs: int | None, extra: list[str] = (), found: list[tuple[Path, dict]] = ()
) -> str:
    """Write ``docs/<table>.md`` from the rows' records (``--out``'s and those in ``found``, :func:`row_records`)."""
    spec = experiment_spec(table)
    base = cell_config(table, list(spec.cells[0].overrides), runs, extra)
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
        cfg = cell_config(table, list(cell.overrides), runs, extra)
        records, row_commits = row_records(run_dir(out, cfg), run_settings(cfg), found)
        commits |= row_commits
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
        + ("" if runs is None else f" --runs {runs}") + "".join(f" {o}" for o in extra)
        + f"` (config `conf/experiment/{table}.yaml`); runs made on commit "
        + (", ".join(sorted(commits)) or "unknown") + f", table written on {code_commit()}.\n\n"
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
    parser.add_argument("--from", dest="sources", type=Path, action="append", default=[],
                        help="also read the rows' records from the run directories under this directory (a multirun's)")
    parser.add_argument("overrides", nargs="*", help="key=value overrides for every row, as kdhp-train takes them")
    args = parser.parse_args()
    tables = args.tables.split(",")
    unknown = sorted(set(tables) - set(TABLES))
    if unknown:
        raise ValueError(f"--tables must be among {list(TABLES)}, got {unknown}")
    if args.runs is not None and args.runs < 1:
        raise ValueError(f"--runs must be >= 1, got {args.runs}")
    cells = [(t, cell_config(t, list(c.overrides), args.runs, args.overrides)) for t in tables for c in experiment_spec(t).cells]
    for _, cfg in cells:  # every row's config composes and validates before the first run starts
        validate(cfg)
    if not args.report_only:
        for table, cfg in cells:
            directory = run_dir(args.out, cfg)
            directory.mkdir(parents=True, exist_ok=True)
            print(f"== {table}: {cfg.algo.name} on {cfg.env.name} -> {directory}", flush=True)
            if args.compile and get_algorithm(cfg).compile_exact:  # neutral: the same directory either way
                cfg = OmegaConf.merge(cfg, {"compile": True})
            run_experiment(cfg, directory)
    found = find_run_dirs(args.sources)
    for table in tables:
        print(write_table(table, args.out, args.docs, args.runs, args.overrides, found))


if __name__ == "__main__":
    main()
