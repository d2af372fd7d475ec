"""optimal_cost: J_opt against the discounted Riccati solution, and properties of the nonlinear optimum."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_kdhp import make_env, make_plant
from torchrl_kdhp.control import LQRPolicy, discounted_cost, lqr_gain, optimal_cost, refine_optimal_control
from torchrl_kdhp.plants import PlantModel
from torchrl_kdhp.training.evaluate import test_states as draw_test_states

from script_loader import load_script

GAMMA = 0.95


class LinearPlant(PlantModel):
    """``x' = A x + B u`` with cost ``x^T Q x + u^T R u``: the discounted LQ problem has a closed form."""

    state_dim, action_dim, angle_indices, position_index, velocity_index = 4, 1, (2,), 0, 1

    def __init__(self, A: torch.Tensor, B: torch.Tensor, r: float) -> None:
        super().__init__(dt=0.02, state_cost=(0.25, 0.0, 0.25, 0.0), action_cost=(r,),
                         init_low=(-0.1,) * 4, init_high=(0.1,) * 4)  # fmt: skip
        self.register_buffer("A", A)
        self.register_buffer("B", B)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return x @ self.A.mT + u @ self.B.mT


def test_linear_quadratic_optimum_is_the_discounted_riccati_value():
    A, B = make_plant("cartpole").linearize()  # unstable: the pendulum's linearization
    plant = LinearPlant(A, B, r=0.01)
    x0 = plant.sample_initial_state((6,), generator=torch.Generator().manual_seed(3))
    gamma = 0.9  # a horizon of 132 steps reaches gamma^T < 1e-6
    K, P = lqr_gain(A.numpy(), B.numpy(), plant.Q.numpy(), plant.R.numpy(), gamma)
    value = torch.from_numpy(np.einsum("si,ij,sj->s", x0.numpy(), P, x0.numpy()))
    # start from a deliberately poor stabilizing feedback (undiscounted, cheap-control LQR), not from K
    warm = LQRPolicy(plant, R=1.0, action_bound=None).module
    opt = optimal_cost(plant, x0, gamma=gamma, action_bound=100.0, feedback=warm, max_iter=200)
    assert (opt.J_init > 1.01 * value).all()  # the warm start is not already optimal
    assert opt.actions.abs().max() < 50.0  # the bound is inactive: the unconstrained optimum applies
    torch.testing.assert_close(opt.J, value, rtol=1e-4, atol=0.0)
    # the optimal sequence is the optimal feedback u = -K x along its own trajectory
    u_star = -opt.states[:, :-1] @ torch.from_numpy(K).mT
    # (early on, where the actions weigh most; later ones move the cost little and are found less exactly)
    torch.testing.assert_close(opt.actions[:, :10], u_star[:, :10], rtol=1e-2, atol=1e-3 * u_star.abs().max().item())


def test_the_greedy_policy_of_the_lq_value_is_the_clipped_riccati_feedback():
    # scripts/greedy_costate.py's greedy policy zeroes dc/du + gamma lambda(x')^T G within the bound; on a linear
    # plant with the discounted Riccati value's costate 2 P x it must be the optimal feedback -K x, clipped (the
    # stage cost plus the value is a convex quadratic in u)
    script = load_script("greedy_costate")
    A, B = make_plant("cartpole").linearize()
    plant = LinearPlant(A, B, r=0.01)
    gamma = 0.9
    K, P = (torch.from_numpy(T) for T in lqr_gain(A.numpy(), B.numpy(), plant.Q.numpy(), plant.R.numpy(), gamma))
    x = 20 * plant.sample_initial_state((64,), generator=torch.Generator().manual_seed(5))
    unclipped = -x @ K.mT
    bound = float(unclipped.abs().median())  # about half the states saturate
    u = script.greedy(plant, lambda y: 2 * y @ P, bound, gamma, iters=60)(x)
    expected = unclipped.clamp(-bound, bound)
    assert 10 < int((unclipped.abs() > bound).sum()) < 54
    torch.testing.assert_close(u, expected, rtol=0, atol=1e-9 * bound)


