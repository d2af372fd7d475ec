"""The losses as TorchRL users use losses: rollout and collector batches, replay samples, keys, devices and dtypes."""
from __future__ import annotations

import copy

import pytest
import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_kdhp import make_env
from torchrl_kdhp.actors import MLPActor, make_actor_policy
from torchrl_kdhp.critics import KernelCritic, MLPCritic
from torchrl_kdhp.kernels import GaussianKernel
from torchrl_kdhp.objectives import DHPLoss, KDHPLoss

R, T = 3, 12
SCALE = [0.2, 0.2, 0.05, 0.25]


def actor(batch_shape=(R,)):
    gens = [torch.Generator().manual_seed(i) for i in range(batch_shape[0])] if batch_shape else torch.Generator().manual_seed(0)
    return MLPActor(in_dim=4, batch_shape=batch_shape, odd=True, input_scale=SCALE, action_bound=10.0, generator=gens)


def kdhp(batch_shape=(R,), **kwargs):
    critic = KernelCritic(kernel=GaussianKernel(sigma=1.8, scale=[0.2, 0.2, 0.1, 0.5]), in_dim=4, out_dim=4,
                          capacity=40, batch_shape=batch_shape, trace_decay=0.6)  # fmt: skip
    env = make_env("cartpole", batch_size=list(batch_shape), seed=0)
    return KDHPLoss(actor(batch_shape), critic, env.plant, **kwargs), env


def rollout(loss, env, steps=T):
    # TorchRL's layout: [R, T], a policy that explores around the actor's action (so the critic sees a spread)
    policy = make_actor_policy(loss.actor_network)
    gen = torch.Generator().manual_seed(1)

    def explore(td):
        td = policy(td)
        td["action"] = td["action"] + 2.0 * torch.randn(td["action"].shape, generator=gen, dtype=td["action"].dtype)
        return td

    with torch.no_grad():
        return env.rollout(steps, explore, break_when_any_done=False)


def close(a: torch.Tensor, b: torch.Tensor) -> bool:
    # the batched Jacobians may round in other last bits than one transition's: 1e-9 of the scale
    return bool(torch.allclose(a, b, rtol=1e-9, atol=1e-9 * float(b.abs().max().clamp_min(1.0))))


def test_a_rollout_in_torchrls_layout_is_learned_in_time_order_as_one_transition_at_a_time():
    loss, env = kdhp(runs_first=True)
    batch = rollout(loss, env)
    assert batch.batch_size == (R, T)
    ref = copy.deepcopy(loss)
    ref.runs_first = False
    metrics = loss.update_critic(batch)
    residuals = [ref.update_critic(batch[:, t])["td_residual"] for t in range(T)]
    assert torch.equal(loss.critic_network.size, ref.critic_network.size) and int(loss.critic_network.size.min()) > 1
    assert close(loss.critic_network.alpha, ref.critic_network.alpha)
    assert close(metrics["td_residual"], torch.stack(residuals).mean())
    # the actor's loss of the batch: per run, the mean over the rollout's steps
    per_step = torch.stack([ref(batch[:, t])["loss_actor"] for t in range(T)])
    assert close(loss(batch)["loss_actor"], per_step.mean())


def test_a_replay_sample_of_per_step_batches_is_learned_in_the_order_sampled():
    loss, env = kdhp()
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=8)
    buffer.extend(rollout(loss, env).transpose(0, 1).contiguous())  # stored [T, R]: a sample is [N, R]
    sample = buffer.sample()
    assert sample.batch_size == (8, R)
    ref = copy.deepcopy(loss)
    loss.update_critic(sample)
    for i in range(8):
        ref.update_critic(sample[i])
    assert close(loss.critic_network.alpha, ref.critic_network.alpha)
    loss(sample)["loss_actor"].backward()
    assert all(p.grad is not None and bool(torch.isfinite(p.grad).all()) for p in loss.actor_network.parameters())


