"""Plant models learned online (``model=learned``): the RLS model against a direct weighted least-squares solve,
its Jacobians against the plant it identifies, run independence and masks, forgetting that cannot wind up, the
MLP model's fit, and both through the learner and the protocol."""
from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_module
from tensordict import TensorDict

from torchrl_kdhp import make_plant
from torchrl_kdhp.models import MLPModel, RLSModel

DT = torch.float64


def _data(T, R, seed=0, scale=0.1):
    g = torch.Generator().manual_seed(seed)
    return scale * torch.randn(T, R, 4, generator=g, dtype=DT), torch.randn(T, R, 1, generator=g, dtype=DT)


def _features(z, degree):
    """The monomials of ``z`` up to ``degree``, written out independently of the model (numpy, one row)."""
    q = len(z)
    return np.array([1.0] + [np.prod([z[i] for i in c]) for k in range(1, degree + 1)
                             for c in itertools.combinations_with_replacement(range(q), k)])  # fmt: skip


@pytest.mark.parametrize("degree,forgetting", [(1, 1.0), (2, 1.0), (2, 0.97), (3, 0.99)])
def test_rls_model_is_the_weighted_ridge_fit_of_the_transitions(degree, forgetting):
    # with forgetting mu, after N transitions W minimizes sum_k mu^(N-k) |dx_k - W^T phi_k|^2 + mu^N |W|^2 / p0:
    # the direct solve of its normal equations in numpy must give the same weights (measured: 1e-13 relative)
    plant, scale, p0 = make_plant("cartpole"), [0.2, 0.2, 0.1, 0.5, 10.0], 10.0
    model = RLSModel(plant, input_scale=scale, batch_shape=(2,), degree=degree, p0=p0, forgetting=forgetting)
    x, u = _data(80, 2)
    x_next = plant(x, u)
    model.update(x, u, x_next)
    for r in range(2):
        z = (torch.cat((x[:, r], u[:, r]), -1) / torch.tensor(scale, dtype=DT)).numpy()
        Phi = np.stack([_features(zk, degree) for zk in z])
        Y = (x_next[:, r] - x[:, r]).numpy()
        N = len(z)
        w = forgetting ** (N - 1 - np.arange(N))
        lhs = (Phi * w[:, None]).T @ Phi + forgetting**N / p0 * np.eye(Phi.shape[1])
        W = np.linalg.solve(lhs, (Phi * w[:, None]).T @ Y)
        np.testing.assert_allclose(model.W[r].numpy(), W, rtol=0, atol=1e-9 * np.abs(W).max())
        assert int(model.updates[r]) == N


def test_rls_model_identifies_a_linear_plant_and_its_jacobians_are_the_fits():
    # transitions of the pendulum's linearization x' = A x + B u: a linear model with a wide prior recovers
    # (A, B) (measured: 2e-9), and its autograd F, G are I + the fit's state and action blocks at every state
    plant = make_plant("cartpole")
    A, B = plant.linearize()
    model = RLSModel(plant, input_scale=[1.0] * 5, batch_shape=(3,), p0=1e8)
    x, u = _data(40, 3)
    model.update(x, u, x @ A.mT + u @ B.mT)
    F, G = model.jacobians(x[0], u[0])
    torch.testing.assert_close(F, A.expand(3, 4, 4), rtol=0, atol=1e-6)
    torch.testing.assert_close(G, B.expand(3, 4, 1), rtol=0, atol=1e-6)
    W = model.W  # (3, 6, 4): rows [1, x, u]
    torch.testing.assert_close(F, torch.eye(4, dtype=DT) + W[:, 1:5].mT, rtol=0, atol=1e-12)
    # the nonlinear plant from the paper's initial box: the degree-3 model's Jacobians at the origin are the
    # linearization's to 1e-3 (a linear model's to 2e-2: sin and cos leave their cubic terms in its fit)
    for degree, tol in ((1, 2e-2), (3, 1e-3)):
        m = RLSModel(plant, input_scale=[0.2, 0.2, 0.1, 0.5, 10.0], batch_shape=(1,), degree=degree, p0=1e6)
        x, u = _data(400, 1, seed=1, scale=0.2)
        m.update(x, 3 * u, plant(x, 3 * u))
        F, G = m.jacobians(torch.zeros(1, 4, dtype=DT), torch.zeros(1, 1, dtype=DT))
        assert float((F[0] - A).norm() / A.norm()) < tol and float((G[0] - B).norm() / B.norm()) < tol


