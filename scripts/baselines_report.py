"""KDHP against TorchRL's DDPG, TD3 and SAC, from the run directories: the tables of docs/results/baselines.md and its figure.

    python scripts/baselines_report.py [--root outputs/baselines] [--doc docs/results/baselines.md] \
        [--figure docs/results/figures/baselines_learning.png] \
        [--criterion-figure docs/results/figures/baselines_frozen_success.png] [--j-opt docs/results/paper_runs/j_opt]

Reads every run directory under ``--root`` (any depth): a ``kdhp-train`` run directory holds
``results.jsonl`` (one record per run), ``.hydra/config.yaml`` (the composed config: which algorithm, plant
and settings; a ``scripts/reproduce_paper.py`` row's directory has its resolved ``config.yaml`` instead, and no
overrides to name a setting by) and a ``commit`` file (the commit the run was made on, written by the queue that started it).
Baseline directories hold one seed each (``kdhp-train algo=ddpg|td3|sac runs=1 ...``); KDHP and DHP
directories hold a batch of runs (``runs=100``). Nothing is typed in by hand: each number in the tables is
read from a record. The tables replace the text between the ``<!-- baselines_report: begin -->`` and
``<!-- baselines_report: end -->`` markers of ``--doc``; the figures have one panel per plant: the learning
curves, and each run's steps to the baselines' frozen criterion (the one measure of every algorithm). Each plant's
first table puts every algorithm on that criterion: median steps (a run that never met it counts as never),
each over KDHP's median with a 95% percentile bootstrap interval over seeds (10,000 draws, each side's seeds
resampled), J / J_opt (J_opt from ``--j-opt``, ``scripts/reproduce_paper.py``'s cache), and the record's
``act_ms``.

Needs only matplotlib, numpy and omegaconf (no torch).
"""
from __future__ import annotations

import argparse
import json
import math
import re
import statistics
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from torchrl_kdhp.training.results import frozen_policy_diverged, j_opt_path

BEGIN, END = "<!-- baselines_report: begin -->", "<!-- baselines_report: end -->"
PLANTS = {  # env.name -> the heading of its table, in the order of the tables
    "cartpole": "single link, nominal plant",
    "cartpole_real": "single link, emulated real plant (learning online on it, scheme 2)",
    "double_cartpole": "double link, nominal plant",
    "double_cartpole_real": "double link, emulated real plant",
}
ORDER = ["kdhp", "khdp", "dhp", "hdp", "gdhp", "adhdp", "lqr", "mppi", "ddpg", "td3 (raw states)", "td3 (scaled inputs)", "sac", "sac (scaled inputs)"]
COLORS = {"ddpg": "tab:green", "td3 (raw states)": "tab:orange", "td3 (scaled inputs)": "tab:purple", "sac": "tab:blue",
          "sac (scaled inputs)": "tab:cyan"}  # fmt: skip


@dataclass
class Group:
    """The runs of one algorithm (with one setting) on one plant."""

    plant: str
    algo: str
    budget: str
    setting: str = ""  # the run's other overrides (settings beyond the algorithm's defaults), if any
    seed: int | None = None  # a batch's first seed (its runs are seed + i): batches on other seeds are other rows
    records: list[dict] = field(default_factory=list)
    commits: set[str] = field(default_factory=set)
    process_wall: list[float] = field(default_factory=list)  # batched directories: the whole process
    baseline: bool = False  # an off-policy baseline's runs (its config has algo.eval_every), not the protocol's

    @property
    def title(self) -> str:
        return name(self.algo) + (f" [{self.setting}]" if self.setting else "")

    @property
    def title_seeds(self) -> str:
        """:attr:`title` and the seeds: a batch's range (its runs are seeded seed + i), a baseline's one by one."""
        ss = sorted(r["seed"] for r in self.records)
        if self.baseline:
            return f"{self.title} (seeds {', '.join(map(str, ss))})"
        return self.title + (f" (seeds {ss[0]}-{ss[-1]})" if len(ss) > 1 else "")


