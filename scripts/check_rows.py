"""Rerun rows of the paper's tables on this checkout and compare them, run for run, with their committed records.

Each named row runs with its own config (scripts/reproduce_paper.py's ``cell_config``: the table's experiment and the
row's overrides), ``compile=true``, into ``--out/<table>_<row>``, and its records are compared with those under
``--records`` (default docs/results/paper_runs, the committed ones): per run the trials, steps, trial lengths, dictionary
size and success exactly, the frozen J and ``balanced`` to a relative difference. It prints one line per row: how
many runs are identical, which part from their record and from which step, the largest relative J difference, the
row's success and average trials both ways, and the wall time. Nothing committed is written.

    python scripts/check_rows.py --tables table3 --rows KDHP
    python scripts/check_rows.py --tables table4,table5 --rows KDHP --out /tmp/check
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import reproduce_paper  # noqa: E402  (scripts/ is not a package)

from torchrl_kdhp.experiment import run_experiment  # noqa: E402
from torchrl_kdhp.training import ResultsFile, summarize  # noqa: E402

EXACT = ("success", "trials", "steps", "dict_size", "trial_lengths")


def first_parting_step(old: list[int], new: list[int]) -> int:
    """The step (counted over the trials) at which two runs' trial lengths first differ; -1 if they do not."""
    step = 0
    for a, b in zip(old, new):
        if a != b:
            return step + min(a, b)
        step += a
    return -1 if len(old) == len(new) else step


def compare(old: list[dict], new: list[dict]) -> dict:
    """Run-for-run comparison of two lists of run records (matched by ``run``): the identical runs (every
    ``EXACT`` field equal), the parting ones with the step they part at, and the largest relative difference in J
    and ``balanced`` over the runs where both are finite. Raises ``ValueError`` if the two do not hold the same runs."""
    by_old, by_new = {r["run"]: r for r in old}, {r["run"]: r for r in new}
    if by_old.keys() != by_new.keys():
        raise ValueError(f"the records hold different runs: {sorted(by_old.keys() ^ by_new.keys())[:10]}")
    identical, parting, worst = [], {}, 0.0
    for run in sorted(by_old):
        a, b = by_old[run], by_new[run]
        if all(a.get(k) == b.get(k) for k in EXACT):
            identical.append(run)
        else:
            parting[run] = first_parting_step(a.get("trial_lengths") or [], b.get("trial_lengths") or [])
        for key in ("J", "balanced"):
            x, y = a.get(key), b.get(key)
            if x is not None and y is not None and math.isfinite(x) and math.isfinite(y) and x != 0:
                worst = max(worst, abs(x - y) / abs(x))
    return {"identical": identical, "parting": parting, "worst_relative": worst}


def summary(records: list[dict]) -> str:
    """A row's success rate and average trials over its successful runs (:func:`~torchrl_kdhp.training.summarize`'s)."""
    s = summarize(records)
    trials = "-" if math.isnan(s["trials_mean"]) else f"{s['trials_mean']:.2f}"  # no successful run
    return f"{s['success_rate']:.0%}, {trials} trials"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tables", required=True, help=f"comma-separated, among {list(reproduce_paper.TABLES)}")
    parser.add_argument("--rows", required=True, help="comma-separated row names, as the table configs give them (e.g. KDHP)")
    parser.add_argument("--records", type=Path, default=Path(__file__).resolve().parents[1] / "docs/results/paper_runs")
    parser.add_argument("--out", type=Path, default=Path("outputs/check_rows"))
    args = parser.parse_args(argv)
    tables = [t for t in args.tables.split(",") if t]
    unknown = [t for t in tables if t not in reproduce_paper.TABLES]
    if unknown or not tables:
        parser.error(f"--tables: unknown table(s) {unknown or [args.tables]}; choose from {list(reproduce_paper.TABLES)}")
    names = [n for n in args.rows.split(",") if n]
    jobs = []
    for table in tables:
        cells = {c.name: c for c in reproduce_paper.experiment_spec(table).cells}
        missing = [n for n in names if n not in cells]
        if missing:
            parser.error(f"--rows: {table} has no row(s) {missing}; its rows are {list(cells)}")
        for name in names:
            overrides = list(cells[name].overrides)
            committed = reproduce_paper.run_dir(args.records, reproduce_paper.cell_config(table, overrides, None))
            if not (committed / "results.jsonl").exists():
                parser.error(f"no committed records for {table} {name!r} under {args.records} (looked in {committed})")
            jobs.append((table, name, overrides, committed))
    for table, name, overrides, committed in jobs:  # every check above passed before any run starts
        out = args.out / f"{table}_{name.replace(' ', '_').replace(',', '')}"
        cfg = reproduce_paper.cell_config(table, overrides, None, extra=["compile=true", "checkpoint=false"])
        start = time.perf_counter()
        run_experiment(cfg, out)
        wall = time.perf_counter() - start
        old, new = ResultsFile(committed / "results.jsonl").read(), ResultsFile(out / "results.jsonl").read()
        c = compare(old, new)
        parting = ", ".join(f"run {r} at step {s}" for r, s in sorted(c["parting"].items(), key=lambda kv: kv[1])[:5])
        print(f"{table} {name!r}: {len(c['identical'])} of {len(old)} runs identical"
              f"{'; parting: ' + parting + (' ...' if len(c['parting']) > 5 else '') if c['parting'] else ''}; "
              f"J and balanced within {c['worst_relative']:.1e} relative where both finite; "
              f"{summary(new)} against {summary(old)} committed; {wall:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