@pytest.mark.parametrize("network", ["linear", "mlp"])
def test_each_run_learns_from_its_own_transitions_and_a_masked_run_not_at_all(network):
    plant = make_plant("cartpole")
    gens = [torch.Generator().manual_seed(s) for s in range(3)]

    def build(runs, generators):
        if network == "linear":
            return RLSModel(plant, input_scale=[0.2, 0.2, 0.1, 0.5, 10.0], batch_shape=(runs,), degree=2)
        return MLPModel(plant, input_scale=[0.2, 0.2, 0.1, 0.5, 10.0], batch_shape=(runs,), generator=generators)

    batched = build(3, gens)
    x, u = _data(30, 3)
    mask = torch.ones(30, 3, dtype=torch.bool)
    mask[:, 2] = False  # run 2 learns nothing
    before = [t.clone() for t in batched.state_dict().values()]
    batched.update(x, u, plant(x, u), mask)
    after = list(batched.state_dict().values())
    for b, a in zip(before, after):
        if b.ndim and b.shape[0] == 3:
            assert torch.equal(a[2], b[2])
    alone = build(1, [torch.Generator().manual_seed(1)])
    alone.update(x[:, 1:2], u[:, 1:2], plant(x[:, 1:2], u[:, 1:2]))
    z = torch.zeros(1, 4, dtype=DT), torch.zeros(1, 1, dtype=DT)
    for a, b in zip(batched.select_runs(torch.tensor([1])).jacobians(*z), alone.jacobians(*z)):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-14)  # batched BLAS may block differently: rounding only
    one = batched[0]
    assert one.batch_shape == () and one.jacobians(z[0][0], z[1][0])[1].shape == (4, 1)


@pytest.mark.parametrize("network", ["linear", "mlp"])
def test_a_model_narrowed_to_some_runs_learns_on_as_those_runs_of_the_whole_batch(network):
    # keep_runs_ (finished runs leaving the batch): the runs kept take their weights, RLS P or Adam moments
    # with them, so they learn on as in the whole batch; Adam's moments reset or taken from another run would
    # move the weights at O(lr) at once, far past the rounding of a narrower batch's BLAS blocking
    plant = make_plant("cartpole")
    scale = [0.2, 0.2, 0.1, 0.5, 10.0]

    def build():
        if network == "linear":
            return RLSModel(plant, input_scale=scale, batch_shape=(3,), degree=2)
        return MLPModel(plant, input_scale=scale, batch_shape=(3,), generator=[torch.Generator().manual_seed(s) for s in range(3)])

    whole, narrowed = build(), build()
    x, u = _data(40, 3)
    for model in (whole, narrowed):
        model.update(x[:20], u[:20], plant(x[:20], u[:20]))
    keep = torch.tensor([0, 2])
    narrowed.keep_runs_(keep)
    assert narrowed.batch_shape == (2,) and narrowed.updates.tolist() == [20, 20]
    whole.update(x[20:], u[20:], plant(x[20:], u[20:]))
    narrowed.update(x[20:, keep], u[20:, keep], plant(x[20:, keep], u[20:, keep]))
    expected = whole.select_runs(keep).state_dict()
    for name, t in narrowed.state_dict().items():
        if t.is_floating_point():
            torch.testing.assert_close(t, expected[name], rtol=0, atol=1e-12 * max(float(expected[name].abs().max()), 1.0))
        else:
            assert torch.equal(t, expected[name]), name


