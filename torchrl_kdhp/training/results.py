"""Per-run records (``results.jsonl``), resume, and the aggregate tables (Table III's format)."""
from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import os
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from torchrl.record.loggers import Logger, get_logger


@dataclass
class RunRecord:
    """One run's line of ``results.jsonl``, the same fields for every algorithm (None where one does not apply).

    Attributes:
        run, seed: the run's index in the experiment and its seed (``seed + run``).
        success: whether the run learned to balance (a trial of ``env.max_steps`` steps; an off-policy
            baseline: a frozen check that keeps every test state within the limits).
        trials: trials used (the successful one's index when successful; a baseline: episodes ended).
        steps: interaction steps used (when successful: up to the end of the first successful trial).
        learned_trials, learned_steps: the online protocol's trials and steps the run learned in all: those
            of ``trials`` and ``steps`` unless it learned on past its first success (``success_trials > 1``).
        J, J_theta, balanced, drift: the frozen final policy's test
            (:func:`~torchrl_kdhp.training.evaluate.evaluate_policy`); ``J_lqr`` and ``J_theta_lqr``: LQR's
            on the same states.
        dict_size: a kernel critic's dictionary size.
        wall_s: the run's wall time.
        act_ms: the acting policy's mean wall time per interaction step of the online protocol (one call
            acts for every learning run of the batch; a planner's is its compute per control step).
        trial_lengths: the online protocol's steps per trial.
        costate_slope, costate_corr: the final critic against the exact costate of the linearized closed
            loop, per state component (:func:`~torchrl_kdhp.control.costate_accuracy`).
        nonfinite: the learner's modules whose weights are inf or NaN at the end; ``diverged``: why the run was
            stopped early, or None: which part (actor, critic, model) diverged first, at which step and trial
            (inf, NaN, or past :func:`~torchrl_kdhp.nets.divergence_bound`).
        steps_to_success, curve: an off-policy baseline's steps to its first successful check, and its
            learning curve (``[steps, mean steps balanced from the test states]`` per check).
        frozen_check_every, steps_to_frozen_success: every algorithm's measure on the baselines' criterion
            (every test state balanced for ``env.max_steps`` frozen steps): the check's interval in
            interaction steps (``eval.check_every``; a baseline's ``algo.eval_every``; None: not checked) and
            the steps to the first check the policy met (None: never met, or not checked). An online run is
            also checked before learning and at its last step.
        deploy_env ... balanced_lqr_deploy: scheme 1 (learn in simulation, deploy frozen), with ``eval.deploy``.
        model_error_F, model_error_G: with ``model=learned``, the learned model's final ``F = dx'/dx`` and ``G =
            dx'/du`` at the origin against those of the plant the env simulates (a rig's hidden true plant),
            each ``|learned - true| / |true|`` (Frobenius norms).
    """

    run: int
    seed: int
    success: bool
    trials: int
    steps: int
    J: float
    J_lqr: float
    J_theta: float
    J_theta_lqr: float
    balanced: float
    drift: float
    wall_s: float
    act_ms: float | None = None
    dict_size: int | None = None
    trial_lengths: list[int] | None = None
    costate_slope: list[float] | None = None
    costate_corr: list[float] | None = None
    nonfinite: list[str] = field(default_factory=list)
    diverged: str | None = None
    steps_to_success: int | None = None
    curve: list[list[float]] | None = None
    frozen_check_every: int | None = None
    steps_to_frozen_success: int | None = None
    deploy_env: str | None = None
    balanced_disturbed: float | None = None
    accepted: bool | None = None
    J_deploy: float | None = None
    J_lqr_deploy: float | None = None
    balanced_deploy: float | None = None
    balanced_lqr_deploy: float | None = None
    model_error_F: float | None = None
    model_error_G: float | None = None
    learned_trials: int | None = None
    learned_steps: int | None = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# the fields a line of results.jsonl must have to count as a run's record (older records lack the later ones)
RECORD_FIELDS = ("run", "seed", "success", "trials", "steps", "J", "J_lqr", "wall_s")


def is_record(value) -> bool:
    """Whether a parsed line of ``results.jsonl`` is a complete run record (has every ``RECORD_FIELDS``)."""
    return isinstance(value, dict) and all(k in value for k in RECORD_FIELDS)


