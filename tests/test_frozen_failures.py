"""scripts/frozen_failures.py: how a frozen policy leaves the limits, and its linearized loop's spectral radius."""
from __future__ import annotations

import torch
from hydra import compose, initialize_config_module

from torchrl_kdhp.control import LQRPolicy
from torchrl_kdhp.training import build_env
from torchrl_kdhp.training.evaluate import test_states as draw_test_states

from script_loader import load_script

script = load_script("frozen_failures")


class Gain(torch.nn.Module):
    """``u = K x`` with the ``input_jacobian`` an actor has."""

    def __init__(self, K: torch.Tensor) -> None:
        super().__init__()
        self.K = K

    def input_jacobian(self, x: torch.Tensor) -> torch.Tensor:
        return self.K


def test_the_failures_and_the_radius_of_known_policies():
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", overrides=["eval.states=4", "eval.balance_steps=300"])
    env = build_env(cfg, [0])
    states = draw_test_states(env, 4, seed=int(cfg.eval.seed))
    lqr = LQRPolicy(env.plant, R=float(cfg.env.lqr_R), action_bound=env.action_bound)
    assert script.failures(env, lambda x: lqr.module(x), states, cfg) == []  # LQR keeps every state
    # no action: every pole falls, first of the two limits, within the 300 steps
    fallen = script.failures(env, lambda x: torch.zeros(*x.shape[:-1], 1, dtype=x.dtype), states, cfg)
    assert [f["state"] for f in fallen] == [0, 1, 2, 3] and {f["limit"] for f in fallen} == {"pole"}
    assert all(0 < f["step"] < 300 for f in fallen)
    # the radius is the largest |eigenvalue| of A + B K: below 1 for LQR's gain, the open loop's (above 1) for K = 0
    A, B = (J.detach() for J in env.plant.linearize())
    K = -lqr.K.detach().to(A.dtype)
    assert abs(script.radius(Gain(K), env.plant) - float(torch.linalg.eigvals(A + B @ K).abs().max())) < 1e-12
    assert script.radius(Gain(K), env.plant) < 1 < script.radius(Gain(torch.zeros_like(K)), env.plant)