@pytest.mark.parametrize("network", ["linear", "mlp"])
def test_the_shared_buffers_are_not_taken_for_runs_when_the_runs_are_as_many_as_the_states(network):
    # the per-run tensors are told from the shared ones (cost, initial box, input scale) by name: with as many runs
    # as state components, the initial box's (n,) has the runs' shape, and was once taken for a run's tensor (the
    # divergence check then failed to flatten it, and narrowing the batch indexed it by runs)
    plant = make_plant("cartpole")
    R, scale = plant.state_dim, [0.2, 0.2, 0.1, 0.5, 10.0]
    if network == "linear":
        model = RLSModel(plant, input_scale=scale, batch_shape=(R,), degree=2)
    else:
        model = MLPModel(plant, input_scale=scale, batch_shape=(R,), generator=[torch.Generator().manual_seed(s) for s in range(R)])
    shared = {"Q", "R", "init_low", "init_high", "input_scale"}
    per_run = [name for name, _ in model._per_run_tensors()]
    assert per_run and not shared & set(per_run) and "updates" in per_run
    assert all(t.shape[0] == R and t.ndim >= 1 for t in model.learned_tensors())
    low, high = model.init_low.clone(), model.init_high.clone()
    model.keep_runs_(torch.tensor([1, 3]))
    assert model.batch_shape == (2,) and torch.equal(model.init_low, low) and torch.equal(model.init_high, high)


def test_bounded_forgetting_keeps_P_finite_and_bounded_without_excitation():
    # 6,000 transitions at one state and action (no excitation at all): with forgetting 0.95, P grows by 1/0.95
    # a step along the directions the data never visits (1e134 by the end); the constant-trace variant keeps it
    # finite, symmetric, positive definite and within its trace budget p0 * features
    plant = make_plant("cartpole")
    x = torch.full((6_000, 1, 4), 0.01, dtype=DT)
    u = torch.zeros(6_000, 1, 1, dtype=DT)
    for bounded in (False, True):
        m = RLSModel(plant, input_scale=[1.0] * 5, batch_shape=(1,), p0=10.0, forgetting=0.95, bounded_forgetting=bounded)
        m.update(x, u, plant(x, u))
        P = m.P[0]
        if not bounded:
            assert not bool(torch.isfinite(P).all()) or float(P.diagonal().max()) > 1e100
            continue
        assert bool(torch.isfinite(P).all()) and torch.equal(P, P.mT)
        assert float(torch.linalg.eigvalsh(P).min()) > 0
        assert float(P.diagonal().sum()) <= 10.0 * m.num_features * (1 + 1e-12)
        assert bool(torch.isfinite(m.W).all())


def test_mlp_model_fits_the_plant_from_its_transitions():
    # 3,000 Adam steps, one per transition from around the initial box: the one-step prediction error falls below
    # a fifth of the no-model error |x' - x| (measured: 12% and 10% of it for the two runs)
    plant = make_plant("cartpole")
    m = MLPModel(plant, input_scale=[0.2, 0.2, 0.1, 0.5, 10.0], batch_shape=(2,), generator=[torch.Generator().manual_seed(s) for s in (0, 1)])
    x, u = _data(3000, 2, seed=3)
    m.update(x, u, plant(x, u))
    xt, ut = _data(200, 2, seed=4)
    err = (m(xt, ut) - plant(xt, ut)).norm(dim=-1).mean(0)
    base = (xt - plant(xt, ut)).norm(dim=-1).mean(0)
    assert bool((err < 0.2 * base).all()), (err, base)


def test_bad_model_arguments_are_refused():
    plant = make_plant("cartpole")
    with pytest.raises(ValueError, match="input_scale"):
        RLSModel(plant, input_scale=[1.0] * 4)
    with pytest.raises(ValueError, match="degree"):
        RLSModel(plant, input_scale=[1.0] * 5, degree=4)
    with pytest.raises(ValueError, match="forgetting"):
        RLSModel(plant, input_scale=[1.0] * 5, forgetting=0.0)
    m = RLSModel(plant, input_scale=[1.0] * 5, batch_shape=(2,))
    with pytest.raises(ValueError, match=r"\(\*S, \*\(2,\), 4\)"):
        m.update(*_data(3, 3)[:2], torch.zeros(3, 3, 4, dtype=DT))