LOGGERS = {"csv": None, "tensorboard": "tensorboard", "wandb": "wandb", "none": None}  # kind: the module it needs


def attempt_logger(out_dir: str | Path, kind: str = "csv") -> Logger | None:
    """TorchRL's logger of ``kind`` (``logger=`` in the config) for this attempt at the experiment in ``out_dir``:
    ``<kind>/attempt_<k>/`` (k = 0, 1, ... for the first run, each resume), so that a resume, whose steps count
    from 0 again, never mixes its rows with the earlier attempt's. ``"wandb"`` logs offline (``wandb sync``
    uploads it later); ``"none"`` gives None (no log)."""
    if kind == "none":
        return None
    root = Path(out_dir) / kind
    root.mkdir(parents=True, exist_ok=True)
    k = sum(1 for p in root.iterdir() if p.name.startswith("attempt_"))
    if kind == "wandb":  # its files go to the log_dir itself
        return get_logger(kind, str(root / f"attempt_{k}"), f"attempt_{k}",
                          wandb_kwargs={"offline": True, "project": "torchrl-kdhp"})  # fmt: skip
    return get_logger(kind, str(root), f"attempt_{k}")


def missing_logger_package(kind: str) -> str | None:
    """The package that logger ``kind`` needs and this environment lacks (None when it has it)."""
    module = LOGGERS[kind]
    return module if module is not None and importlib.util.find_spec(module) is None else None


class ResultsFile:
    """``results.jsonl``: one JSON object per run, appended (and flushed) when the run ends.

    Reading it back skips nothing silently: a line that is not a complete record raises ``ValueError``
    naming the line, except a torn last line (an interrupted write), which is dropped. Appending after a
    torn last line first moves the fragment aside, to ``<name>.torn`` (a complete record that only lacks
    its newline gets the newline instead), so new records never join it; each append is one write, flushed
    and synced.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def append(self, records: Iterable[RunRecord | dict]) -> None:
        text = "".join(
            json.dumps(r.to_dict() if isinstance(r, RunRecord) else r, allow_nan=True) + "\n" for r in records
        )
        self._mend_torn_tail()
        with self.path.open("a") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())

    def _mend_torn_tail(self) -> None:
        if not self.path.exists() or self.path.stat().st_size == 0:
            return
        data = self.path.read_bytes()
        if data.endswith(b"\n"):
            return
        cut = data.rfind(b"\n") + 1
        fragment = data[cut:]
        try:
            complete = is_record(json.loads(fragment))
        except (json.JSONDecodeError, UnicodeDecodeError):
            complete = False
        if complete:
            with self.path.open("ab") as f:
                f.write(b"\n")
            return
        with self.path.with_name(self.path.name + ".torn").open("ab") as f:
            f.write(fragment + b"\n")
        with self.path.open("r+b") as f:
            f.truncate(cut)

    def read(self) -> list[dict]:
        if not self.path.exists():
            return []
        lines = self.path.read_text().splitlines()
        records = []
        for i, line in enumerate(lines):
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                if i == len(lines) - 1:
                    break  # torn final line from an interrupted write
                raise ValueError(f"{self.path}:{i + 1} is not valid JSON") from None
            if not is_record(record):
                missing = [k for k in RECORD_FIELDS if k not in record] if isinstance(record, dict) else list(RECORD_FIELDS)
                raise ValueError(f"{self.path}:{i + 1} is missing the fields {missing}")
            records.append(record)
        return records

    def done_runs(self) -> set[int]:
        return {r["run"] for r in self.read()}


def _mean(values: Sequence[float | None]) -> float:
    values = [v for v in values if v is not None]  # fields a record does not have (dict_size for DHP)
    return sum(values) / len(values) if values else float("nan")


def _median_components(lists: Sequence[list[float] | None]) -> list[float] | None:
    """Per-component median of the non-None lists (``costate_slope``, ``costate_corr``), or None."""
    lists = [v for v in lists if v is not None]
    if not lists:
        return None
    return [statistics.median(column) for column in zip(*lists, strict=True)]


DIVERGED_COST_RATIO = 1e6


def j_opt_path(cfg, j_opt_dir: str | Path) -> Path:
    """The file of ``scripts/reproduce_paper.py``'s J_opt cache (the optimum over control sequences within the
    bound from the test states) for ``cfg``'s plant, discount, test states and bound, under ``j_opt_dir``."""
    key = f"{cfg.env.name}_g{cfg.gamma}_s{cfg.eval.states}_seed{cfg.eval.seed}_b{cfg.env.action_bound}_ilqr"
    return Path(j_opt_dir) / f"{key}.json"


