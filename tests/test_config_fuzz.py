"""scripts/config_fuzz.py on two configs: every numeric key, bad and extreme values, through the config check:
each accepted, or rejected with a message naming the key; nothing else."""
from __future__ import annotations

import pytest

from script_loader import load_script


@pytest.fixture(scope="module")
def fuzz():
    return load_script("config_fuzz")


@pytest.mark.parametrize(("algo", "env"), [("kdhp", "cartpole_real")])  # the script does every pair
def test_every_numeric_key_is_accepted_or_rejected_by_name(fuzz, algo, env):
    out = fuzz.fuzz(algo, env)
    assert out.failures == []
    keys = fuzz.numeric_keys(fuzz.compose_config(f"algo={algo}", f"env={env}"))
    assert out.tried == len(keys) * len(fuzz.VALUES) and out.rejected > out.accepted > 0
    assert ("env.real.mismatch.half_length" in keys) == (env == "cartpole_real") and "eval.balance_steps" in keys


def test_an_accepted_value_runs(fuzz):
    # a few accepted values run a short experiment each (the script's --run-accepted does all of them)
    out = fuzz.fuzz("lqr", "cartpole", run_accepted=True, values=(3, 1e308), keys=("eval.", "env.lqr_R"))
    assert out.failures == [] and out.ran == out.accepted >= 3 and out.rejected >= 3


@pytest.mark.parametrize(("algo", "key", "message"), [
    ("kdhp", "env.lqr_R", r"config key env.lqr_R=1e\+308: LQR's Riccati equation has no finite solution"),
    ("lqr", "algo.R", r"config key algo.R=1e\+308: LQR's Riccati equation has no finite solution"),
    ("kdhp", "algo.actor.init_range", r"config key algo.actor.init_range must be a number in \(0, 1e\+150\], got 1e\+308"),
    ("kdhp", "kernel.sigma", r"config key kernel.sigma must be a number in \(0, 1e\+150\], got 1e\+308"),
    ("td3", "algo.lr_actor", r"config key algo.lr_actor must be a number in \(0, 3e\+38\], got 1e\+308"),
    ("td3", "algo.noise_clip", r"config key algo.noise_clip must be a number in \[0, 3e\+38\], got 1e\+308"),
])  # fmt: skip
def test_values_the_fuzz_found_running_into_errors_are_refused_by_the_check(fuzz, algo, key, message):
    # each was accepted, then failed inside the run (a Riccati solve, a uniform draw, 2 sigma^2 overflowing, a
    # float32 tensor that cannot hold it)
    from torchrl_kdhp import validate

    with pytest.raises(ValueError, match=message):
        validate(fuzz._set(fuzz.compose_config(f"algo={algo}"), key, 1e308))
