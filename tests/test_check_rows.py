"""scripts/check_rows.py: the run-for-run comparison of a rerun table row with its committed records, and its
command line's checks before any run."""
from __future__ import annotations

import copy

import pytest

from script_loader import SCRIPTS, load_script
from torchrl_kdhp.training import ResultsFile

check = load_script("check_rows")
COMMITTED = SCRIPTS.parent / "docs/results/paper_runs/runs"


def test_first_parting_step_counts_the_steps_of_the_trials_before():
    assert check.first_parting_step([5, 7, 10], [5, 7, 10]) == -1
    assert check.first_parting_step([5, 7, 10], [5, 9, 3]) == 12  # trial 2 parts after 5 + 7 steps
    assert check.first_parting_step([5, 7], [5, 7, 4]) == 12  # one run went on for another trial


def test_compare_finds_the_identical_and_the_parting_runs():
    records = ResultsFile(next(COMMITTED.glob("kdhp_cartpole_7c081138b8")) / "results.jsonl").read()  # Table III's KDHP row
    same = check.compare(records, copy.deepcopy(records))
    assert len(same["identical"]) == len(records) == 100 and not same["parting"] and same["worst_relative"] == 0.0
    changed = copy.deepcopy(records)
    i = next(i for i, r in enumerate(records) if len(r["trial_lengths"]) >= 4)
    run, lengths = changed[i], records[i]["trial_lengths"]
    run["trial_lengths"] = [*lengths[:2], lengths[2] + 1, *lengths[3:]]  # its third trial one step longer
    run["J"] = records[i]["J"] * (1 + 1e-3)
    out = check.compare(records, changed)
    assert out["parting"] == {run["run"]: sum(lengths[:3])}
    assert len(out["identical"]) == 99 and out["worst_relative"] == pytest.approx(1e-3, rel=1e-9)
    with pytest.raises(ValueError, match="different runs"):
        check.compare(records, records[:-1])


@pytest.mark.parametrize(("argv", "message"), [
    (["--tables", "table9", "--rows", "KDHP"], "unknown table"),
    (["--tables", "table3", "--rows", "KDHP,no such row"], "table3 has no row"),
])
def test_bad_rows_are_refused_before_any_run(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit):
        check.main([*argv, "--out", str(tmp_path / "out")])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