def frozen_policy_diverged(record: dict) -> bool:
    """Whether a run's frozen policy diverged from some test state: ``J`` is not finite, or over
    ``DIVERGED_COST_RATIO`` times LQR's ``J`` on the same states (the state has grown by orders of magnitude)."""
    J, J_lqr = record["J"], record.get("J_lqr")
    return not math.isfinite(J) or (J_lqr is not None and math.isfinite(J_lqr) and J > DIVERGED_COST_RATIO * J_lqr)


def summarize(records: Sequence[dict]) -> dict:
    """Table III's aggregates: success rate; min, max and mean trials over successful runs; mean J and ratios."""
    ok = [r for r in records if r["success"]]
    trials = [r["trials"] for r in ok]
    # a frozen policy that drives some test state to a non-finite value, or whose cost is over a million
    # times LQR's (a state blown up by orders of magnitude), has no meaningful J; count those apart
    finite = [r for r in ok if not frozen_policy_diverged(r)]
    summary = {
        "runs": len(records),
        "success_rate": len(ok) / len(records) if records else float("nan"),
        "trials_mean": _mean(trials),
        "trials_min": min(trials) if trials else None,
        "trials_max": max(trials) if trials else None,
        "steps_mean": _mean([r["steps"] for r in ok]),
        "diverged": len(ok) - len(finite),
        "J_mean": _mean([r["J"] for r in finite]),
        "J_lqr": _mean([r["J_lqr"] for r in records]),
        "J_over_J_lqr": _mean([r["J"] / r["J_lqr"] for r in finite if r.get("J_lqr")]),
        "J_theta_mean": _mean([r.get("J_theta") for r in finite]),
        "balanced_mean": _mean([r.get("balanced") for r in finite]),
        "drift_mean": _mean([r.get("drift") for r in finite]),
        "dict_size_mean": _mean([r.get("dict_size") for r in records]),
        "nonfinite_runs": sum(1 for r in records if r.get("nonfinite") or r.get("diverged")),
        "costate_slope_median": _median_components([r.get("costate_slope") for r in ok]),
        "costate_corr_median": _median_components([r.get("costate_corr") for r in ok]),
        "wall_s_max": max((r["wall_s"] for r in records), default=float("nan")),
        "act_ms_mean": _mean([r.get("act_ms") for r in records]),
    }
    checked = [r for r in records if r.get("frozen_check_every") is not None]
    if checked:  # the baselines' criterion, checked while learning (eval.check_every)
        met = [r["steps_to_frozen_success"] for r in checked if r.get("steps_to_frozen_success") is not None]
        summary.update(
            frozen_checked=len(checked),
            frozen_check_every=sorted({r["frozen_check_every"] for r in checked}),
            frozen_met=len(met),
            steps_to_frozen_success_median=statistics.median(met) if met else None,
            steps_to_frozen_success_mean=_mean(met),
        )
    if any(r.get("learned_steps") not in (None, r["steps"]) for r in ok):  # learned on past the first success
        summary.update(learned_trials_mean=_mean([r["learned_trials"] for r in ok]),
                       learned_steps_mean=_mean([r["learned_steps"] for r in ok]))
    if any(r.get("J_deploy") is not None for r in records):  # scheme 1: frozen policies deployed on eval.deploy
        accepted = [r for r in records if r.get("accepted") and not frozen_policy_diverged(r)]
        summary.update(
            deploy_env=records[0].get("deploy_env"),
            accepted_rate=len(accepted) / len(records),
            J_deploy_mean=_mean([r["J_deploy"] for r in accepted]),
            J_lqr_deploy=_mean([r["J_lqr_deploy"] for r in records]),
            balanced_deploy_mean=_mean([r["balanced_deploy"] for r in accepted]),
            balanced_disturbed_mean=_mean([r.get("balanced_disturbed") for r in ok]),
        )
    return summary


