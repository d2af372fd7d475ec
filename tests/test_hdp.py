"""HDPLoss and GDHPLoss: their critics' TD fixed points against the discounted Lyapunov value of a linear plant,
GDHP's critic loss against the two errors written out by hand, and the actor's gradient against autograd through
the model and the critic."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.linalg import solve_discrete_lyapunov
from tensordict import TensorDict
from torch import nn

from torchrl_kdhp import make_env, make_plant
from torchrl_kdhp.actors import MLPActor
from torchrl_kdhp.critics import MLPCritic
from torchrl_kdhp.objectives import GDHPLoss, HDPLoss
from torchrl_kdhp.plants import PlantModel


class LinearPlant(PlantModel):
    """``x' = A x + B u`` with cost ``x^T Q x`` (a test plant)."""

    state_dim, action_dim, angle_indices, position_index, velocity_index = 2, 1, (0,), 1, 1

    def __init__(self, A, B):
        super().__init__(dt=0.02, state_cost=[1.0, 0.5], action_cost=[0.0], init_low=[-1.0, -1.0], init_high=[1.0, 1.0])
        self.register_buffer("A", torch.as_tensor(A, dtype=torch.float64))
        self.register_buffer("B", torch.as_tensor(B, dtype=torch.float64))

    def step(self, x, u):
        return x @ self.A.mT + u @ self.B.mT


class Quadratic(nn.Module):
    """``V(x) = x^T W x``, ``W`` symmetric."""

    def __init__(self, n):
        super().__init__()
        self.L = nn.Parameter(torch.zeros(n, n, dtype=torch.float64))

    @property
    def W(self):
        return (self.L + self.L.mT) / 2

    def forward(self, x):
        return ((x @ self.W) * x).sum(-1, keepdim=True)


