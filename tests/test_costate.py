"""Costate accuracy: the exact costate of a linearized closed loop, and the learned lambda regressed on it."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_module
from scipy.linalg import solve_discrete_lyapunov

from torchrl_kdhp import make_env, make_plant
from torchrl_kdhp.algorithms import build_agent
from torchrl_kdhp.control import LQRPolicy, closed_loop_costate, cost_weights, costate_accuracy
from torchrl_kdhp.training import build_env
from torchrl_kdhp.training.evaluate import test_states as draw_test_states

F64 = torch.float64
GAMMA = 0.95


def lqr_gains(plant, Rs) -> torch.Tensor:
    """Stabilizing gains ``u = K x``, one per action weight: ``(len(Rs), m, n)``."""
    return torch.stack([-LQRPolicy(plant, R=R, action_bound=None).K for R in Rs])


class LinearActor:
    """du/dx = K for every state (what costate_accuracy reads of an actor)."""

    def __init__(self, K: torch.Tensor) -> None:
        self.K = K

    def input_jacobian(self, x: torch.Tensor) -> torch.Tensor:
        return self.K.expand(*x.shape[:-1], *self.K.shape[-2:])


@pytest.mark.parametrize("name", ["cartpole", "double_cartpole"])
def test_closed_loop_costate_is_scipys_discounted_lyapunov_solution(name):
    plant = make_plant(name)
    K = lqr_gains(plant, [1e-6, 1e-3, 1.0])
    P, ok = closed_loop_costate(plant, K, GAMMA)
    assert ok.all()
    A, B = (J.numpy() for J in plant.linearize())
    Q, R = (w.numpy() for w in cost_weights(plant))
    for k in range(len(K)):
        Kk = K[k].numpy()
        Acl = A + B @ Kk
        expected = solve_discrete_lyapunov(np.sqrt(GAMMA) * Acl.T, Q + Kk.T @ R @ Kk)
        np.testing.assert_allclose(P[k].numpy(), expected, rtol=1e-9, atol=1e-12 * np.abs(expected).max())
        # the cost-to-go x^T P x is the discounted sum of the closed loop's costs
        x, total = torch.full((plant.state_dim,), 0.01, dtype=F64), 0.0
        for t in range(2000):
            total += GAMMA**t * float(x @ torch.as_tensor(Q + Kk.T @ R @ Kk) @ x)
            x = torch.as_tensor(Acl) @ x
        x0 = torch.full((plant.state_dim,), 0.01, dtype=F64)
        assert float(x0 @ P[k] @ x0) == pytest.approx(total, rel=1e-9)


def test_no_costate_for_a_closed_loop_unstable_under_the_discount():
    plant = make_plant("cartpole")  # upright pole: the open loop grows 1.11x a step, past 1 / sqrt(0.95)
    K = torch.cat([torch.zeros(1, 1, 4, dtype=F64), lqr_gains(plant, [1e-3])])
    P, ok = closed_loop_costate(plant, K, GAMMA)
    assert ok.tolist() == [False, True]
    assert P[0].isnan().all() and P[1].isfinite().all()
    x = draw_test_states(make_env("cartpole", batch_size=[1], seed=0), 20, seed=3)
    out = costate_accuracy(lambda s: s, LinearActor(K), plant, x, gamma=GAMMA, batch_shape=(2,))
    assert out["slope"][0].isnan().all() and out["slope"][1].isfinite().all()
    # a diverged actor (non-finite gains) has none either, and its neighbours keep theirs
    K_nan = K.clone()
    K_nan[0, 0, 1] = float("nan")
    P, ok = closed_loop_costate(plant, K_nan, GAMMA)
    assert ok.tolist() == [False, True] and P[0].isnan().all() and P[1].isfinite().all()


def test_costate_accuracy_is_the_least_squares_slope_and_correlation():
    plant = make_plant("cartpole")
    K = lqr_gains(plant, [1e-6, 1e-2])
    P, _ = closed_loop_costate(plant, K, GAMMA)
    x = 0.05 * torch.randn(50, 4, dtype=F64, generator=torch.Generator().manual_seed(0))
    scale = torch.tensor([[0.3, 1.0, 2.0, 0.1], [1.0, 0.5, 0.25, 4.0]], dtype=F64)
    offset = torch.tensor([0.7, -0.2, 0.0, 3.0], dtype=F64)

    def critic(s):  # per run and component: scale * exact + offset (an intercept does not change the slope)
        return scale * 2.0 * (P @ s.unsqueeze(-1)).squeeze(-1) + offset

    out = costate_accuracy(critic, LinearActor(K), plant, x, gamma=GAMMA, batch_shape=(2,))
    torch.testing.assert_close(out["slope"], scale, rtol=1e-10, atol=0)
    torch.testing.assert_close(out["corr"], torch.ones(2, 4, dtype=F64), rtol=1e-10, atol=0)
    # against numpy's least squares and correlation, for a critic with noise
    noise = torch.randn(50, 2, 4, dtype=F64, generator=torch.Generator().manual_seed(1))
    noisy = lambda s: critic(s) + 0.01 * noise  # noqa: E731
    out = costate_accuracy(noisy, LinearActor(K), plant, x, gamma=GAMMA, batch_shape=(2,))
    true = 2.0 * torch.einsum("rij,sj->sri", P, x)
    for r in range(2):
        for j in range(4):
            t, lam = true[:, r, j].numpy(), noisy(x.unsqueeze(1).expand(50, 2, 4))[:, r, j].numpy()
            assert float(out["slope"][r, j]) == pytest.approx(np.polyfit(t, lam, 1)[0], rel=1e-9)
            assert float(out["corr"][r, j]) == pytest.approx(np.corrcoef(t, lam)[0, 1], rel=1e-9)
    assert (out["corr"] < 1.0).all()


@pytest.mark.parametrize("algo", ["kdhp", "dhp"])
def test_costate_accuracy_of_the_learners_critics(algo):
    # both critics and the batched actor go in as they are; a fresh critic (lambda = 0 for KDHP) has no slope
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", overrides=[f"algo={algo}", "progress=false"])
    env = build_env(cfg, [0, 1, 2])
    agent = build_agent(cfg, env, [0, 1, 2])
    x = draw_test_states(env, 20, seed=cfg.eval.seed)
    out = costate_accuracy(agent.critic, agent.actor, env.plant, x, gamma=GAMMA, batch_shape=(3,))
    assert out["slope"].shape == out["corr"].shape == (3, 4) and out["available"].shape == (3,)
    K = agent.actor.input_jacobian(torch.zeros(3, 4, dtype=F64))
    P, ok = closed_loop_costate(env.plant, K, GAMMA)
    assert torch.equal(ok, out["available"])


def test_bad_input_is_refused():
    plant = make_plant("cartpole")
    K = lqr_gains(plant, [1e-3])
    with pytest.raises(ValueError, match=r"K must have shape \(\*B, 1, 4\)"):
        closed_loop_costate(plant, K.mT, GAMMA)
    with pytest.raises(ValueError, match="gamma must be in"):
        closed_loop_costate(plant, K, 1.5)
    with pytest.raises(ValueError, match=r"states must have shape \(S, 4\)"):
        costate_accuracy(lambda s: s, LinearActor(K), plant, torch.zeros(5, 3, dtype=F64), gamma=GAMMA)
    with pytest.raises(ValueError, match="at least 2 states"):
        costate_accuracy(lambda s: s, LinearActor(K), plant, torch.zeros(1, 4, dtype=F64), gamma=GAMMA)