def _fmt(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def _fmt_components(values: list[float] | None) -> str:
    return "-" if values is None else " / ".join(_fmt(v, 3) for v in values)


def summary_markdown(summary: dict, *, title: str, settings: dict | None = None) -> str:
    """A markdown table of :func:`summarize`'s output, with the settings that produced it."""
    s = summary
    trials = "-" if s["trials_min"] is None else f"{_fmt(s['trials_mean'], 3)} ({s['trials_min']}-{s['trials_max']})"
    rows = [
        ("runs", _fmt(s["runs"])),
        ("success rate", f"{100 * s['success_rate']:.0f}%" if s["runs"] else "-"),
        ("avg trials (min-max), successful runs", trials),
        ("avg interaction steps, successful runs", _fmt(s["steps_mean"], 6)),
        ("frozen policies that diverge from a test state (J not finite or over 1e6 J_lqr)", _fmt(s["diverged"])),
        ("J: the frozen final policy's discounted cost from the test states, mean (successful runs with a finite J)",
         _fmt(s["J_mean"])),
        ("J_lqr: LQR's J from the same test states", _fmt(s["J_lqr"])),
        ("J / J_lqr, mean", _fmt(s["J_over_J_lqr"])),
        ("J_theta: J with the cart starting at rest, mean", _fmt(s["J_theta_mean"])),
        ("test states balanced for eval.balance_steps frozen steps (fraction, mean)", _fmt(s["balanced_mean"])),
        ("cart drift, max abs x (m), mean", _fmt(s["drift_mean"])),
        ("dictionary size (elements), mean over runs", _fmt(s["dict_size_mean"], 4)),
        ("runs stopped because their learned weights diverged (inf, NaN or past the overflow bound)", _fmt(s.get("nonfinite_runs"))),
        ("costate slope per state component, learned on exact (median, successful runs)",
         _fmt_components(s.get("costate_slope_median"))),
        ("costate correlation per state component (median, successful runs)",
         _fmt_components(s.get("costate_corr_median"))),
        ("wall time (s)", _fmt(s["wall_s_max"], 4)),
        ("acting policy's time per control step (ms; one call for the batch's learning runs), mean",
         _fmt(s.get("act_ms_mean"), 3)),
    ]
    if "learned_steps_mean" in s:
        rows += [("trials and interaction steps learned in all, past the first success (success_trials), mean over "
                  "successful runs", f"{_fmt(s['learned_trials_mean'], 3)}, {_fmt(s['learned_steps_mean'], 6)}")]
    if "frozen_checked" in s:
        every = ", ".join(f"{e:,}" for e in s["frozen_check_every"])
        rows += [
            (f"runs whose policy met the baselines' frozen criterion, checked every {every} steps",
             f"{s['frozen_met']} of {s['frozen_checked']}"),
            ("interaction steps to it, median (mean)",
             "-" if not s["frozen_met"] else f"{_fmt(s['steps_to_frozen_success_median'], 6)} ({_fmt(s['steps_to_frozen_success_mean'], 6)})"),
        ]  # fmt: skip
    if "deploy_env" in s:
        rows += [
            ("test states balanced under simulated impulses (successful runs)", _fmt(s["balanced_disturbed_mean"])),
            (f"accepted (balanced every test state, plain and disturbed) and deployed on {s['deploy_env']}",
             f"{100 * s['accepted_rate']:.0f}%"),
            (f"J on {s['deploy_env']}, accepted runs", _fmt(s["J_deploy_mean"])),
            (f"J_lqr on {s['deploy_env']}", _fmt(s["J_lqr_deploy"])),
            (f"test states balanced on {s['deploy_env']}", _fmt(s["balanced_deploy_mean"])),
        ]
    lines = [f"## {title}", "", "| measure | value |", "| --- | --- |"]
    lines += [f"| {k} | {v} |" for k, v in rows]
    lines += ["", "J, balanced, drift and the costate measures are defined in the README (\"Training from the command line\")."]
    if settings:
        lines += ["", "Settings: " + ", ".join(f"{k}={v}" for k, v in settings.items())]
    return "\n".join(lines) + "\n"