def label(cfg) -> str:
    a = cfg.algo
    name = str(a.name)
    if name in ("ddpg", "td3", "sac") and bool(a.get("scale_inputs", False)):
        name += " (scaled inputs)"
    elif name == "td3":  # TD3's default is scaled (since e1fe894): say which
        name += " (raw states)"
    return name


# overrides that say which run it is, where and how fast, not which setting: left out of a group's key
# (compile=true runs KDHP's exact arithmetic, DHP's to rounding: docs/benchmarks.md)
# (eval.check_every: a measurement beside the learning, which it does not change; the table says its interval)
RUN_KEYS = {"seed", "runs", "threads", "progress", "checkpoint", "compile", "env", "algo", "algo.step_budget",
            "algo.scale_inputs", "hydra.run.dir", "resume", "log_every", "eval.check_every"}  # fmt: skip


def setting(run_dir: Path) -> str:
    """The run's Hydra overrides that change a setting (``.hydra/overrides.yaml`` less :data:`RUN_KEYS`)."""
    path = run_dir / ".hydra" / "overrides.yaml"
    if not path.exists():
        return ""
    extra = [str(o) for o in OmegaConf.load(path) if str(o).split("=", 1)[0].lstrip("+~") not in RUN_KEYS]
    return ", ".join(extra)


def budget(cfg) -> str:
    a = cfg.algo
    if "step_budget" in a:
        return f"{int(a.step_budget):,} steps"
    return f"{int(cfg.max_trials)} trials" if "max_trials" in cfg else "-"


def elapsed_s(path: Path) -> float | None:
    """The wall time of a ``/usr/bin/time`` report (``-v``'s ``Elapsed (wall clock) ...: m:ss`` or the default
    ``...m:ss.ssselapsed``), in seconds."""
    if not path.exists():
        return None
    match = re.search(r"Elapsed \(wall clock\)[^\n]*\): *([\d:.]+)|([\d:.]+)elapsed", path.read_text())
    if match is None:
        return None
    parts = [float(p) for p in (match.group(1) or match.group(2)).split(":")]
    return sum(p * 60**i for i, p in enumerate(reversed(parts)))


def j_opt_of(cfg, j_opt_dir: Path | None) -> float | None:
    """J_opt of the run's test states (``scripts/reproduce_paper.py``'s cache: the optimum over control sequences
    within the bound, on the env's plant, a rig's true plant without its noise), or None where not computed."""
    if j_opt_dir is None:
        return None
    path = j_opt_path(cfg, j_opt_dir)
    return json.loads(path.read_text())["J_opt"] if path.exists() else None


def load(roots: Path | list[Path], j_opt_dir: Path | None = None) -> list[Group]:
    """The groups of every run directory under ``roots`` (one root or several; a group may gather runs from more
    than one)."""
    groups: dict[tuple, Group] = {}
    roots = [roots] if isinstance(roots, Path) else roots
    found = [(root, results) for root in roots for results in sorted(root.rglob("results.jsonl"))]
    for root, results in found:
        run_dir = results.parent
        cfg_file = run_dir / ".hydra" / "config.yaml"
        if not cfg_file.exists():  # a scripts/reproduce_paper.py row: its resolved config, its settings the row's
            cfg_file = run_dir / "config.yaml"
        if not cfg_file.exists():
            raise SystemExit(f"{run_dir}: no .hydra/config.yaml or config.yaml, cannot tell which algorithm and plant it ran")
        cfg = OmegaConf.load(cfg_file)
        fixed = str(cfg.algo.name) in FIXED  # a fixed controller does not learn: no budget
        baseline = "eval_every" in cfg.algo  # an off-policy baseline: its success is the frozen check
        # a baseline's seeds, one directory each, gather into one row; a batch of runs is a row of its own seeds
        first_seed = None if baseline or fixed else int(cfg.seed)
        key = (str(cfg.env.name), label(cfg), "-" if fixed else budget(cfg), setting(run_dir), first_seed)
        g = groups.setdefault(key, Group(*key, baseline=baseline))
        recs = [json.loads(line) for line in results.read_text().splitlines() if line.strip()]
        commit = (run_dir / "commit").read_text().strip() if (run_dir / "commit").exists() else "?"
        for r in recs:
            r["_dir"], r["_commit"] = str(run_dir.relative_to(root)), commit
            # the one measure of every algorithm: steps to the baselines' frozen criterion, and the check's interval
            r["_every"] = r.get("frozen_check_every") or (int(cfg.algo.eval_every) if baseline else None)
            r["_frozen"] = r.get("steps_to_frozen_success") if not baseline else r.get("steps_to_success")
        criterion = run_dir / "frozen_criterion.jsonl"  # scripts/frozen_criterion.py, for KDHP, DHP and LQR
        if criterion.exists():
            met = {c["run"]: c["meets"] for c in (json.loads(x) for x in criterion.read_text().splitlines() if x.strip())}
            for r in recs:
                r["_meets"] = met.get(r["run"])
        elif str(cfg.algo.name) in ("ddpg", "td3", "sac"):  # a baseline's success is that criterion
            for r in recs:
                r["_meets"] = r["success"]
        opt = j_opt_of(cfg, j_opt_dir)
        for r in recs:
            r["_J_opt"] = opt
        g.records += recs
        g.commits.add(commit)
        wall = elapsed_s(run_dir / "time.txt")
        if wall is not None:
            g.process_wall.append(wall)
    return sorted(groups.values(), key=lambda g: (list(PLANTS).index(g.plant) if g.plant in PLANTS else 99,
                                                  ORDER.index(g.algo) if g.algo in ORDER else 99, g.budget, g.setting, g.seed or 0))  # fmt: skip


