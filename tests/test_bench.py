"""scripts/bench.py's command line: its options are checked before any work, and the throughput part runs."""
from __future__ import annotations

import pytest
import torch

from script_loader import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("bench")


@pytest.mark.parametrize("runs", ["0", "1,-3", "ten", ""])
def test_bad_batch_sizes_are_refused_before_any_work(bench, runs, capsys):
    with pytest.raises(SystemExit):
        bench.main(["learner", "throughput", "--runs", runs])
    assert "--runs takes a comma list of positive integers" in capsys.readouterr().err


def test_a_config_override_reaches_the_kdhp_learner(bench):
    # the learner the throughput part times is built from the config with --set's overrides last
    _, agent = bench.build_learner(2, algo="kdhp", extra=("algo.critic.capacity=40", "algo.critic.forgetting=0.9"))
    assert agent.critic.capacity == 40 and agent.critic.forgetting == 0.9
    assert tuple(agent.critic.batch_shape) == (2,)


def test_the_throughput_part_times_the_batch_sizes_asked(bench, capsys):
    threads = torch.get_num_threads()
    try:
        bench.main(["learner", "throughput", "--runs", "1,2", "--steps", "1", "--kdhp", "kdhp",
                    "--set", "algo.critic.capacity=60"])  # fmt: skip
    finally:
        torch.set_num_threads(threads)  # main sets one thread, as the benchmarks run
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| kdhp |") or line.startswith("| dhp |")]
    assert [r.split("|")[3].strip() for r in rows] == ["1", "2", "1", "2"]
    assert all(float(r.split("|")[5].replace(",", "")) > 0 for r in rows)  # learner-steps/s