def test_the_learner_updates_the_model_before_the_critic_and_the_actor_learn_on_it():
    # the fused tensor path and the TensorDict path take the same steps with a learned model (the model once per
    # transition, then the critic and actor through its new F and G)
    from torchrl_kdhp.actors import MLPActor
    from torchrl_kdhp.critics import KernelCritic
    from torchrl_kdhp.kernels import make_kernel
    from torchrl_kdhp.objectives import KDHPLoss
    from torchrl_kdhp.training.protocol import OnlineLearner

    plant = make_plant("cartpole")

    def learner(fused):
        g = torch.Generator().manual_seed(0)
        actor = MLPActor(in_dim=4, out_dim=1, batch_shape=(2,), generator=g, action_bound=10.0)
        critic = KernelCritic(kernel=make_kernel({"name": "gaussian", "sigma": 1.8}, [0.2, 0.2, 0.1, 0.5]), in_dim=4, out_dim=4,
                              capacity=50, ald_threshold=1e-3, batch_shape=(2,))  # fmt: skip
        model = RLSModel(plant, input_scale=[0.2, 0.2, 0.1, 0.5, 10.0], batch_shape=(2,))
        loss = KDHPLoss(actor, critic, model, gamma=0.95)
        return OnlineLearner(loss, torch.optim.SGD(actor.parameters(), lr=1.0), fused=fused), model, actor

    a, b = learner(False), learner(True)
    x, u = _data(25, 2, seed=5)
    for t in range(25):
        x_next = plant(x[t], u[t])
        td = TensorDict(observation=x[t], action=u[t], next=TensorDict(observation=x_next, batch_size=[2]), batch_size=[2])
        a[0].learn(td)
        b[0].learn_tensors(x[t], u[t], x_next)
    assert int(a[1].updates[0]) == 25 and int(b[1].updates[0]) == 25
    torch.testing.assert_close(a[1].W, b[1].W, rtol=0, atol=0)
    for p, q in zip(a[2].parameters(), b[2].parameters()):
        torch.testing.assert_close(p, q, rtol=1e-9, atol=1e-12)
    assert a[0].model is a[1] and float(a[1].W.abs().max()) > 0
    assert set(a[0].diverged_parts()) == {"actor", "critic", "model"} and not any(m.any() for m in a[0].diverged_parts().values())
    a[1].P[1, 0, 0] = float("nan")  # the model's own tensors are watched too: W and P
    assert {k: m.tolist() for k, m in a[0].diverged_parts().items()} == {
        "actor": [False, False], "critic": [False, False], "model": [False, True]}


def _cfg(*overrides):
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        return compose(config_name="config", overrides=["runs=2", "max_trials=2", "env.max_steps=100", "eval.states=2",
                                                        "eval.balance_steps=300", "progress=false", *overrides])  # fmt: skip


@pytest.mark.parametrize("algo,network", [("kdhp", "linear"), ("dhp", "mlp")])
def test_model_learned_runs_the_protocol_and_records_the_models_error(tmp_path, algo, network):
    from torchrl_kdhp.experiment import run_experiment
    from torchrl_kdhp.training.checkpoints import checkpoint_groups

    cfg = _cfg(f"algo={algo}", "model=learned", f"model.network={network}")  # the default excitation, 0.2 m/s^2
    run_experiment(cfg, tmp_path)
    records = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert sorted(r["run"] for r in records) == [0, 1]
    for r in records:  # the model's linearization at the origin against the plant's, each relative
        assert r["model_error_F"] is not None and 0 <= r["model_error_F"] < 1
        assert r["model_error_G"] is not None and 0 <= r["model_error_G"]
    if network == "linear":  # a few hundred transitions identify the linear model's G to within 10%
        assert all(r["model_error_G"] < 0.1 for r in records)
    groups = checkpoint_groups(tmp_path / "checkpoints")  # one per batch of runs tested together
    assert sorted(run for _, runs, _, _ in groups for run in runs) == [0, 1]
    assert all("model" in json.loads((path / "manifest.json").read_text())["components"] for path, *_ in groups)
    assert "model" in (tmp_path / "summary.md").read_text()