def test_a_minibatch_for_a_single_learner_and_dhp_on_a_rollout():
    loss, env = kdhp(batch_shape=())
    batch = rollout(loss, env, steps=6)  # an unbatched env's rollout: [T]
    assert batch.batch_size == (6,)
    loss.update_critic(batch)
    assert int(loss.critic_network.size) >= 1
    env = make_env("cartpole", batch_size=[R], seed=0)
    dhp = DHPLoss(actor(), MLPCritic(in_dim=4, batch_shape=(R,), input_scale=[0.2, 0.2, 0.1, 0.5]), env.plant,
                  runs_first=True)  # fmt: skip
    batch = rollout(dhp, env)
    out = dhp(batch)
    per_step = [DHPLoss(dhp.actor_network, dhp.critic_network, env.plant)(batch[:, t]) for t in range(T)]
    for key in ("loss_actor", "loss_critic"):
        assert close(out[key], torch.stack([o[key] for o in per_step]).mean())


def test_the_wrong_layout_is_named():
    loss, env = kdhp()
    batch = rollout(loss, env)  # [R, T] but the loss expects (*S, R)
    with pytest.raises(ValueError, match=r"batch size \(\*S, \*B\) with B = the actor's batch_shape \(3,\), got \(3, 12\)"):
        loss.update_critic(batch)


def test_no_bootstrap_through_a_termination_when_asked():
    loss, env = kdhp(bootstrap_terminal=False)
    td = rollout(loss, env, steps=1)[:, 0]
    td["next", "terminated"] = torch.tensor([[True], [False], [False]])
    loss.update_critic(td)  # a first sample fills each dictionary
    critic = loss.critic_network
    with torch.no_grad():
        terms = loss.transition_terms(td, need_u=False)
        lam, lam_next = critic(td["observation"]), critic(td["next", "observation"])
    target = terms.grad_cost + loss.gamma * (lam_next.unsqueeze(-2) @ terms.D).squeeze(-2)
    target[0] = terms.grad_cost[0]  # run 0's next state is terminal: no cost-to-go
    residual = critic.td_update(td["observation"], td["next", "observation"], terms.grad_cost, terms.D, gamma=loss.gamma,
                                terminal=td["next", "terminated"].squeeze(-1))  # fmt: skip
    assert torch.allclose(residual, target - lam, rtol=1e-12, atol=1e-12)


def test_the_loss_references_the_plant_without_owning_it():
    loss, env = kdhp()
    assert not any("plant" in k for k in loss.state_dict())
    loss.to(torch.float32)
    assert loss.critic_network.alpha.dtype == torch.float32
    assert all(b.dtype == torch.float64 for b in env.plant.buffers()) and env.reset()["observation"].dtype == torch.float64
    loss.to("meta")
    assert env.reset()["observation"].device.type == "cpu"


def test_in_keys_and_value_estimator_as_torchrl_losses_have_them():
    loss, _ = kdhp()
    assert {"observation", "action", ("next", "observation"), ("next", "done")} <= set(loss.in_keys)
    loss.set_keys(observation="obs")
    assert "obs" in loss.in_keys and ("next", "obs") in loss.in_keys
    with pytest.raises(NotImplementedError, match="costate dV/dx by eq. \\(13\\)"):
        loss.make_value_estimator()


@pytest.mark.parametrize("algo", ["kdhp", "dhp", "lqr"])
def test_a_runs_policy_loads_from_its_run_directory_and_repeats_its_frozen_test(tmp_path, algo):
    from hydra import compose, initialize_config_module

    from torchrl_kdhp import load_agent, load_policy, run_experiment
    from torchrl_kdhp.training import FrozenTest, ResultsFile, build_env

    overrides = [f"algo={algo}", "progress=false", "runs=3", "seed=7", "max_trials=3", "env.max_steps=150",
                 "eval.balance_steps=300", "eval.states=3"]  # fmt: skip
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", overrides=overrides)
    run_experiment(cfg, tmp_path)
    records = {r["run"]: r for r in ResultsFile(tmp_path / "results.jsonl").read()}
    test = FrozenTest(cfg, build_env(cfg, [cfg.seed]))
    for run in (0, 2):
        actor, critic = load_agent(tmp_path, run)
        again = test.evaluate(actor, ())
        assert float(again["J"]) == pytest.approx(records[run]["J"], rel=1e-9)
        assert float(again["balanced"]) == records[run]["balanced"]
        if algo == "kdhp":
            assert int(critic.size) == records[run]["dict_size"] and critic.batch_shape == ()
    policy = load_policy(tmp_path, run=1)
    td = policy(make_env("cartpole", seed=0).reset())
    assert td["action"].shape == (1,)
    with pytest.raises(ValueError, match=r"run must be an integer in \[0, 2\], got 5"):
        load_agent(tmp_path, 5)


