"""scripts/baselines_report.py: the comparison tables are read from run directories, not typed in."""
from __future__ import annotations

import json
import statistics
from pathlib import Path

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from script_loader import load_script

report = load_script("baselines_report")


def run_dir(root: Path, name: str, overrides: list[str], records: list[dict], commit: str) -> None:
    d = root / name
    (d / ".hydra").mkdir(parents=True)
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        OmegaConf.save(compose(config_name="config", overrides=overrides), d / ".hydra" / "config.yaml")
    OmegaConf.save(OmegaConf.create(overrides), d / ".hydra" / "overrides.yaml")  # as Hydra writes them
    (d / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    (d / "commit").write_text(commit + "\n")
    if len(records) > 1:  # a batched process, timed by /usr/bin/time
        (d / "time.txt").write_text("1191.95user 3.82system 21:31.71elapsed 92%CPU (0avgtext+0avgdata 790568maxresident)k\n")


def test_reads_both_formats_of_usr_bin_time(tmp_path):
    (tmp_path / "a").write_text("1.0user 0.1system 1:02:03.50elapsed 99%CPU\n")
    (tmp_path / "b").write_text("\tCommand being timed: ...\n\tElapsed (wall clock) time (h:mm:ss or m:ss): 7:32.07\n")
    assert report.elapsed_s(tmp_path / "a") == pytest.approx(3723.5) and report.elapsed_s(tmp_path / "b") == pytest.approx(452.07)
    assert report.elapsed_s(tmp_path / "missing") is None


def baseline(seed: int, success: bool, steps: int, J: float) -> dict:
    curve = [[s, 10_000.0 if (success and s == steps) else 50.0] for s in range(2000, steps + 1, 2000)]
    return {"run": 0, "seed": seed, "success": success, "trials": 7, "steps": steps,
            "steps_to_success": steps if success else None, "J": J, "J_lqr": 0.02, "balanced": 1.0,
            "drift": 0.1, "wall_s": 10.0 * seed, "curve": curve}  # fmt: skip


def kdhp(run: int, lengths: list[int], J: float, frozen: int | None = None) -> dict:
    return {"run": run, "seed": 100 + run, "success": lengths[-1] == 10_000, "trials": len(lengths),
            "steps": sum(lengths), "J": J, "J_lqr": 0.02, "balanced": 1.0, "drift": 0.05, "wall_s": 5.0,
            "trial_lengths": lengths, "frozen_check_every": 100, "steps_to_frozen_success": frozen}  # fmt: skip


@pytest.fixture
def runs(tmp_path):
    root = tmp_path / "outputs"
    run_dir(root, "single/kdhp", ["algo=kdhp", "runs=3"],
            [kdhp(0, [30, 10_000], 0.021, 400), kdhp(1, [40, 60, 10_000], 0.022, 1_000), kdhp(2, [5] * 200, float("nan"))],
            "aaa")  # fmt: skip
    (root / "single/kdhp/frozen_criterion.jsonl").write_text(  # scripts/frozen_criterion.py's output
        "".join(json.dumps({"run": i, "meets": m}) + "\n" for i, m in enumerate([True, False, False]))
    )
    run_dir(root, "single/ddpg/seed0", ["algo=ddpg", "seed=0"], [baseline(0, True, 24_000, 0.03)], "bbb")
    run_dir(root, "single/ddpg/seed1", ["algo=ddpg", "seed=1"], [baseline(1, False, 60_000, 0.5)], "ccc")
    run_dir(root, "single/td3/seed4", ["algo=td3", "seed=4"], [baseline(4, True, 6_000, 0.025)], "bbb")
    run_dir(root, "single/td3raw/seed4", ["algo=td3", "seed=4", "algo.scale_inputs=false"],
            [baseline(4, True, 50_000, 0.04)], "bbb")  # fmt: skip
    run_dir(root, "single/ddpg_wide/seed5", ["algo=ddpg", "seed=5", "algo.hidden=128"], [baseline(5, False, 60_000, 0.4)], "ddd")
    return root


def test_groups_by_algorithm_setting_and_plant(runs):
    loaded = report.load(runs)
    # another setting is another group, named by its override; run keys (seed; scale_inputs has its own label) are not
    assert [(g.plant, g.title) for g in loaded] == [("cartpole", t) for t in
                                                    ["KDHP", "DDPG", "DDPG [algo.hidden=128]", "TD3 (raw states)", "TD3 (scaled inputs)"]]  # fmt: skip
    groups = {g.title: g for g in loaded}
    assert len(groups["DDPG"].records) == 2 and groups["DDPG"].commits == {"bbb", "ccc"}
    assert len(groups["DDPG [algo.hidden=128]"].records) == 1
    assert groups["DDPG"].budget == "60,000 steps" and groups["KDHP"].budget == "200 trials"
    # a batch of the same setting on other seeds is a row of its own, named by its seeds
    run_dir(runs, "single/kdhp_other_seeds", ["algo=kdhp", "runs=2", "seed=500"],
            [{**kdhp(i, [30, 10_000], 0.021, 400), "seed": 500 + i} for i in range(2)], "fff")  # fmt: skip
    kdhp_rows = [g for g in report.load(runs) if g.algo == "kdhp"]
    assert [(g.seed, g.title_seeds, len(g.records)) for g in kdhp_rows] == [(0, "KDHP (seeds 100-102)", 3),
                                                                          (500, "KDHP (seeds 500-501)", 2)]  # fmt: skip


def test_tables_and_the_goal_are_the_records(runs, tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text(f"before\n{report.BEGIN}\nstale\n{report.END}\nafter\n")
    fig = tmp_path / "fig.png"
    report.main(["--root", str(runs), "--doc", str(doc), "--figure", str(fig), "--criterion-figure", str(tmp_path / "one.png"),
                 "--j-opt", str(tmp_path / "none")])  # fmt: skip
    text = doc.read_text()
    assert text.startswith("before\n") and text.endswith("after\n") and "stale" not in text and fig.stat().st_size > 0
    # KDHP: 2 of 3 successful; steps 10,030 and 10,100, before the successful trial 30 and 100; all three
    # runs' steps (10,030 + 10,100 + 1,000) per success: 10,565
    assert ("| KDHP (seeds 100-102) | 200 trials | 3 | 2 of 3 | 10,065 median, 10,065 mean (10,030-10,100) | 700 median, 700 mean (400-1,000); "
            "2 of 3 runs; checked every 100 | 65 median, 65 mean (30-100) | 10,565 | 1,292 for all 3 runs in one process |") in text
    # a baseline's steps to the criterion are its steps to success, checked every algo.eval_every
    assert "| 24,000 | 24,000; 1 of 2 runs; checked every 2,000 | (no trials: checked frozen every 2,000 steps) |" in text
    # J / J_lqr 1.05 and 1.1; one of the two meets the baselines' frozen criterion; a baseline's success is it
    assert "| 1.075 (1.100) | - | 1 of 2 | aaa |" in text and "| 1.500 (1.500) | - | 1 of 1 | bbb, ccc |" in text  # no J_opt here
    assert "| DDPG (seeds 0, 1) | 60,000 steps | 2 | 1 of 2 | 24,000 | 24,000; 1 of 2 runs; checked every 2,000 | (no trials: checked frozen every 2,000 steps) | 84,000 |" in text
    # the one measure: KDHP median 700 against the best baseline's 6,000, met after more than 4,000; the
    # successful baseline runs' 6,000, 24,000 and 50,000 (median 24,000) were met after more than 22,000 (median)
    assert "the best baseline run met it within 6,000 steps and after more than 4,000" in text
    assert (f"Best baseline / KDHP median: {4_000 / 700:.1f}x to {6_000 / 700:.1f}x; median baseline / KDHP median: "
            f"{22_000 / 700:.1f}x to {24_000 / 700:.1f}x.") in text
    # the goal: the best baseline run is TD3 (scaled inputs) seed 4 at 6,000 steps
    mean_all, mean_before = statistics.mean([10_030, 10_100]), statistics.mean([30, 100])
    assert f"Best baseline / KDHP: {6_000 / mean_all:.2f}x (counting KDHP's successful trial) to {6_000 / mean_before:.1f}x" in text
    assert f"median of the 3 successful baseline runs {24_000:,}" in text
    assert "(single/td3/seed4, J / J_lqr 1.250)" in text
    # by algorithm: DDPG 24,000 (1 of 2), TD3 raw 50,000, TD3 scaled 6,000: the least is TD3 (scaled inputs)
    assert "DDPG 24,000 (1 of 2 runs); DDPG [algo.hidden=128] - (0 of 1); TD3 (raw states) 50,000 (1 of 1 runs); TD3 (scaled inputs) 6,000 (1 of 1 runs)" in text
    assert f"the least, TD3 (scaled inputs)'s, over KDHP's: {6_000 / mean_all:.1f}x to {6_000 / mean_before:.1f}x." in text
    assert f"KDHP 10,565, the least of the baselines TD3 (scaled inputs)'s 6,000: {6_000 / 10_565:.1f}x." in text
    assert "| cartpole | TD3 (scaled inputs) | 4 | yes | 6,000 | 6,000 |" in text
    assert "| cartpole | DDPG | 1 | no | - | 60,000 | 10 | 7 | 50 (at 2,000) | 25.000 |" in text


def test_the_one_criterion_table_counts_runs_that_never_met_it_and_bootstraps_over_seeds(runs, tmp_path):
    mppi = {**kdhp(0, [10_000], 0.019, 0), "act_ms": 12.5}
    run_dir(runs, "single/mppi", ["algo=mppi", "runs=1"], [mppi], "eee")
    (tmp_path / "jopt").mkdir()
    (tmp_path / "jopt" / "cartpole_g0.95_s20_seed20140101_b10.0_ilqr.json").write_text(json.dumps({"J_opt": 0.02}))
    doc, fig = tmp_path / "doc.md", tmp_path / "one.png"
    doc.write_text(f"{report.BEGIN}\n{report.END}\n")
    report.main(["--root", str(runs), "--doc", str(doc), "--figure", str(tmp_path / "f.png"), "--criterion-figure", str(fig),
                 "--j-opt", str(tmp_path / "jopt")])  # fmt: skip
    text, rows = doc.read_text(), {}
    for line in text.split("The one criterion", 1)[1].split("Every run:", 1)[0].splitlines():
        if line.startswith("| ") and not line.startswith("| algorithm"):
            rows[line.split(" | ")[0][2:]] = line.split(" | ")[1:]
    # KDHP 400, 1,000 and never: median 1,000; J / J_opt of the two that met it 1.05, 1.1
    assert rows["KDHP (seeds 100-102)"][:5] == ["3 (100)", "2 of 3", "1,000 (400-1,000)", "-", "1.075"]
    # a fixed controller meets it before any interaction; its record's time per control step is shown
    assert rows["MPPI"][:6] == ["1 (100)", "1 of 1", "0 (no learning)", "-", "0.950", "12.5"]
    # DDPG met it once in two runs: its median is never; a draw of its met run twice is finite, over a draw of
    # KDHP's never-met run twice (7 in 27) it is 0; TD3 (scaled inputs): 6,000 / 1,000
    assert rows["DDPG"][2:4] == ["never", "never [0.0x, never]"]
    # every run's table: J / J_opt of the successful runs too (KDHP's 0.021 and 0.022 over J_opt 0.02)
    assert "| 1.075 (1.100) | 1.075 | 1 of 2 | aaa |" in text.split("Every run:", 1)[1]
    assert rows["TD3 (scaled inputs)"][3].startswith("6.0x [")
    assert fig.stat().st_size > 0
    # several roots, and only some algorithms' rows: the MPPI run moved to a root of its own
    other = tmp_path / "other"
    other.mkdir()
    (runs / "single/mppi").rename(other / "mppi")
    report.main(["--root", str(runs), str(other), "--algos", "kdhp", "mppi", "--doc", str(doc), "--figure", str(tmp_path / "f.png"),
                 "--criterion-figure", str(fig), "--j-opt", str(tmp_path / "jopt")])  # fmt: skip
    text = doc.read_text()
    # the command it prints rewrites the same files (with the default figures it would overwrite the main doc's)
    assert (f"python scripts/baselines_report.py --root {runs} {other} --algos kdhp mppi --doc {doc} "
            f"--figure {tmp_path / 'f.png'} --criterion-figure {fig}`") in text
    assert "| MPPI | 1 (100) |" in text and "| KDHP (seeds 100-102) | 3 (100) |" in text and "DDPG" not in text


def test_the_bootstrap_interval_is_the_percentiles_of_resampled_median_ratios():
    assert report.median_ratio_ci([5.0] * 4, [2.0] * 7) == (2.5, 2.5)  # nothing to resample differently
    lo, hi = report.median_ratio_ci([10.0, 20.0, 30.0, 40.0, 50.0], [1.0, 2.0, 3.0])
    assert 10 / 3 <= lo < 30 / 2 < hi <= 50  # within the extreme ratios of medians, around the point estimate
    assert report.median_ratio_ci([10.0, 20.0, 30.0, 40.0, 50.0], [1.0, 2.0, 3.0]) == (lo, hi)  # seeded
    # by enumeration: a one-seed side against [1, inf] resamples to the median of (1, 1), (1, inf) or (inf, inf)
    assert report.median_ratio_ci([4.0], [1.0, float("inf")]) == (0.0, 4.0)


def test_refuses_a_doc_without_the_markers_and_a_directory_without_its_config(runs, tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("no markers\n")
    with pytest.raises(SystemExit, match="no <!-- baselines_report: begin -->"):
        report.main(["--root", str(runs), "--doc", str(doc), "--figure", str(tmp_path / "f.png"),
                     "--criterion-figure", str(tmp_path / "one.png")])  # fmt: skip
    assert doc.read_text() == "no markers\n"
    seed0 = runs / "single" / "ddpg" / "seed0"
    (seed0 / ".hydra" / "config.yaml").rename(seed0 / "config.yaml")  # as scripts/reproduce_paper.py leaves a row
    (seed0 / ".hydra" / "overrides.yaml").unlink()
    row = next(g for g in report.load(runs) if any(r["_dir"] == "single/ddpg/seed0" for r in g.records))
    assert row.algo == "ddpg" and row.setting == "" and row.plant == "cartpole"
    (seed0 / "config.yaml").unlink()
    with pytest.raises(SystemExit, match="no .hydra/config.yaml or config.yaml"):
        report.load(runs)


def test_frozen_criterion_of_kdhp_runs_agrees_with_their_frozen_test(tmp_path):
    """scripts/frozen_criterion.py: with eval.balance_steps = env.max_steps the baselines' criterion (every test
    state within the limits for env.max_steps frozen steps) is the frozen test's ``balanced == 1``; the check
    loads the actors from the checkpoints, the frozen test used them in memory."""
    criterion = load_script("frozen_criterion")
    from torchrl_kdhp.experiment import run_experiment
    from torchrl_kdhp.training import ResultsFile

    overrides = ["progress=false", "runs=4", "seed=21", "env.max_steps=300", "eval.balance_steps=300", "eval.states=3", "max_trials=6"]
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", overrides=overrides)
        lqr = compose(config_name="config", overrides=[*overrides, "algo=lqr"])
        sac = compose(config_name="config", overrides=[*overrides, "algo=sac"])
    run_experiment(cfg, tmp_path / "kdhp")
    (tmp_path / "kdhp" / ".hydra").mkdir()
    OmegaConf.save(cfg, tmp_path / "kdhp" / ".hydra" / "config.yaml")
    records = {r["run"]: r for r in ResultsFile(tmp_path / "kdhp" / "results.jsonl").read()}
    checked = criterion.check(tmp_path / "kdhp")
    assert [c["run"] for c in checked] == [0, 1, 2, 3] and [c["seed"] for c in checked] == [21, 22, 23, 24]
    for c in checked:
        assert c["meets"] == (records[c["run"]]["balanced"] == 1.0)
        assert len(c["steps_balanced"]) == 3 and all(0 <= s <= 300 for s in c["steps_balanced"])
    assert {c["meets"] for c in checked} == {True, False}  # these seeds give both (one run that met the
    # protocol's shortened criterion does not meet the frozen one)
    # a run whose record was lost (a kill after its checkpoint) runs again on resume, into a checkpoint of its
    # own: the check still lists it once, from that newest checkpoint
    lines = (tmp_path / "kdhp" / "results.jsonl").read_text().splitlines()
    (tmp_path / "kdhp" / "results.jsonl").write_text("".join(l + "\n" for l in lines if json.loads(l)["run"] != 2))
    groups = len(list((tmp_path / "kdhp" / "checkpoints").iterdir()))  # one per batch of runs tested together
    run_experiment(cfg, tmp_path / "kdhp")
    assert len(list((tmp_path / "kdhp" / "checkpoints").iterdir())) == groups + 1
    assert criterion.check(tmp_path / "kdhp") == checked  # the rerun is the same run: the same seed, the same policy
    (tmp_path / "lqr" / ".hydra").mkdir(parents=True)
    OmegaConf.save(lqr, tmp_path / "lqr" / ".hydra" / "config.yaml")
    assert criterion.check(tmp_path / "lqr") == [{"run": 0, "seed": 21, "steps_balanced": [300] * 3, "meets": True}]
    OmegaConf.save(sac, tmp_path / "lqr" / ".hydra" / "config.yaml")
    with pytest.raises(SystemExit, match="this check is for the online protocol's algorithms"):
        criterion.check(tmp_path / "lqr")