def test_nonlinear_optimum_is_within_bounds_consistent_and_below_lqr():
    plant = make_plant("cartpole")
    x0 = plant.sample_initial_state((4,), generator=torch.Generator().manual_seed(7))
    lqr = LQRPolicy(plant, R=1e-6, action_bound=10.0)
    opt = optimal_cost(plant, x0, gamma=GAMMA, action_bound=10.0, feedback=lqr.module, horizon=100, max_iter=60)
    assert opt.actions.shape == (4, 100, 1) and opt.states.shape == (4, 101, 4)
    assert opt.actions.abs().max() <= 10.0 and (opt.actions.abs() == 10.0).any()  # on the bound where optimal
    J, states = discounted_cost(plant, x0, opt.actions, GAMMA)  # J is the cost of the returned sequence
    assert torch.equal(opt.J, J) and torch.equal(opt.states, states)
    assert (opt.J < opt.J_init).all()  # strictly better than the LQR policy it started from
    # a local minimum: small perturbations of the sequence within the bound do not lower the cost
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        du = 1e-3 * torch.randn(opt.actions.shape, generator=gen, dtype=opt.actions.dtype)
        J_perturbed, _ = discounted_cost(plant, x0, (opt.actions + du).clamp(-10.0, 10.0), GAMMA)
        assert (J_perturbed >= opt.J * (1 - 1e-6)).all()


def test_optimal_cost_bad_input():
    plant = make_plant("cartpole")
    policy = LQRPolicy(plant, R=1e-6).module
    x0 = torch.zeros(2, 4, dtype=torch.float64)
    with pytest.raises(ValueError, match="gamma must be in"):
        optimal_cost(plant, x0, gamma=1.0, action_bound=10.0, feedback=policy)
    with pytest.raises(ValueError, match="action_bound must be a number > 0"):
        optimal_cost(plant, x0, gamma=GAMMA, action_bound=0.0, feedback=policy)
    with pytest.raises(ValueError, match=r"x0 must have shape \(S, 4\)"):
        optimal_cost(plant, torch.zeros(2, 3, dtype=torch.float64), gamma=GAMMA, action_bound=10.0, feedback=policy)
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        optimal_cost(plant, x0, gamma=GAMMA, action_bound=10.0, feedback=policy, horizon=0)
    with pytest.raises(ValueError, match="max_iter must be >= 1"):
        optimal_cost(plant, x0, gamma=GAMMA, action_bound=10.0, feedback=policy, max_iter=0)
    with pytest.raises(ValueError, match=r"actions \(S, T, 1\)"):
        refine_optimal_control(plant, x0, torch.zeros(2, 5, 2, dtype=torch.float64), gamma=GAMMA, action_bound=10.0)


def _check_script():
    """scripts/check_optimal_cost.py, whose CasADi problem is the independent reference."""
    return load_script("check_optimal_cost")


def test_optimal_cost_is_ipopts_optimum_on_the_single_link():
    # the tables' problem (gamma 0.95, the horizon to gamma^T < 1e-6, bound 10) from three of their test
    # states: one where the optimal control saturates the bound for its first steps, two where it does not
    pytest.importorskip("casadi")
    plant = make_plant("cartpole")
    assert float(plant.R.abs().max()) == 0.0 and plant.Q.diagonal().tolist() == [0.25, 0.0, 0.25, 0.0]
    x0 = draw_test_states(make_env("cartpole", batch_size=[1]), 20, seed=20140101)[[0, 2, 3]]
    T = 270
    assert GAMMA**T < 1e-6 < GAMMA ** (T - 1)
    lqr = LQRPolicy(plant, R=1e-6, action_bound=10.0)
    opt = optimal_cost(plant, x0, gamma=GAMMA, action_bound=10.0, feedback=lqr.module, max_iter=80)
    assert opt.actions.shape == (3, T, 1) and (opt.actions[0].abs() == 10.0).any()  # the bound is active
    ipopt = _check_script().ipopt_optimum
    reference = torch.tensor([ipopt(plant, x.numpy(), GAMMA, 10.0, T) for x in x0], dtype=torch.float64)
    assert (opt.J_init > 1.02 * reference).any()  # LQR's warm start is measurably off the optimum
    torch.testing.assert_close(opt.J, reference, rtol=1e-3, atol=0.0)
