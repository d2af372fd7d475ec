"""DHPLoss and KDHPLoss against independent autograd computations of eqs. (13), (14) and (19)."""
from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_kdhp import make_plant
from torchrl_kdhp.actors import MLPActor
from torchrl_kdhp.critics import KernelCritic, MLPCritic
from torchrl_kdhp.kernels import GaussianKernel, LinearKernel
from torchrl_kdhp.objectives import DHPLoss, KDHPLoss
from torchrl_kdhp.plants import PlantModel

F64 = torch.float64
R = 5


class QuadraticCostate(nn.Module):
    """lambda(x) = dV/dx for V(x) = x^T P x: the exact costate of a known quadratic value."""

    def __init__(self, P: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("P", P)

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return ((x @ self.P) * x).sum(-1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return 2 * x @ self.P


class LinearPlantForSweep(PlantModel):
    """``x' = A x + B u`` with cost ``x^T Q x`` (Q = diag(0.25, 0, 0.25, 0)) and no action cost."""

    state_dim, action_dim, angle_indices, position_index, velocity_index = 4, 1, (2,), 0, 1

    def __init__(self, A: torch.Tensor, B: torch.Tensor) -> None:
        super().__init__(dt=0.02, state_cost=(0.25, 0.0, 0.25, 0.0), action_cost=(0.0,),
                         init_low=(-0.1,) * 4, init_high=(0.1,) * 4)  # fmt: skip
        self.register_buffer("A", A)
        self.register_buffer("B", B)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return x @ self.A.mT + u @ self.B.mT


def transition(plant, actor, seed=0):
    gen = torch.Generator().manual_seed(seed)
    x = 0.05 * torch.randn(R, plant.state_dim, generator=gen, dtype=F64)
    with torch.no_grad():
        u = actor(x)
    x_next = plant(x, u)
    return TensorDict({"observation": x, "action": u, "next": {"observation": x_next}}, batch_size=[R])


def make_actor(n, **kw):
    return MLPActor(in_dim=n, batch_shape=(R,), generator=torch.Generator().manual_seed(1), **kw)


@pytest.mark.parametrize("name", ["cartpole", "double_cartpole"])
def test_actor_gradient_is_eq19(name):
    plant = make_plant(name)
    n = plant.state_dim
    actor = make_actor(n, odd=True, input_scale=[0.2] * n)
    A = torch.randn(n, n, generator=torch.Generator().manual_seed(2), dtype=F64)
    critic = QuadraticCostate(A @ A.T + torch.eye(n, dtype=F64))
    loss = DHPLoss(actor, critic, plant, gamma=0.95)
    td = transition(plant, actor)
    grads = torch.autograd.grad(loss(td)["loss_actor"], list(actor.parameters()))
    # independent: d/dtheta of sum_r [c(x, u) + gamma V(f(x, u))] with u = u_theta(x)
    x = td["observation"]
    u = actor(x)
    J = plant.cost(x, u) + 0.95 * critic.value(plant(x, u))
    expected = torch.autograd.grad(J.sum(), list(actor.parameters()))
    for g, e in zip(grads, expected):
        torch.testing.assert_close(g, e, rtol=1e-9, atol=1e-12)


def test_total_derivative_and_cost_gradient_are_eq14():
    plant = make_plant("cartpole")
    actor = make_actor(4, odd=False)
    loss = DHPLoss(actor, MLPCritic(in_dim=4, batch_shape=(R,)), plant)
    td = transition(plant, actor, seed=3)
    terms = loss.transition_terms(td)
    x = td["observation"]
    for r in range(R):
        closed = lambda xr: plant(xr.unsqueeze(0).expand(R, 4), actor(xr.unsqueeze(0).expand(R, 4)))[r]
        D = torch.autograd.functional.jacobian(closed, x[r])
        torch.testing.assert_close(terms.D[r], D, rtol=1e-9, atol=1e-12)
        cost = lambda xr: plant.cost(xr.unsqueeze(0).expand(R, 4), actor(xr.unsqueeze(0).expand(R, 4)))[r]
        torch.testing.assert_close(terms.grad_cost[r], torch.autograd.functional.jacobian(cost, x[r]))


def test_dhp_critic_loss_targets_eq13():
    plant = make_plant("cartpole")
    actor, critic = make_actor(4), MLPCritic(in_dim=4, batch_shape=(R,), generator=torch.Generator().manual_seed(4))
    loss = DHPLoss(actor, critic, plant, gamma=0.9)
    td = transition(plant, actor, seed=5)
    out = loss(td)
    terms = loss.transition_terms(td)
    with torch.no_grad():
        target = terms.grad_cost + 0.9 * torch.einsum("ri,rij->rj", critic(td["next", "observation"]), terms.D)
        expected = 0.5 * (critic(td["observation"]) - target).pow(2).sum()
    torch.testing.assert_close(out["loss_critic"].detach(), expected)


def test_masked_runs_get_no_gradient_and_kdhp_leaves_their_critic():
    plant = make_plant("cartpole")
    actor = make_actor(4, odd=True)
    critic = KernelCritic(kernel=GaussianKernel(sigma=1.8), in_dim=4, out_dim=4, capacity=20, batch_shape=(R,))
    loss = KDHPLoss(actor, critic, plant)
    td = transition(plant, actor)
    mask = torch.tensor([True, False, True, False, True])
    td["learn_mask"] = mask
    before = {k: v.clone() for k, v in critic.state_dict().items() if isinstance(v, torch.Tensor)}
    loss.update_critic(td)
    after = critic.state_dict()
    for k, v in before.items():
        if v.shape[:1] == (R,):
            assert torch.equal(after[k][~mask], v[~mask]), k
    assert critic.size.tolist() == [1, 0, 1, 0, 1]
    loss(td)["loss_actor"].backward()
    for p in actor.parameters():
        assert (p.grad[~mask] == 0).all() and (p.grad[mask] != 0).any()


def test_actor_after_holds_each_runs_actor_until_its_dictionary_has_that_many_elements():
    plant = make_plant("cartpole")
    actor, free = make_actor(4, odd=True), make_actor(4, odd=True)
    make = lambda: KernelCritic(kernel=GaussianKernel(sigma=1.8), in_dim=4, out_dim=4, capacity=20, batch_shape=(R,))
    critic, free_critic = make(), make()
    gen = torch.Generator().manual_seed(4)
    critic.add_to_dictionary(0.3 * torch.randn(R, 4, generator=gen, dtype=F64), mask=torch.tensor([True, True, False, False, True]))
    free_critic.load_state_dict(critic.state_dict())
    loss = KDHPLoss(actor, critic, plant, actor_after=2)
    reference = KDHPLoss(free, free_critic, plant)  # the same runs, no hold
    td = transition(plant, actor, seed=8)
    for ls in (loss, reference):
        ls.update_critic(td)
        ls(td)["loss_actor"].backward()
    torch.testing.assert_close(critic.alpha, free_critic.alpha, rtol=0, atol=0)  # the critic learns either way
    ready = critic.size >= 2
    assert ready.tolist() == [True, True, False, False, True]
    for p, q in zip(actor.parameters(), free.parameters()):
        assert (p.grad[~ready] == 0).all() and (q.grad[~ready] != 0).any()
        torch.testing.assert_close(p.grad[ready], q.grad[ready], rtol=0, atol=0)
    with pytest.raises(ValueError, match="actor_after"):
        KDHPLoss(actor, critic, plant, actor_after=-1)


def plant_actor_critic(name):
    """A plant, an odd actor of scaled inputs and an empty kernel critic of ``R`` runs for it."""
    plant = make_plant(name)
    n = plant.state_dim
    critic = KernelCritic(kernel=GaussianKernel(sigma=1.5), in_dim=n, out_dim=n, capacity=20, batch_shape=(R,))
    return plant, make_actor(n, odd=True, input_scale=[0.5] * n), critic


@pytest.mark.parametrize("name", ["cartpole", "double_cartpole"])
def test_the_actor_step_on_the_dictionary_is_eq19_at_each_dictionary_state(name):
    # actor_on_dictionary = W: the actor's gradient is the transition's plus W times that of the mean over each run's
    # dictionary states x_i of c(x_i, u(x_i)) + gamma lambda(x_i')^T x_i', x_i' = f(x_i, u(x_i)), lambda held fixed
    # (eq. 19 at x_i), written out here state by state with autograd; the fused step gives the same gradient, and a
    # run masked out none
    plant, actor, critic = plant_actor_critic(name)
    n, W, gamma = plant.state_dim, 0.7, 0.95
    gen = torch.Generator().manual_seed(6)
    for j in range(6):  # dictionaries of 3 to 6 elements, a weight vector of each run's own
        critic.add_to_dictionary(0.3 * torch.randn(R, n, generator=gen, dtype=F64), mask=torch.arange(R) < 2 + j)
    critic.alpha.data[..., : int(critic.count.max()), :] = torch.randn(R, int(critic.count.max()), n, generator=gen, dtype=F64)
    critic.alpha.data *= critic._fill.unsqueeze(-1)
    loss = KDHPLoss(actor, critic, plant, gamma=gamma, actor_on_dictionary=W, grow_dictionary=False)
    plain = KDHPLoss(actor, critic, plant, gamma=gamma, grow_dictionary=False)
    td = transition(plant, actor, seed=9)
    td["learn_mask"] = torch.tensor([True, True, True, False, True])
    loss.set_keys(mask="learn_mask")
    plain.set_keys(mask="learn_mask")
    params = list(actor.parameters())
    grads = torch.autograd.grad(loss(td)["loss_actor"], params)
    base = torch.autograd.grad(plain(td)["loss_actor"], params)
    J = 0.0
    for i in range(int(critic.count.max())):
        x = critic.points[:, i, :]
        u = actor(x)
        x_next = plant(x, u)
        per_run = plant.cost(x, u) + gamma * (critic(x_next).detach() * x_next).sum(-1)
        J = J + (per_run * critic._fill[:, i] / critic.count * td["learn_mask"]).sum()
    extra = torch.autograd.grad(J, params)
    for g, b, e in zip(grads, base, extra):
        torch.testing.assert_close(g, b + W * e, rtol=1e-10, atol=1e-13)
        assert (g[3] == 0).all() and (e.flatten(1).abs().sum(-1) > 0)[[0, 1, 2, 4]].all()
    # the fused step (the critic's TD step, then the actor's gradient) against update_critic, then forward
    two_calls, fused = copy.deepcopy(loss), copy.deepcopy(loss)
    two_calls.update_critic(td)
    want = torch.autograd.grad(two_calls(td)["loss_actor"], list(two_calls.actor_network.parameters()))
    got, _ = fused.fused_step(td["observation"], td["action"], td["next", "observation"], td["learn_mask"],
                              fused.fused_width(), two_calls.trajectory_done(td))
    for (key, g), e in zip(got.items(), want, strict=True):
        torch.testing.assert_close(g, e, rtol=1e-10, atol=1e-13, msg=key)
    with pytest.raises(ValueError, match="actor_on_dictionary"):
        KDHPLoss(actor, critic, plant, actor_on_dictionary=-1.0)


@pytest.mark.parametrize("name", ["cartpole", "double_cartpole"])
def test_the_expanded_target_is_the_gradient_of_the_model_rollout(name):
    # target_horizon = H: the costate the critic's target bootstraps on at x_1 = x_{t+1} is the gradient in x_1 of
    # sum_{k<H-1} gamma^k c(x_k, u(x_k)) + gamma^(H-1) lambda(x_H)^T x_H along the model's trajectory under the actor
    # (lambda(x_H) held fixed), here by autograd through the rollout itself; H = 1 is lambda(x_{t+1})
    plant, actor, critic = plant_actor_critic(name)
    n, H, gamma = plant.state_dim, 6, 0.9
    gen = torch.Generator().manual_seed(3)
    critic.build_dictionary(0.3 * torch.randn(R, 30, n, generator=gen, dtype=F64))
    critic.alpha.data = torch.randn(critic.alpha.shape, generator=gen, dtype=F64) * critic._fill.unsqueeze(-1)
    loss = KDHPLoss(actor, critic, plant, gamma=gamma, target_horizon=H)
    x1 = 0.1 * torch.randn(R, n, generator=gen, dtype=F64)
    assert (actor(x1).abs() < actor.action_bound).all()  # within the bound, where every actor derivative agrees
    x = x1.clone().requires_grad_(True)
    xs, S = x, 0.0
    for k in range(H - 1):
        u = actor(xs)
        S = S + gamma**k * plant.cost(xs, u).sum()
        xs = plant.step(xs, u)
    S = S + gamma ** (H - 1) * (critic(xs).detach() * xs).sum()
    want = torch.autograd.grad(S, x)[0]
    torch.testing.assert_close(loss.target_costate(x1, critic.width()), want, rtol=1e-12, atol=1e-13)
    one = KDHPLoss(actor, critic, plant, gamma=gamma)
    torch.testing.assert_close(one.target_costate(x1, critic.width()), critic(x1), rtol=0, atol=0)
    # the critic's step towards it: its TD residual is the expanded target's, in the two calls and the fused step
    td = transition(plant, actor, seed=4)
    terms = loss.transition_terms(td)
    grown = copy.deepcopy(loss)
    grown.grow_dictionary = False
    target = terms.grad_cost + gamma * (loss.target_costate(td["next", "observation"], critic.width()).unsqueeze(-2)
                                        @ terms.D).squeeze(-2)
    residual = target - critic(td["observation"])
    torch.testing.assert_close(grown.update_critic(td)["td_residual"], residual.norm(dim=-1).mean(), rtol=1e-12, atol=0)
    two_calls, fused = copy.deepcopy(loss), copy.deepcopy(loss)
    two_calls.update_critic(td)
    fused.fused_step(td["observation"], td["action"], td["next", "observation"], torch.ones(R, dtype=torch.bool),
                     fused.fused_width(), two_calls.trajectory_done(td))
    torch.testing.assert_close(fused.critic_network.alpha, two_calls.critic_network.alpha, rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="target_horizon must be"):
        KDHPLoss(actor, critic, plant, target_horizon=0)
    lstd = KernelCritic(kernel=GaussianKernel(sigma=1.5), in_dim=n, out_dim=n, capacity=20, batch_shape=(R,), td_mode="lstd")
    with pytest.raises(ValueError, match="td_mode='bootstrap'"):
        KDHPLoss(actor, lstd, plant, target_horizon=2)


@pytest.mark.parametrize("name", ["cartpole", "double_cartpole"])
def test_the_dictionary_sweep_is_a_step_towards_the_one_step_target_at_each_dictionary_state(name):
    # dictionary_sweep = r: after the RLS-TD step each learning run's alpha_i moves by r / d (T_i - lambda(x_i)) at its
    # d filled slots, T_i the gradient in x of c(x, u(x)) + gamma lambda(x_i')^T f(x, u(x)) at x_i (lambda(x_i') held
    # fixed, x_i' = f(x_i, u(x_i))), written out here with autograd; unfilled slots and masked runs stay as they were
    # (bitwise), and the fused step agrees with the two calls
    plant, actor, critic = plant_actor_critic(name)
    n, rate, gamma = plant.state_dim, 0.4, 0.9
    gen = torch.Generator().manual_seed(12)
    for j in range(6):  # dictionaries of 3 to 6 elements
        critic.add_to_dictionary(0.3 * torch.randn(R, n, generator=gen, dtype=F64), mask=torch.arange(R) < 2 + j)
    w = int(critic.count.max())
    critic.alpha.data[..., :w, :] = torch.randn(R, w, n, generator=gen, dtype=F64)
    critic.alpha.data *= critic._fill.unsqueeze(-1)
    loss = KDHPLoss(actor, critic, plant, gamma=gamma, dictionary_sweep=rate, grow_dictionary=False)
    X = critic.points[:, :w, :].movedim(1, 0)  # the states as samples, (w, R, n)
    assert (actor(X).abs() < actor.action_bound).all()  # within the bound, where every actor derivative agrees
    x = X.clone().requires_grad_(True)
    u = actor(x)
    x_next = plant.step(x, u)
    S = (plant.cost(x, u) + gamma * (critic(x_next).detach() * x_next).sum(-1)).sum()
    target = torch.autograd.grad(S, x)[0].movedim(0, 1)  # (R, w, n)
    lam = critic(X).movedim(0, 1)
    mask = torch.tensor([True, False, True, True, True])
    fill = critic._fill[:, :w].unsqueeze(-1)
    want = critic.alpha[:, :w].clone() + (rate / critic.count.to(F64)).view(R, 1, 1) * (target - lam) * fill * mask.view(R, 1, 1)
    swept = copy.deepcopy(loss)
    residual = swept.sweep_dictionary(w, mask)
    torch.testing.assert_close(residual.movedim(0, 1), (target - lam) * fill, rtol=1e-12, atol=1e-13)
    torch.testing.assert_close(swept.critic_network.alpha[:, :w], want, rtol=1e-12, atol=1e-13)
    assert torch.equal(swept.critic_network.alpha[1], critic.alpha[1]) and (swept.critic_network.alpha[:, w:] == 0).all()
    assert (swept.critic_network.alpha[:, :w] != critic.alpha[:, :w]).any(-1).sum(-1).tolist() == [
        int(c) if m else 0 for c, m in zip(critic.count, mask)]
    # in the learning step: after the TD step, in the two calls as in the fused step
    td = transition(plant, actor, seed=5)
    td["learn_mask"] = mask
    two_calls, fused, by_hand = copy.deepcopy(loss), copy.deepcopy(loss), copy.deepcopy(loss)
    two_calls.set_keys(mask="learn_mask")
    terms = by_hand.transition_terms(td)  # the TD step, then the sweep
    by_hand.critic_network.td_update(td["observation"], td["next", "observation"], terms.grad_cost, terms.D, gamma=gamma,
                                     mask=mask)  # fmt: skip
    by_hand.sweep_dictionary(by_hand.critic_network.width(), mask)
    two_calls.update_critic(td)
    torch.testing.assert_close(two_calls.critic_network.alpha, by_hand.critic_network.alpha, rtol=0, atol=0)
    fused.fused_step(td["observation"], td["action"], td["next", "observation"], mask, fused.fused_width(),
                     two_calls.trajectory_done(td))
    torch.testing.assert_close(fused.critic_network.alpha, two_calls.critic_network.alpha, rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="dictionary_sweep must be"):
        KDHPLoss(actor, critic, plant, dictionary_sweep=-0.1)
    lstd = KernelCritic(kernel=GaussianKernel(sigma=1.5), in_dim=n, out_dim=n, capacity=20, batch_shape=(R,), td_mode="lstd")
    with pytest.raises(ValueError, match="td_mode='bootstrap'"):
        KDHPLoss(actor, lstd, plant, dictionary_sweep=0.5)


def test_repeated_sweeps_reach_the_exact_costate_of_a_linear_closed_loop():
    # on x' = A x (a stable linear plant, an actor whose output weights are 0: u = 0) with cost x^T Q x, the costate
    # is 2 P x, P = Q + gamma A^T P A (scipy's discrete Lyapunov solver); a linear kernel critic over 6 states
    # spanning R^4 represents it exactly, and sweeps alone (no TD step) converge to it at every state
    from scipy.linalg import solve_discrete_lyapunov

    gamma, n = 0.95, 4
    gen = torch.Generator().manual_seed(2)
    M = torch.randn(n, n, generator=gen, dtype=F64)
    A = 0.9 * M / torch.linalg.eigvals(M).abs().max()  # spectral radius 0.9
    plant = LinearPlantForSweep(A, torch.randn(n, 1, generator=gen, dtype=F64))
    actor = MLPActor(in_dim=n, batch_shape=(2,), generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        actor.net.W2.zero_()
        actor.net.b2.zero_()
    critic = KernelCritic(kernel=LinearKernel(), in_dim=n, out_dim=n, capacity=10, batch_shape=(2,), ald_threshold=1e-3)
    points = 0.5 * (torch.eye(n, dtype=F64) + 0.2 * torch.randn(2, n, n, generator=gen, dtype=F64))
    for j in range(n):
        critic.add_to_dictionary(points[:, j])
    for _ in range(2):  # in their span: not added
        critic.add_to_dictionary(torch.randn(2, n, generator=gen, dtype=F64))
    assert critic.count.tolist() == [4, 4]  # a linear kernel's dictionary spans R^4 at 4 elements: ALD keeps no more
    loss = KDHPLoss(actor, critic, plant, gamma=gamma, dictionary_sweep=1.0, grow_dictionary=False)
    for _ in range(3000):
        loss.sweep_dictionary(critic.width(), torch.ones(2, dtype=torch.bool))
    Q = plant.Q.numpy()
    P = torch.from_numpy(solve_discrete_lyapunov(gamma**0.5 * A.numpy().T, Q))
    x = torch.randn(7, 2, n, generator=gen, dtype=F64)
    torch.testing.assert_close(critic(x), 2 * x @ P, rtol=1e-9, atol=1e-12)


def test_kdhp_critic_step_is_the_kernel_td_update():
    plant = make_plant("cartpole")
    actor = make_actor(4, odd=True)
    make = lambda: KernelCritic(kernel=GaussianKernel(sigma=1.8), in_dim=4, out_dim=4, capacity=20, batch_shape=(R,))
    critic, reference = make(), make()
    loss = KDHPLoss(actor, critic, plant, gamma=0.95)
    td = transition(plant, actor, seed=6)
    loss.update_critic(td)
    terms = loss.transition_terms(td)
    reference.add_to_dictionary(td["observation"])
    reference.td_update(td["observation"], td["next", "observation"], terms.grad_cost, terms.D, gamma=0.95)
    torch.testing.assert_close(critic.alpha, reference.alpha, rtol=0, atol=0)


def test_bad_loss_arguments():
    plant = make_plant("cartpole")
    critic = MLPCritic(in_dim=4, batch_shape=(R,))
    with pytest.raises(ValueError, match="gamma must be in"):
        DHPLoss(make_actor(4), critic, plant, gamma=0.0)
    with pytest.raises(ValueError, match="actor must map 6 states"):
        DHPLoss(make_actor(4), critic, make_plant("double_cartpole"))
    with pytest.raises(TypeError, match="critic_network must be a KernelCritic"):
        KDHPLoss(make_actor(4), critic, plant)
    with pytest.raises(TypeError, match="actor_network must be an MLPActor"):
        DHPLoss(critic, critic, plant)


def test_a_missing_input_key_is_named():
    plant = make_plant("cartpole")
    actor = make_actor(4)
    kernel_critic = KernelCritic(kernel=GaussianKernel(sigma=1.8), in_dim=4, out_dim=4, capacity=10, batch_shape=(R,))
    losses = (DHPLoss(actor, MLPCritic(in_dim=4, batch_shape=(R,)), plant), KDHPLoss(actor, kernel_critic, plant))
    td = transition(plant, actor)
    for loss in losses:
        for key in ("action", ("next", "observation"), "observation"):
            partial = td.exclude(key)
            call = loss.update_critic if isinstance(loss, KDHPLoss) and key != "action" else loss
            with pytest.raises(KeyError) as err:
                call(partial)
            assert err.value.args[0].startswith(f"{type(loss).__name__} needs the key {key!r} in its input tensordict")
    # a remapped key is read under its new name
    loss = losses[0]
    loss.set_keys(action="u")
    renamed = td.rename_key_("action", "u")
    assert torch.isfinite(loss(renamed)["loss_actor"]).all()


def test_a_transition_written_in_place_gets_fresh_model_derivatives_and_forward_needs_no_critic_step():
    # the loss caches F, G, dc/dx, dc/du per transition; a state written in place is another transition
    plant = make_plant("cartpole")
    actor = MLPActor(in_dim=4, batch_shape=(R,), dtype=F64, odd=True)
    critic = KernelCritic(kernel=GaussianKernel(sigma=1.8), in_dim=4, out_dim=4, capacity=20, batch_shape=(R,), dtype=F64)
    loss = KDHPLoss(actor, critic, plant)
    td = transition(plant, actor)
    loss.update_critic(td)
    td["observation"].mul_(5)
    F, G, dcdx, dcdu = loss.model_derivatives(td["observation"], td["action"])
    F_ref, G_ref, dcdx_ref, dcdu_ref = plant.derivatives(td["observation"], td["action"])
    for a, b in ((F, F_ref), (G, G_ref), (dcdx, dcdx_ref), (dcdu, dcdu_ref)):
        assert torch.equal(a, b)
    # the actor's loss after a critic step on the transition (u(x_t) cached) is a fresh loss's, which has no cache
    loss.update_critic(td)
    assert torch.equal(loss(td)["loss_actor"], KDHPLoss(actor, critic, plant)(td)["loss_actor"])