def test_model_settings_are_checked_and_the_nominal_model_keeps_old_run_directories():
    from torchrl_kdhp.experiment import run_settings, validate

    with pytest.raises(ValueError, match="config key model='learned' is for the algorithms that learn through a plant model"):
        validate(_cfg("algo=adhdp", "model=learned"))
    with pytest.raises(ValueError, match="config key model.degree must be an integer in \\[1, 3\\], got 0"):
        validate(_cfg("model=learned", "model.degree=0"))
    with pytest.raises(ValueError, match="config key model.excitation_std"):
        validate(_cfg("model=learned", "model.excitation_std=-1"))
    # model=nominal (the default) adds no setting: run directories made before the model key existed still match
    assert not any(k.startswith("model") for k in run_settings(_cfg()))
    assert run_settings(_cfg("model=learned"))["model.name"] == "learned"


@pytest.mark.parametrize("fused", [False, True])
def test_actor_max_grad_norm_bounds_each_runs_step_and_leaves_smaller_ones_alone(fused):
    # two runs, one learner with the bound and one without, from the same weights on the same transitions: each
    # run's actor step is the unbounded one scaled to at most lr * max_grad_norm (the direction kept), and a run
    # whose gradient is within the bound takes the same step
    from torchrl_kdhp.actors import MLPActor
    from torchrl_kdhp.critics import KernelCritic
    from torchrl_kdhp.kernels import make_kernel
    from torchrl_kdhp.objectives import KDHPLoss
    from torchrl_kdhp.training.protocol import OnlineLearner

    plant = make_plant("cartpole")
    x, u = _data(1, 2, seed=7)
    x, u = x[0], u[0]

    def step(bound):
        actor = MLPActor(in_dim=4, out_dim=1, batch_shape=(2,), generator=torch.Generator().manual_seed(0), action_bound=10.0)
        critic = KernelCritic(kernel=make_kernel({"name": "gaussian", "sigma": 1.8}, [0.2, 0.2, 0.1, 0.5]), in_dim=4, out_dim=4,
                              capacity=10, ald_threshold=1e-3, batch_shape=(2,))  # fmt: skip
        critic.build_dictionary(torch.stack([x, -x], 1))  # two elements, then a weight so that the costate is not 0
        critic.alpha.data[:, :2] = torch.tensor([[1.0, -2.0, 3.0, 0.5]], dtype=DT) * torch.tensor([[[1.0]], [[50.0]]], dtype=DT)
        learner = OnlineLearner(KDHPLoss(actor, critic, plant), torch.optim.SGD(actor.parameters(), lr=0.1), fused=fused,
                                actor_max_grad_norm=bound)  # fmt: skip
        before = [p.detach().clone() for p in actor.parameters()]
        td = TensorDict(observation=x, action=u, next=TensorDict(observation=plant(x, u), batch_size=[2]), batch_size=[2])
        (learner.learn(td) if not fused else learner.learn_tensors(x, u, plant(x, u)))
        return torch.cat([(p.detach() - b).flatten(1) for p, b in zip(actor.parameters(), before)], 1)

    free = step(None)
    norms = free.norm(dim=1) / 0.1
    bound = float(norms.min() + norms.max()) / 2  # run 0 within it, run 1 above it
    assert float(norms[0]) < bound < float(norms[1])
    clipped = step(bound)
    torch.testing.assert_close(clipped[0], free[0], rtol=1e-12, atol=0)
    torch.testing.assert_close(clipped[1], free[1] * bound / float(norms[1]), rtol=1e-10, atol=0)
    with pytest.raises(ValueError, match="actor_max_grad_norm"):
        OnlineLearner(None, None, actor_max_grad_norm=0.0)


