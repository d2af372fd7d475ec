"""LQRPolicy: Riccati solution, Schur stability, and balancing both plants for a full trial."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_kdhp import make_env, make_plant
from torchrl_kdhp.control import LQRPolicy, cost_weights


@pytest.mark.parametrize("name", ["cartpole", "double_cartpole"])
def test_gain_solves_riccati_and_closed_loop_is_schur_stable(name):
    plant = make_plant(name)
    policy = LQRPolicy(plant, R=1e-3)
    A, B, K, P = (t.numpy() for t in (policy.A, policy.B, policy.K, policy.P))
    Q = plant.Q.numpy()
    R = 1e-3 * np.eye(1)
    # P = Q + A^T P A - A^T P B (R + B^T P B)^-1 B^T P A, and K = (R + B^T P B)^-1 B^T P A
    residual = Q + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) - P
    assert np.abs(residual).max() < 1e-8 * np.abs(P).max()
    np.testing.assert_allclose(K, np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A), rtol=1e-10)
    assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1.0


def test_cost_weights_are_half_the_hessian():
    Q, R = cost_weights(make_plant("cartpole"))
    torch.testing.assert_close(Q, torch.diag(torch.tensor([0.25, 0.0, 0.25, 0.0], dtype=torch.float64)))
    assert R.abs().max() == 0


@pytest.mark.parametrize("name", ["cartpole", "double_cartpole"])
def test_lqr_balances_100_initial_states_for_a_full_trial(name):
    env = make_env(name, batch_size=[100], seed=123)
    policy = LQRPolicy(env.plant, R=1e-3, action_bound=env.action_bound)
    with torch.no_grad():
        td = env.rollout(10_000, policy, break_when_any_done=False)
    assert td.shape == (100, 10_000)
    assert not td["next", "terminated"].any()
    assert td["next", "truncated"][:, -1].all()
    assert td["action"].abs().max() <= env.action_bound


def test_lqr_bad_input():
    plant = make_plant("cartpole")
    with pytest.raises(ValueError, match="R must be a number > 0"):
        LQRPolicy(plant, R=0.0)
    with pytest.raises(ValueError, match="gamma must be in"):
        LQRPolicy(plant, gamma=1.5)
    with pytest.raises(ValueError, match="action_bound"):
        LQRPolicy(plant, action_bound=-1.0)