def _linear_problem(n_samples=64):
    """The linear plant of the fixed-point tests, a zero actor (u = 0: the closed loop is x' = A x) and one
    batch of transitions from random states."""
    A = np.array([[0.9, 0.2], [-0.1, 0.8]])
    plant = LinearPlant(A, [[0.0], [0.1]])
    actor = MLPActor(in_dim=2, odd=True, action_bound=None)
    for p in actor.parameters():
        nn.init.zeros_(p)  # u(x) = net(x) - net(-x) = 0
    x = torch.randn(n_samples, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    u = torch.zeros(n_samples, 1, dtype=torch.float64)
    nxt = TensorDict(observation=plant.step(x, u), batch_size=[n_samples])
    return A, plant, actor, TensorDict(observation=x, action=u, next=nxt, batch_size=[n_samples])


def test_the_critics_td_fixed_point_is_the_discounted_lyapunov_value():
    # with the actor's output 0 the closed loop is x' = A x: V(x) = x^T P x, P = Q + gamma A^T P A; a quadratic
    # critic represents it exactly, so semi-gradient TD(0) on any states has P as its fixed point
    A, plant, actor, td = _linear_problem()
    gamma, critic = 0.9, Quadratic(2)
    loss = HDPLoss(actor, critic, plant, gamma=gamma)
    opt = torch.optim.SGD(critic.parameters(), lr=0.5)
    for _ in range(300):  # measured: at rounding (3e-16 relative) by then
        opt.zero_grad()
        loss(td)["loss_critic"].backward()
        opt.step()
    P = solve_discrete_lyapunov(np.sqrt(gamma) * A.T, plant.Q.numpy())  # P = gamma A^T P A + Q
    np.testing.assert_allclose(critic.W.detach().numpy(), P, rtol=1e-8)


@pytest.mark.parametrize("eta", [0.0, 0.5, 1.0])
def test_gdhps_critic_reaches_the_discounted_lyapunov_value_for_any_costate_weight(eta):
    # V = x^T P x satisfies both the value's TD equation and the costate's (dV/dx = 2 P x = 2 Q x + gamma A^T 2 P
    # A x): the fixed point of either error, and of any mix of them
    A, plant, actor, td = _linear_problem()
    gamma, critic = 0.9, Quadratic(2)
    loss = GDHPLoss(actor, critic, plant, gamma=gamma, costate_weight=eta)
    opt = torch.optim.SGD(critic.parameters(), lr=0.2)
    for _ in range(600):  # measured: below 1e-12 relative by then at each eta
        opt.zero_grad()
        loss(td)["loss_critic"].backward()
        opt.step()
    P = solve_discrete_lyapunov(np.sqrt(gamma) * A.T, plant.Q.numpy())
    np.testing.assert_allclose(critic.W.detach().numpy(), P, rtol=1e-8)


def test_gdhps_critic_loss_is_its_two_errors_written_out():
    # at a quadratic V(x) = x^T W x with W arbitrary: dV/dx = 2 W x by hand, the targets fixed
    _, plant, actor, td = _linear_problem(8)
    gamma, eta, critic = 0.9, 0.3, Quadratic(2)
    with torch.no_grad():
        critic.L.copy_(torch.tensor([[1.0, 0.4], [-0.2, 0.7]], dtype=torch.float64))
    out = GDHPLoss(actor, critic, plant, gamma=gamma, costate_weight=eta)(td)
    out["loss_critic"].backward()
    mine = critic.L.grad.clone()
    critic.L.grad = None
    x, x1, A, Q = td["observation"], td["next", "observation"], plant.A, plant.Q
    W = critic.W
    with torch.no_grad():
        v_target = (x @ Q * x).sum(-1) + gamma * ((x1 @ W) * x1).sum(-1)
        lam_target = 2 * x @ Q + gamma * (2 * x1 @ W) @ A  # dc/dx + gamma D^T lambda(x'), D = A, Q symmetric
    value = 0.5 * (v_target - ((x @ W) * x).sum(-1)).pow(2).mean()
    costate = 0.5 * (lam_target - 2 * x @ W).pow(2).sum(-1).mean()
    hand = (1 - eta) * value + eta * costate
    torch.testing.assert_close(out["loss_critic"], hand, rtol=1e-12, atol=0.0)
    hand.backward()
    torch.testing.assert_close(mine, critic.L.grad, rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="costate_weight"):
        GDHPLoss(actor, critic, plant, costate_weight=1.5)


def test_the_actors_gradient_is_the_one_step_cost_to_go_through_the_model():
    # for the action the actor takes (within the bound) and x' = f(x, u): d/dtheta [c(x, u) + gamma V(f(x, u))]
    env = make_env("cartpole", batch_size=[3], seed=0)
    g = torch.Generator().manual_seed(1)
    actor = MLPActor(in_dim=4, batch_shape=(3,), odd=True, input_scale=[0.2, 0.2, 0.05, 0.25], generator=g)
    critic = MLPCritic(in_dim=4, out_dim=1, batch_shape=(3,), generator=g)
    plant, gamma = make_plant("cartpole"), 0.95
    loss = HDPLoss(actor, critic, plant, gamma=gamma)
    x = env.reset()["observation"]
    with torch.no_grad():
        u = actor(x)
    assert u.abs().max() < 10.0
    td = TensorDict(observation=x, action=u, next=TensorDict(observation=plant.step(x, u), batch_size=[3]), batch_size=[3])
    loss(td)["loss_actor"].backward()
    mine = [p.grad.clone() for p in actor.parameters()]
    actor.zero_grad()
    u_theta = actor(x)
    (plant.cost(x, u_theta) + gamma * critic(plant.step(x, u_theta)).squeeze(-1)).sum().backward()
    for a, b in zip(mine, (p.grad for p in actor.parameters()), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-14)
    # the critic's costate is V's gradient (a central difference on one run's state)
    h, e = 1e-6, torch.eye(4, dtype=torch.float64)
    fd = torch.stack([(critic(x + h * e[i]) - critic(x - h * e[i])).squeeze(-1) / (2 * h) for i in range(4)], -1)
    torch.testing.assert_close(loss.costate(x), fd, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("algo", ["hdp", "gdhp", "adhdp", "khdp"])
def test_the_family_runs_the_protocol(tmp_path, algo):
    from hydra import compose, initialize_config_module

    from torchrl_kdhp.experiment import run_experiment, validate
    from torchrl_kdhp.training import ResultsFile

    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", overrides=[f"algo={algo}", "runs=2", "max_trials=2", "env.max_steps=100", "eval.states=2",
                                                       "eval.balance_steps=300", "progress=false"])  # fmt: skip
    run_experiment(cfg, tmp_path)
    records = ResultsFile(tmp_path / "results.jsonl").read()
    assert sorted(r["run"] for r in records) == [0, 1] and all(r["steps"] == sum(r["trial_lengths"]) for r in records)
    # the costate measures of a value critic are those of its gradient dV/dx (None: the closed loop of an actor
    # that has not learned yet has no discounted costate)
    assert all(r["costate_corr"] is None or len(r["costate_corr"]) == 4 for r in records)
    if algo == "khdp":
        assert all(r["dict_size"] >= 1 for r in records)
        assert cfg.kernel.name == "polynomial"  # khdp's own default kernel; the command line still picks another
        with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
            odd = compose(config_name="config", overrides=["algo=khdp", "algo.critic.odd=true"])
            assert compose(config_name="config", overrides=["algo=khdp", "kernel=gaussian"]).kernel.name == "gaussian"
            assert compose(config_name="config", overrides=["algo=kdhp"]).kernel.name == "gaussian"
        with pytest.raises(ValueError, match="config key algo.critic.odd must be false for khdp"):
            validate(odd)
        for key, value in (("target_horizon", 3), ("dictionary_sweep", 0.5)):  # no model expansion of V's target, nor a sweep
            with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
                value_critic = compose(config_name="config", overrides=["algo=khdp", f"+algo.critic.{key}={value}"])
                lstd = compose(config_name="config", overrides=["algo=kdhp", "algo.critic.td_mode=lstd", f"algo.critic.{key}={value}"])
            with pytest.raises(ValueError, match=f"{key} must be (1|0.0) for khdp"):
                validate(value_critic)
            with pytest.raises(ValueError, match=f"{key} = {value} needs algo.critic.td_mode=bootstrap"):
                validate(lstd)


