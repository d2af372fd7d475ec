"""ADHDPLoss: its Q critic's TD fixed point against the action value of a linear plant (from the discounted
Lyapunov solution), its actor's gradient against autograd through the critic, and the exploration noise's runs."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.linalg import solve_discrete_lyapunov
from tensordict import TensorDict
from torch import nn

from torchrl_kdhp.actors import GaussianExploration, MLPActor, exploring_policy
from torchrl_kdhp.critics import MLPCritic
from torchrl_kdhp.objectives import ADHDPLoss
from tests.test_hdp import LinearPlant, Quadratic


def _transitions(plant, n=64, seed=0):
    """Random states and random actions (the exploration ADHDP needs) of the linear plant, with their rewards."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 2, generator=g, dtype=torch.float64)
    u = torch.randn(n, 1, generator=g, dtype=torch.float64)
    nxt = TensorDict(observation=plant.step(x, u), reward=-plant.cost(x, u).unsqueeze(-1), batch_size=[n])
    return TensorDict(observation=x, action=u, next=nxt, batch_size=[n])


def _zero_actor():
    actor = MLPActor(in_dim=2, odd=True, action_bound=None)
    for p in actor.parameters():
        nn.init.zeros_(p)  # u(x) = 0: the closed loop is x' = A x
    return actor


def test_the_q_critics_td_fixed_point_is_the_action_value_of_the_policy():
    # with u(x) = 0, V(x) = x^T P x (P = Q + gamma A^T P A) and Q(x, u) = x^T Q x + gamma (A x + B u)^T P (A x + B u)
    # (no action cost): a quadratic critic of z = [x, u] represents it, and semi-gradient TD(0) on transitions
    # with random actions has it as its fixed point
    A, B = np.array([[0.9, 0.2], [-0.1, 0.8]]), np.array([[0.0], [0.1]])
    plant, gamma = LinearPlant(A, B), 0.9
    critic = Quadratic(3)
    loss = ADHDPLoss(_zero_actor(), critic, plant, gamma=gamma)
    td = _transitions(plant)
    opt = torch.optim.SGD(critic.parameters(), lr=0.5)
    for _ in range(500):  # measured: at rounding (1.4e-16 relative) by then
        opt.zero_grad()
        loss(td)["loss_critic"].backward()
        opt.step()
    P = solve_discrete_lyapunov(np.sqrt(gamma) * A.T, plant.Q.numpy())
    AB = np.hstack([A, B])
    H = gamma * AB.T @ P @ AB
    H[:2, :2] += plant.Q.numpy()
    np.testing.assert_allclose(critic.W.detach().numpy(), H, rtol=1e-8, atol=1e-10)


def test_the_actor_descends_dq_du_and_the_costate_is_dv_dx_through_the_actor():
    plant = LinearPlant(np.eye(2), [[0.0], [0.1]])
    g = torch.Generator().manual_seed(3)
    actor = MLPActor(in_dim=2, batch_shape=(3,), odd=True, action_bound=None, generator=g)
    critic = MLPCritic(in_dim=3, out_dim=1, batch_shape=(3,), generator=g)
    loss = ADHDPLoss(actor, critic, plant, gamma=0.9)
    x = torch.randn(3, 2, generator=g, dtype=torch.float64)
    u = torch.randn(3, 1, generator=g, dtype=torch.float64)
    nxt = TensorDict(observation=plant.step(x, u), reward=-plant.cost(x, u).unsqueeze(-1), batch_size=[3])
    loss(TensorDict(observation=x, action=u, next=nxt, batch_size=[3]))["loss_actor"].backward()
    mine = [p.grad.clone() for p in actor.parameters()]
    actor.zero_grad()
    critic.zero_grad()
    critic(torch.cat((x, actor(x)), -1)).sum().backward()  # d/dtheta Q(x, u_theta(x))
    for a, b in zip(mine, (p.grad for p in actor.parameters()), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-14)
    # the actor's loss alone moves no critic weight
    critic.zero_grad()
    loss(TensorDict(observation=x, action=u, next=nxt, batch_size=[3]))["loss_actor"].backward()
    assert all(p.grad is None for p in critic.parameters())
    # costate: dV/dx of V(x) = Q(x, u(x)), by central differences
    h, e = 1e-6, torch.eye(2, dtype=torch.float64)
    V = lambda s: critic(torch.cat((s, actor(s)), -1)).squeeze(-1)  # noqa: E731
    fd = torch.stack([(V(x + h * e[i]) - V(x - h * e[i])) / (2 * h) for i in range(2)], -1)
    torch.testing.assert_close(loss.costate(x), fd, rtol=1e-6, atol=1e-9)
    with pytest.raises(ValueError, match=r"critic of \[x, u\], in_dim=3, got in_dim=2"):
        ADHDPLoss(actor, MLPCritic(in_dim=2, out_dim=1, batch_shape=(3,)), plant)


def test_each_runs_exploration_noise_is_its_own():
    # run 0 draws the same noise whether it learns alone or beside another run; the bound holds
    gens = lambda seeds: [torch.Generator().manual_seed(s) for s in seeds]  # noqa: E731
    alone = GaussianExploration(0.5, 10.0, gens([7]), 1, block=4)
    batch = GaussianExploration(0.5, 10.0, gens([7, 8]), 1, block=4)
    for _ in range(10):  # across block boundaries
        a = alone(TensorDict(action=torch.zeros(1, 1, dtype=torch.float64), batch_size=[1]))["action"]
        b = batch(TensorDict(action=torch.zeros(2, 1, dtype=torch.float64), batch_size=[2]))["action"]
        assert torch.equal(a[0], b[0]) and a.abs().max() > 0
    big = GaussianExploration(100.0, 10.0, gens([1]), 1)(TensorDict(action=torch.zeros(1, 1, dtype=torch.float64), batch_size=[1]))
    assert big["action"].abs().max() <= 10.0
    actor = MLPActor(in_dim=2, batch_shape=(2,), odd=True)
    policy = exploring_policy(actor, 0.1, gens([1, 2]))
    td = policy(TensorDict(observation=torch.zeros(2, 2, dtype=torch.float64), batch_size=[2]))
    assert td["action"].shape == (2, 1) and td["action"].abs().max() > 0  # the odd actor gives 0 at 0: noise alone
    with pytest.raises(ValueError, match="exploration_std"):
        GaussianExploration(0.0, 10.0, gens([1]), 1)