def test_a_collector_feeds_the_loss_its_batches_as_they_come():
    from torchrl.collectors import Collector

    loss, env = kdhp(runs_first=True)
    optim = torch.optim.SGD(loss.actor_network.parameters(), lr=30.0)
    collector = Collector(env, make_actor_policy(loss.actor_network), frames_per_batch=R * 10, total_frames=R * 30,
                          auto_register_policy_transforms=False)  # fmt: skip
    shapes = []
    for batch in collector:  # [R, 10]: the runs first, then time
        shapes.append(tuple(batch.batch_size))
        loss.update_critic(batch)
        optim.zero_grad()
        loss(batch)["loss_actor"].backward()
        optim.step()
    collector.shutdown()
    assert shapes == [(R, 10)] * 3
    assert (loss.critic_network.size >= 1).all() and loss.finite_runs().all()


def test_the_default_float64_policy_runs_under_torchrls_double_to_float():
    from torchrl.envs import DoubleToFloat, TransformedEnv
    from torchrl.envs.utils import check_env_specs

    loss, env = kdhp()
    env = TransformedEnv(env, DoubleToFloat())
    check_env_specs(env)
    policy = make_actor_policy(loss.actor_network)
    with torch.no_grad():
        batch = env.rollout(5, policy)
    assert batch["observation"].dtype == batch["action"].dtype == torch.float32
    # the same actions as the float64 actor on the float64 states, to float32's rounding
    with torch.no_grad():
        u = loss.actor_network(batch["observation"].double().transpose(0, 1)).transpose(0, 1)  # [R, T] -> [T, R]
    assert torch.allclose(batch["action"].double(), u, rtol=1e-6, atol=1e-6)
    assert KDHPLoss(policy, loss.critic_network, env.base_env.plant).actor_network is loss.actor_network


def test_a_damaged_checkpoint_is_refused_naming_the_file(tmp_path):
    from hydra import compose, initialize_config_module

    from torchrl_kdhp import load_agent, run_experiment

    overrides = ["progress=false", "runs=2", "max_trials=2", "env.max_steps=100", "eval.balance_steps=300", "eval.states=2"]
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        run_experiment(compose(config_name="config", overrides=overrides), tmp_path)
    load_agent(tmp_path, 1)
    (tensor,) = [p for p in sorted((tmp_path / "checkpoints").rglob("*.memmap")) if "actor" in str(p)][:1]
    tensor.write_bytes(tensor.read_bytes()[:10])  # a tensor cut short, as a full disk or a killed copy leaves it
    with pytest.raises(ValueError, match=r"actor/state/tensor_00000000.memmap is not the file that was saved"):
        load_agent(tmp_path, 1)


def test_a_trainable_kernel_critic_learns_by_gradient_and_still_in_closed_form():
    # V(x) with out_dim=1 on a fixed dictionary, fitted by Adam to a known quadratic value; the default
    # critic has no parameters at all (an optimizer over it fails loudly instead of never learning)
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(200, 2, generator=gen, dtype=torch.float64)
    target = (x**2).sum(-1, keepdim=True)
    assert list(KernelCritic(kernel=GaussianKernel(sigma=1.0), in_dim=2, out_dim=1, capacity=30).parameters()) == []
    critic = KernelCritic(kernel=GaussianKernel(sigma=1.0), in_dim=2, out_dim=1, capacity=30, ald_threshold=0.05,
                          trainable=True)  # fmt: skip
    critic.add_to_dictionary(x)
    assert [n for n, _ in critic.named_parameters()] == ["alpha"] and "alpha" in critic.state_dict()
    optim = torch.optim.Adam(critic.parameters(), lr=0.05)
    first = None
    for _ in range(300):
        loss = (critic(x) - target).pow(2).mean()
        first = float(loss) if first is None else first
        optim.zero_grad()
        loss.backward()
        optim.step()
    assert float(loss) < 0.05 * first
    before = critic.alpha.detach().clone()
    critic.rls_update(x[:5], target[:5])  # the closed-form step works on the parameter's data
    assert not torch.equal(critic.alpha.detach(), before)