@pytest.mark.parametrize("fused", [False, True])
def test_actor_lr_warmup_steps_at_the_ramped_rate_and_leaves_other_groups_alone(fused):
    # a learner with actor_lr_warmup=4 against one without whose SGD rate is set by hand to lr min(1, (t + 1) / 4)
    # before each step t, from the same weights on the same transitions: the same actors, bitwise; a second group
    # in the optimizer (DHP's critic has one) keeps its rate
    from torchrl_kdhp.actors import MLPActor
    from torchrl_kdhp.critics import KernelCritic
    from torchrl_kdhp.kernels import make_kernel
    from torchrl_kdhp.objectives import KDHPLoss
    from torchrl_kdhp.training.protocol import OnlineLearner

    plant = make_plant("cartpole")
    xs, us = _data(6, 2, seed=11)

    def learner(warmup):
        actor = MLPActor(in_dim=4, out_dim=1, batch_shape=(2,), generator=torch.Generator().manual_seed(0), action_bound=10.0)
        critic = KernelCritic(kernel=make_kernel({"name": "gaussian", "sigma": 1.8}, [0.2, 0.2, 0.1, 0.5]), in_dim=4, out_dim=4,
                              capacity=10, ald_threshold=1e-3, batch_shape=(2,))  # fmt: skip
        other = torch.nn.Parameter(torch.zeros(3, dtype=DT))
        opt = torch.optim.SGD([{"params": actor.parameters(), "lr": 0.1}, {"params": [other], "lr": 0.03}])
        return OnlineLearner(KDHPLoss(actor, critic, plant), opt, fused=fused, actor_lr_warmup=warmup), actor

    (warm, warm_actor), (hand, hand_actor) = learner(4), learner(0)
    for t in range(6):
        x, u = xs[t], us[t]
        hand.optimizer.param_groups[0]["lr"] = 0.1 * min(1.0, (t + 1) / 4)
        assert warm.optimizer.param_groups[0]["lr"] == hand.optimizer.param_groups[0]["lr"]
        for lrn in (warm, hand):
            td = TensorDict(observation=x, action=u, next=TensorDict(observation=plant(x, u), batch_size=[2]), batch_size=[2])
            lrn.learn(td) if not fused else lrn.learn_tensors(x, u, plant(x, u))
        for p, q in zip(warm_actor.parameters(), hand_actor.parameters()):
            assert torch.equal(p, q), t
        assert warm.optimizer.param_groups[1]["lr"] == 0.03
    assert warm.optimizer.param_groups[0]["lr"] == 0.1  # the ramp has ended
    from torchrl_kdhp.training.export import export_learner_step

    with pytest.raises(ValueError, match="actor_lr_warmup=4"):
        export_learner_step(warm, "unused.pt2")  # its rate is not a constant of the exported step
    assert not torch.equal(xs[0], xs[1])  # the steps differ
    with pytest.raises(ValueError, match="actor_lr_warmup must be"):
        OnlineLearner(None, None, actor_lr_warmup=-1)
    with pytest.raises(ValueError, match="algo.actor.lr_warmup"):
        from torchrl_kdhp.experiment import validate

        validate(_cfg("algo.actor.lr_warmup=-3"))


def test_the_acting_noise_is_the_actors_exploration_when_set_else_the_learned_models_excitation():
    from torchrl_kdhp.actors import GaussianExploration
    from torchrl_kdhp.algorithms import build_agent
    from torchrl_kdhp.training.agents import build_env

    def noise(*overrides):
        cfg = _cfg(*overrides)
        agent = build_agent(cfg, build_env(cfg, [0, 1]), [0, 1])
        last = list(agent.policy.modules())[-1]
        return last.std if isinstance(last, GaussianExploration) else None

    assert noise() is None  # the nominal model: the actor alone, as the paper's protocol acts
    assert noise("model=learned") == 0.2  # the learned model's default excitation
    assert noise("model=learned", "model.excitation_std=0") is None
    assert noise("algo.actor.exploration_std=0.3") == 0.3 and noise("model=learned", "algo.actor.exploration_std=0.05") == 0.05
    assert noise("model=learned", "algo.actor.exploration_std=0") is None  # set, it wins, 0 included