def test_kernel_hdp_learns_the_discounted_lyapunov_value_in_closed_form():
    # kernel HDP's critic on the same linear plant: a degree-2 polynomial kernel spans x^T P x, so bootstrap
    # kernel RLS-TD (a wide prior; forgetting 0.8 lets each pass's targets, made by better weights, replace the
    # earlier ones) moves V to the TD fixed point, the discounted Lyapunov value. Measured: 3e-12 relative
    # after 30 passes (without forgetting the average over all earlier targets is still 80% off)
    from torchrl_kdhp.critics import KernelCritic
    from torchrl_kdhp.kernels import PolynomialKernel
    from torchrl_kdhp.objectives import KHDPLoss

    A = np.array([[0.9, 0.2], [-0.1, 0.8]])
    plant, gamma = LinearPlant(A, [[0.0], [0.1]]), 0.9
    actor = MLPActor(in_dim=2, odd=True, action_bound=None)
    for p in actor.parameters():
        nn.init.zeros_(p)
    critic = KernelCritic(kernel=PolynomialKernel(degree=2), in_dim=2, out_dim=1, capacity=20, ald_threshold=1e-3, p0=1e6,
                          forgetting=0.8)  # fmt: skip
    loss = KHDPLoss(actor, critic, plant, gamma=gamma)
    x = torch.randn(40, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    u = torch.zeros(40, 1, dtype=torch.float64)
    td = TensorDict(observation=x, action=u, next=TensorDict(observation=plant.step(x, u), batch_size=[40]), batch_size=[40])
    for _ in range(30):  # passes over the same transitions, each one RLS-TD step per transition in order
        loss.update_critic(td)
    assert int(critic.size) >= 6  # the kernel's features: 1, x1, x2, x1^2, x1 x2, x2^2
    P = solve_discrete_lyapunov(np.sqrt(gamma) * A.T, plant.Q.numpy())
    probe = torch.randn(10, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    exact = ((probe @ torch.as_tensor(P)) * probe).sum(-1)
    torch.testing.assert_close(critic(probe).squeeze(-1), exact, rtol=1e-8, atol=1e-12)
    torch.testing.assert_close(loss.costate(probe), 2 * probe @ torch.as_tensor(P), rtol=1e-8, atol=1e-12)
    with pytest.raises(ValueError, match=r"KHDPLoss needs a value critic, KernelCritic\(out_dim=1\), got out_dim=2"):
        KHDPLoss(actor, KernelCritic(kernel=PolynomialKernel(degree=2), in_dim=2, out_dim=2, capacity=5), plant)