FIXED = ("lqr", "mppi")  # fixed controllers: no learning, checked before any interaction


def batched(g: Group) -> bool:
    """Whether the group's runs are the online protocol's (a batch of runs), not an off-policy baseline's (one
    seed each, checked every ``algo.eval_every``)."""
    return not g.baseline


def name(algo: str) -> str:
    """``td3 (scaled inputs)`` -> ``TD3 (scaled inputs)``."""
    head, _, tail = algo.partition(" ")
    return head.upper() + (" " + tail if tail else "")


def to_success(g: Group, r: dict) -> int:
    """A successful run's interaction steps to success: a baseline's check step, KDHP's / DHP's all steps."""
    return r["steps"] if batched(g) else r["steps_to_success"]


def before_trial(r: dict) -> int:
    """A protocol run's steps before its last (the successful 10,000-step) trial."""
    return r["steps"] - r["trial_lengths"][-1]


def per_success(g: Group) -> float | None:
    """Every run's steps over the successes: the interaction per successful policy when failed runs restart."""
    wins = sum(r["success"] for r in g.records)
    return sum(r["steps"] for r in g.records) / wins if wins else None


def ratio(r: dict) -> float:
    """J / J_lqr, inf where the frozen policy diverged (J not finite, or over 1e6 times LQR's: no meaningful J)."""
    return math.inf if r["J"] is None or frozen_policy_diverged(r) else r["J"] / r["J_lqr"]


def meets(ok: list[dict]) -> str:
    """How many of the successful runs ``ok`` meet the baselines' frozen criterion, or "not checked"."""
    checked = [r["_meets"] for r in ok if r.get("_meets") is not None]
    if not ok:
        return "-"
    if not checked:
        return "not checked"
    return f"{sum(checked)} of {len(ok)}" + ("" if len(checked) == len(ok) else f" ({len(ok) - len(checked)} not checked)")


def frozen_column(g: Group) -> str:
    """Steps to the baselines' frozen criterion of the runs that met it, how many met it, and the interval."""
    checked = [r for r in g.records if r["_every"] is not None]
    if not checked:
        return "not checked"
    met = [r["_frozen"] for r in checked if r["_frozen"] is not None]
    every = ", ".join(f"{e:,}" for e in sorted({r["_every"] for r in checked}))
    return f"{fmt_steps(met)}; {len(met)} of {len(checked)} runs; checked every {every}"


