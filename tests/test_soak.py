"""scripts/soak.py: one KDHP run learning without end, its critic's P symmetric positive definite and every
learned value finite at each check. The default suite runs a short soak; ``python -m pytest -m slow`` runs the
10^6-step one (about 20 min compiled on a 2-core machine)."""
from __future__ import annotations

import json

import pytest

from script_loader import load_script


@pytest.fixture(scope="module")
def soak():
    return load_script("soak")


def test_a_short_soak_checks_as_it_goes(soak, tmp_path):
    out = tmp_path / "soak.jsonl"
    summary = soak.soak(600, check_every=200, out=out)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["step"] for r in rows[:-1]] == [200, 400, 600] and rows[-1] == summary
    assert summary["ok"] and summary["max_asymmetry"] <= 1e-12 and summary["min_eig"] > 0 and summary["dict_size"] > 1


@pytest.mark.slow
def test_a_million_learning_steps_keep_p_positive_definite_and_everything_finite(soak, tmp_path):
    # with bounded forgetting, the setting for learning that goes on past success: the single link's default
    # (forgetting 0.999 unbounded) winds P up once the pole is balanced, and its soak broke down after 60,000
    # steps (docs/results/soak.md); the protocol ends a run at its first success, long before that
    summary = soak.soak(1_000_000, check_every=10_000, compile=True, out=tmp_path / "soak.jsonl",
                        overrides=("algo.critic.bounded_forgetting=true",))  # fmt: skip
    assert summary["steps"] == 1_000_000 and summary["ok"], summary