def fmt_steps(values: list[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:,.0f}"
    return f"{statistics.median(values):,.0f} median, {statistics.mean(values):,.0f} mean ({min(values):,.0f}-{max(values):,.0f})"


def to_criterion(r: dict) -> float:
    """A run's steps to the baselines' frozen criterion; ``inf`` where it never met it (failed runs count)."""
    return math.inf if r["_frozen"] is None else r["_frozen"]


def median_ratio_ci(num: list[float], den: list[float], *, draws: int = 10_000, seed: int = 0) -> tuple[float, float]:
    """The 95% percentile bootstrap interval of ``median(num) / median(den)``, the seeds of each side resampled
    on their own (``inf``: a run that never met the criterion; the interval may then reach ``inf``)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    a, b = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    top = np.median(rng.choice(a, (draws, a.size)), axis=1)
    bottom = np.median(rng.choice(b, (draws, b.size)), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(bottom > 0, top / bottom, np.inf)
    ratios = np.where(np.isnan(ratios), np.inf, ratios)  # inf / inf: neither side met it in that draw
    return float(np.quantile(ratios, 0.025, method="lower")), float(np.quantile(ratios, 0.975, method="higher"))


def fmt_ratio(x: float) -> str:
    return "never" if math.isinf(x) else f"{x:.1f}x"


def criterion_table(groups: list[Group], plant: str) -> list[str]:
    """Every algorithm on the one criterion: the steps to the baselines' frozen check, each over KDHP's, with a
    bootstrap interval over seeds; J / J_opt of the runs that met it; the acting policy's time per step."""
    here = [g for g in groups if g.plant == plant and any(r["_every"] is not None for r in g.records)]
    if not here:
        return []
    kdhp = next((g for g in here if g.algo == "kdhp"), None)
    den = [to_criterion(r) for r in kdhp.records if r["_every"] is not None] if kdhp else []
    rows = [
        "| algorithm | runs (checked every) | met the criterion | steps to it: median (range of the runs that met it) "
        "| median over KDHP's, 95% bootstrap interval over seeds | J / J_opt of those runs' final policies: median | acting policy, ms per control step (median) | commits |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]  # fmt: skip
    for g in here:
        checked = [r for r in g.records if r["_every"] is not None]
        steps = [to_criterion(r) for r in checked]
        met = [x for x in steps if math.isfinite(x)]
        every = ", ".join(f"{e:,}" for e in sorted({r["_every"] for r in checked}))
        med = statistics.median(steps)
        span = f" ({min(met):,.0f}-{max(met):,.0f})" if len(met) > 1 else ""
        median_text = ("never" if math.isinf(med) else f"{med:,.0f}") + span
        if g.algo in FIXED:
            median_text += " (no learning)"
        ratio_text = "-"
        if den and g is not kdhp and g.algo not in FIXED:
            lo, hi = median_ratio_ci(steps, den)
            point = med / statistics.median(den) if statistics.median(den) > 0 else math.inf
            ratio_text = f"{fmt_ratio(point)} [{fmt_ratio(lo)}, {fmt_ratio(hi)}]"
        opt = [ratio_opt(r) for r in checked if r["_frozen"] is not None and ratio_opt(r) is not None]
        acts = [r["act_ms"] for r in checked if r.get("act_ms") is not None]
        rows.append(
            f"| {g.title_seeds if batched(g) else g.title} | {len(checked)} ({every}) | {len(met)} of {len(checked)} | {median_text} | {ratio_text} "
            f"| {f'{statistics.median(opt):.3f}' if opt else '-'} | {f'{statistics.median(acts):.3g}' if acts else '-'} "
            f"| {', '.join(sorted(g.commits))} |"
        )  # fmt: skip
    return rows


def ratio_opt(r: dict) -> float | None:
    """J / J_opt (None where J_opt is not computed for the plant, or J is not finite)."""
    if r.get("_J_opt") is None or r["J"] is None or not math.isfinite(r["J"]):
        return None
    return r["J"] / r["_J_opt"]


def summary_table(groups: list[Group], plant: str) -> list[str]:
    rows = [
        "| algorithm | budget per run | runs | success | steps to success (successful runs) | steps to the baselines' criterion (frozen, every test state, env.max_steps), checked while learning | steps before the successful trial | all runs' steps per success | wall time to success (s) | J / J_lqr (successful runs): median (largest) | J / J_opt (successful runs): median | successful runs whose final policy meets the baselines' criterion (frozen, every test state, env.max_steps) | commits |",
        "| --- | --- | ---: | --- | --- | --- | --- | ---: | --- | ---: | ---: | --- | --- |",
    ]  # fmt: skip
    for g in (g for g in groups if g.plant == plant):
        ok = [r for r in g.records if r["success"]]
        steps = [to_success(g, r) for r in ok]
        before = "-"
        if batched(g) and ok:
            before = fmt_steps([before_trial(r) for r in ok])
        elif ok:
            every = ", ".join(f"{e:,}" for e in sorted({r["_every"] for r in ok}))
            before = f"(no trials: checked frozen every {every} steps)"
        if batched(g):
            n = len(g.records)
            wall = "-" if not g.process_wall else f"{max(g.process_wall):,.0f} " + (
                f"for all {n} runs in one process" if n > 1 else "(the whole process)"
            )
        else:
            wall = fmt_steps([r["wall_s"] for r in ok])
        spent = "-" if per_success(g) is None else f"{per_success(g):,.0f}"
        J = f"{statistics.median([ratio(r) for r in ok]):.3f} ({max(ratio(r) for r in ok):.3f})" if ok else "-"
        opt = [x for x in (ratio_opt(r) for r in ok) if x is not None]
        J_opt = f"{statistics.median(opt):.3f}" if opt else "-"
        rows.append(
            f"| {g.title_seeds} | {g.budget} | {len(g.records)} | {len(ok)} of {len(g.records)} | {fmt_steps(steps)} "
            f"| {frozen_column(g)} | {before} | {spent} | {wall} | {J} | {J_opt} | {meets(ok)} | {', '.join(sorted(g.commits))} |"
        )  # fmt: skip
    return rows


def run_table(groups: list[Group]) -> list[str]:
    rows = [
        "| plant | algorithm | seed | success | steps to success | steps used | wall (s) | training episodes | best check | final J / J_lqr | final balanced | cart drift (m) | commit |",
        "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]  # fmt: skip
    for g in groups:
        if batched(g):
            continue
        for r in sorted(g.records, key=lambda r: r["seed"]):
            curve = r["curve"] or [[0, 0.0]]
            best = max(c[1] for c in curve)
            at = next(c[0] for c in curve if c[1] == best)
            rows.append(
                f"| {g.plant} | {g.title} | {r['seed']} | {'yes' if r['success'] else 'no'} "
                f"| {format(r['steps_to_success'], ',') if r['success'] else '-'} | {r['steps']:,} | {r['wall_s']:.0f} "
                f"| {r['trials']} | {best:,.0f}{'' if r['success'] else f' (at {at:,})'} | {ratio(r):.3f} "
                f"| {r['balanced']:.2f} | {r['drift']:.3f} | {r['_commit']} |"
            )  # fmt: skip
    return rows


def goal(groups: list[Group], plant: str) -> list[str]:
    """The comparison's goal on ``plant``: the baselines' steps over KDHP's mean, both ways of counting KDHP's: the
    best baseline run's, the median successful run's, and the median of the algorithm whose median is least."""
    kdhp = next((g for g in groups if g.plant == plant and g.algo == "kdhp"), None)
    algos = [g for g in groups if g.plant == plant and not batched(g)]
    base = [r for g in algos for r in g.records if r["success"]]
    if kdhp is None or not base:
        return []
    ok = [r for r in kdhp.records if r["success"]]
    if not ok:
        return [f"- {plant}: no KDHP run succeeded; no ratio."]
    mean_all = statistics.mean(to_success(kdhp, r) for r in ok)
    mean_before = statistics.mean(before_trial(r) for r in ok)
    best = min(base, key=lambda r: r["steps_to_success"])
    med = statistics.median(r["steps_to_success"] for r in base)
    kdhp_J = statistics.median(ratio(r) for r in ok)
    medians = {g.title: statistics.median(r["steps_to_success"] for r in g.records if r["success"])
               for g in algos if any(r["success"] for r in g.records)}  # fmt: skip
    best_algo = min(medians, key=medians.get)
    spent = {g.title: per_success(g) for g in algos if g.title in medians}
    cheapest = min(spent, key=spent.get)
    kdhp_per_success = per_success(kdhp)
    by_algo = "; ".join(
        f"{g.title} {medians[g.title]:,.0f} ({sum(r['success'] for r in g.records)} of {len(g.records)} runs)"
        if g.title in medians else f"{g.title} - (0 of {len(g.records)})"
        for g in algos
    )
    same = []
    met = [r["_frozen"] for r in kdhp.records if r["_every"] is not None and r["_frozen"] is not None]
    if met:  # the one measure: KDHP checked on the baselines' criterion while it learns
        # a baseline run that met it at its check s (checked every e) met it after more than s - e steps
        upper = [r["steps_to_success"] for r in base]
        lower = [max(r["steps_to_success"] - r["_every"], 0) for r in base]
        k_med = statistics.median(met)
        checked = sum(r["_every"] is not None for r in kdhp.records)
        same = [
            f"  On the one measure, the baselines' criterion checked while learning: KDHP {fmt_steps(met)} steps "
            f"({len(met)} of {checked} runs met it, checked every {max(r['_every'] for r in kdhp.records if r['_every']):,}); "
            f"the best baseline run met it within {min(upper):,} steps and after more than {min(lower):,} (each run "
            f"is rounded up to its own check interval). Best baseline / KDHP median: {min(lower) / k_med:.1f}x to "
            f"{min(upper) / k_med:.1f}x; median baseline / KDHP median: {statistics.median(lower) / k_med:.1f}x to "
            f"{statistics.median(upper) / k_med:.1f}x.",
        ]  # fmt: skip
    return [
        f"- {PLANTS.get(plant, plant)}: fewest steps of any successful baseline run {best['steps_to_success']:,} "
        f"({best['_dir']}, J / J_lqr {ratio(best):.3f}); median of the {len(base)} successful "
        f"baseline runs {med:,.0f}. KDHP ({len(ok)} of {len(kdhp.records)} runs successful): {mean_all:,.0f} steps mean "
        f"including the successful trial, {mean_before:,.0f} before it, J / J_lqr {kdhp_J:.3f} (median). "
        f"Best baseline / KDHP: {best['steps_to_success'] / mean_all:.2f}x (counting KDHP's successful trial) to "
        f"{best['steps_to_success'] / max(mean_before, 1):.1f}x (not counting it); median baseline / KDHP: "
        f"{med / mean_all:.1f}x to {med / max(mean_before, 1):.1f}x. By algorithm, median steps of its successful runs: "
        f"{by_algo}; the least, {best_algo}'s, over KDHP's: {medians[best_algo] / mean_all:.1f}x to "
        f"{medians[best_algo] / max(mean_before, 1):.1f}x. All runs' steps per success (failed runs restarted): "
        f"KDHP {kdhp_per_success:,.0f}, the least of the baselines {cheapest}'s {spent[cheapest]:,.0f}: "
        f"{spent[cheapest] / kdhp_per_success:.1f}x.",
        *same,
    ]  # fmt: skip


def report(groups: list[Group], command: str) -> str:
    out = [f"Generated by `{command}` from the run directories there", ""]
    for plant, heading in PLANTS.items():
        if any(g.plant == plant for g in groups):
            out += [f"### {heading[0].upper() + heading[1:]} (`env={plant}`)", ""]
            one = criterion_table(groups, plant)
            if one:
                out += ["The one criterion (every algorithm's policy checked frozen on the baselines' criterion):", "", *one, ""]
            out += ["Every run:", "", *summary_table(groups, plant), ""]
    lines = [line for plant in PLANTS for line in goal(groups, plant)]
    if lines:
        out += ["The goal (KDHP at least 10x fewer interaction steps than the best baseline):", "", *lines, ""]
    out += ["Every baseline run:", "", *run_table(groups)]
    return "\n".join(out)


def figure(groups: list[Group], path: Path, max_steps: int = 10_000) -> None:
    """One panel per plant; legends name the algorithm only (the tables give the settings)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plants = [p for p in PLANTS if any(g.plant == p for g in groups)]
    fig, axes = plt.subplots(1, len(plants), figsize=(5.2 * len(plants), 5.6), sharey=True, squeeze=False)
    for ax, plant in zip(axes[0], plants):
        for g in (g for g in groups if g.plant == plant):
            if g.algo in FIXED:  # no learning: nothing to draw against interaction steps
                continue
            if batched(g):
                ok = [r["steps"] for r in g.records if r["success"]]
                if not ok:
                    ax.plot([], [], color="tab:red" if g.algo == "kdhp" else "tab:brown", lw=1.5,
                            label=f"{name(g.algo)}: 0 of {len(g.records)} runs successful")  # fmt: skip
                if ok and g.algo == "kdhp":
                    ax.axvspan(min(ok), max(ok), color="tab:red", alpha=0.12, lw=0)
                if ok:
                    ax.axvline(statistics.mean(ok), color="tab:red" if g.algo == "kdhp" else "tab:brown",
                               lw=1.5, ls="-" if g.algo == "kdhp" else "--",
                               label=f"{name(g.algo)}: mean steps of {len(ok)}/{len(g.records)} successful runs")  # fmt: skip
                met = [r["_frozen"] for r in g.records if r["_frozen"] is not None]
                if met and g.algo == "kdhp":
                    ax.axvline(statistics.median(met), color="tab:red", lw=1.2, ls=":",
                               label=f"KDHP: median steps to the baselines' criterion ({len(met)}/{len(g.records)} runs)")  # fmt: skip
                continue
            for i, r in enumerate(sorted(g.records, key=lambda r: r["seed"])):
                steps, held = zip(*r["curve"]) if r["curve"] else ((), ())
                ax.plot(steps, held, color=COLORS.get(g.algo), marker="o", ms=2.5, lw=1.1,
                        ls=("-", "--", ":", "-.")[i % 4], label=f"{name(g.algo)} seed {r['seed']}")  # fmt: skip
        ax.axhline(max_steps, color="gray", lw=0.8, ls=":")
        ax.set_xlabel("interaction steps")
        ax.set_title(PLANTS[plant], fontsize=9)
        ax.set_yscale("symlog", linthresh=100)
        ax.set_ylim(0, 1.5 * max_steps)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    axes[0][0].set_ylabel("steps balanced from the 20 test states (mean)")
    fig.suptitle("TorchRL's baselines (a frozen check every algo.eval_every steps) and KDHP (red band: range of its "
                 "successful runs; dotted: its median steps to the baselines' criterion)", fontsize=9)  # fmt: skip
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)


def criterion_figure(groups: list[Group], path: Path) -> None:
    """Each run's steps to the baselines' frozen criterion, one row per algorithm, one panel per plant ("never":
    a run that did not meet it within its budget; a fixed controller's 0 is drawn at the axis' left end)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    checked = lambda g: [r for r in g.records if r["_every"] is not None]  # noqa: E731
    panels = [(p, [g for g in groups if g.plant == p and checked(g)]) for p in PLANTS]
    panels = [(p, here) for p, here in panels if here]
    if not panels:
        return
    finite = [to_criterion(r) for _, here in panels for g in here for r in checked(g) if r["_frozen"] is not None]
    never_at, zero_at = 2.0 * max([*finite, 1_000]), 50.0
    fig, axes = plt.subplots(len(panels), 1, sharex=True, squeeze=False,
                             figsize=(9, 1.2 + sum(0.8 + 0.28 * len(here) for _, here in panels)),
                             gridspec_kw={"height_ratios": [len(here) + 1 for _, here in panels]})  # fmt: skip
    for ax, (plant, here) in zip(axes[:, 0], panels):
        for y, g in enumerate(here):
            steps = [to_criterion(r) for r in checked(g)]
            color = {"kdhp": "tab:red", "dhp": "tab:brown"}.get(g.algo, COLORS.get(g.algo, "tab:gray"))
            jitter = [y + 0.5 * ((i * 0.618) % 1 - 0.5) for i in range(len(steps))]
            shown = [never_at if math.isinf(x) else max(x, zero_at) for x in steps]
            ax.scatter([x for x, v in zip(shown, steps) if math.isfinite(v)],
                       [j for j, v in zip(jitter, steps) if math.isfinite(v)], s=10, color=color, alpha=0.6, lw=0)
            ax.scatter([x for x, v in zip(shown, steps) if math.isinf(v)],
                       [j for j, v in zip(jitter, steps) if math.isinf(v)], marker="x", s=16, color=color)  # fmt: skip
            med = statistics.median(steps)
            if math.isfinite(med):
                ax.plot([max(med, zero_at)] * 2, [y - 0.4, y + 0.4], color="black", lw=1.4)
        ax.set_yticks(range(len(here)), [f"{g.title} ({len(checked(g))} run{'s' * (len(checked(g)) > 1)})" for g in here], fontsize=7)
        ax.set_ylim(-0.7, len(here) - 0.3)
        ax.axvline(never_at / 1.4, color="gray", lw=0.6, ls=":")
        ax.set_title(PLANTS[plant], fontsize=9)
        ax.grid(alpha=0.3, axis="x")
    ax = axes[-1, 0]
    ax.set_xscale("log")
    ax.set_xlim(zero_at / 1.5, never_at * 1.5)
    ticks = [t for t in (100, 1_000, 10_000, 100_000) if t < never_at / 1.4]
    ax.set_xticks([zero_at, *ticks, never_at], ["0", *[f"{t:,}" for t in ticks], "never"])
    ax.set_xlabel("interaction steps to the first frozen check that balances every test state for env.max_steps")
    fig.suptitle("The one criterion, per run (dots; x: never met; black bar: the median, runs that never met it counted)",
                 fontsize=9)  # fmt: skip
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, nargs="+", default=[Path("outputs/baselines")],
                        help="where the run directories are (one folder or several)")
    parser.add_argument("--algos", nargs="+", default=None,
                        help="only these algorithms' rows (algo.name, e.g. kdhp khdp dhp hdp lqr mppi); default: all")  # fmt: skip
    parser.add_argument("--doc", type=Path, default=Path("docs/results/baselines.md"))
    parser.add_argument("--figure", type=Path, default=Path("docs/results/figures/baselines_learning.png"))
    parser.add_argument("--criterion-figure", type=Path, default=Path("docs/results/figures/baselines_frozen_success.png"))
    parser.add_argument("--j-opt", type=Path, default=Path("docs/results/paper_runs/j_opt"),
                        help="J_opt per plant (scripts/reproduce_paper.py's cache); a plant without one shows '-'")  # fmt: skip
    args = parser.parse_args(argv)
    groups = load(args.root, args.j_opt if args.j_opt.is_dir() else None)
    if args.algos is not None:
        groups = [g for g in groups if g.algo.split(" ")[0] in args.algos]
    if not groups:
        raise SystemExit(f"no results.jsonl under {' '.join(map(str, args.root))}" + (f" for {args.algos}" if args.algos else ""))
    command = "python scripts/baselines_report.py --root " + " ".join(map(str, args.root))
    if args.algos is not None:
        command += " --algos " + " ".join(args.algos)
    for flag in ("doc", "figure", "criterion_figure"):  # the command that rewrites these files, not the defaults
        if getattr(args, flag) != parser.get_default(flag):
            command += f" --{flag.replace('_', '-')} {getattr(args, flag)}"
    text = args.doc.read_text()
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{args.doc} has no {BEGIN} ... {END} section to fill")
    head, rest = text.split(BEGIN, 1)
    args.doc.write_text(head + BEGIN + "\n" + report(groups, command) + "\n" + END + rest.split(END, 1)[1])
    figure(groups, args.figure)
    criterion_figure(groups, args.criterion_figure)
    print(f"wrote {args.doc}, {args.figure} and {args.criterion_figure} from {sum(len(g.records) for g in groups)} runs in {len(groups)} groups")


if __name__ == "__main__":
    main()
