"""The kernel critic as a value network: minibatch (block) updates, KernelValueLoss's TD fixed point, and the
critic inside TorchRL's own PPO on gymnasium's Pendulum-v1 (scripts/pendulum_ppo.py)."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives.utils import ValueEstimators

from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.kernels import GaussianKernel
from torchrl_kdhp.objectives import KernelValueLoss

from script_loader import load_script


def critic(B=(3,), capacity=60, **kw):
    return KernelCritic(kernel=GaussianKernel(sigma=0.8), in_dim=3, out_dim=2, capacity=capacity, batch_shape=B, **kw)


def data(N=300, B=(3,), seed=0):
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(N, *B, 3, generator=gen, dtype=torch.float64)
    y = torch.stack((x[..., 0] * x[..., 1], torch.sin(2 * x[..., 2])), -1)
    return x, y, torch.rand(N, *B, generator=gen) > 0.3


def test_a_batch_of_samples_grows_the_dictionary_as_one_sample_after_the_other():
    # a sample that fails the ALD test against the dictionary fails it against any larger one, so the batched
    # test only re-tests the others: the same points in the same slots, the same inverse
    x, _, mask = data(600)
    batched, one_by_one = critic(capacity=500), critic(capacity=500)
    added = batched.add_to_dictionary(x, mask=mask)
    expected = torch.stack([one_by_one.add_to_dictionary(x[i], mask=mask[i]) for i in range(len(x))])
    assert torch.equal(added, expected) and torch.equal(batched.count, one_by_one.count)
    assert 50 < int(batched.count.min()) and int(batched.count.max()) < 500  # both regimes: added and rejected
    assert torch.equal(batched.points, one_by_one.points)
    assert torch.allclose(batched.Kinv, one_by_one.Kinv, rtol=1e-12, atol=1e-12)


def test_a_block_rls_step_is_the_regularized_least_squares_fit_and_the_sequential_result():
    x, y, mask = data()
    block, seq = critic(), critic()
    for c in (block, seq):
        c.add_to_dictionary(x[:100])
    block.rls_update(x, y, mask, block=True)
    seq.rls_update(x, y, mask)
    assert torch.allclose(block.alpha, seq.alpha, rtol=0, atol=1e-10 * float(seq.alpha.abs().max()))
    assert torch.allclose(block.P, seq.P, rtol=0, atol=1e-12)
    for b in range(3):  # the direct solve: alpha = (Phi^T Phi + I / p0)^-1 Phi^T y over the masked samples
        one = block[b]
        phi = one.features(x[mask[:, b], b])[:, : int(one.size)]
        A = phi.T @ phi + torch.eye(phi.shape[1], dtype=phi.dtype) / one.p0
        direct = torch.linalg.solve(A, phi.T @ y[mask[:, b], b])
        assert torch.allclose(one.alpha[: int(one.size)], direct, rtol=1e-8, atol=1e-8)


def test_a_one_sample_block_with_forgetting_is_one_rls_step():
    x, y, _ = data(20)
    block, seq = critic(forgetting=0.9), critic(forgetting=0.9)
    for c in (block, seq):
        c.add_to_dictionary(x)
    for t in range(20):
        block.rls_update(x[t : t + 1], y[t : t + 1], block=True)
        seq.rls_update(x[t], y[t])
    assert torch.allclose(block.alpha, seq.alpha, rtol=1e-9, atol=1e-12) and torch.allclose(block.P, seq.P, rtol=1e-9, atol=1e-12)


def test_a_block_td_step_regresses_on_targets_from_the_weights_before_it():
    x, y, _ = data(50)
    x_next = 0.9 * x
    D = 0.5 * torch.eye(2, dtype=torch.float64).expand(50, 3, 2, 2)
    a, b = critic(), critic()
    for c in (a, b):
        c.add_to_dictionary(x)
        c.rls_update(x, y)  # weights that are not zero, so the bootstrap term matters
    terminal = torch.zeros(50, 3, dtype=torch.bool)
    terminal[::7] = True
    target = y + 0.9 * torch.where(terminal.unsqueeze(-1), 0.0, (b(x_next).unsqueeze(-2) @ D).squeeze(-2))
    a.td_update(x, x_next, y, D, gamma=0.9, terminal=terminal, block=True)
    b.rls_update(x, target, block=True)
    assert torch.equal(a.alpha, b.alpha)  # the same operations on the same tensors: the same bits
    with pytest.raises(ValueError, match="td_mode = 'bootstrap', got 'lstd'"):
        critic(td_mode="lstd").rls_update(x, y, block=True)


def chain(T=600, terminal_state=None):
    """A deterministic cycle over 5 states (0 -> 1 -> ... -> 4 -> 0), reward r(s) = s - 2, one sample per step.
    With ``terminal_state``, reaching it ends the episode (the next episode starts at 0)."""
    s, xs, nexts, rewards, terms = 0, [], [], [], []
    for _ in range(T):
        s_next = (s + 1) % 5
        xs.append(s), nexts.append(s_next), rewards.append(s - 2.0)
        terms.append(s_next == terminal_state)
        s = 0 if s_next == terminal_state else s_next
    def f(v):
        return torch.tensor(v, dtype=torch.float64).unsqueeze(-1)

    term = torch.tensor(terms).unsqueeze(-1)
    return TensorDict({"observation": f(xs), "next": {"observation": f(nexts), "reward": f(rewards), "terminated": term,
                                                       "done": term}}, batch_size=[T])  # fmt: skip


def true_values(gamma, terminal_state=None):
    # V = (I - gamma P)^-1 r on the chain, by a direct solve; a terminal state's successor has no value
    P = torch.zeros(5, 5, dtype=torch.float64)
    for s in range(5):
        if (s + 1) % 5 != terminal_state:
            P[s, (s + 1) % 5] = 1.0
    return torch.linalg.solve(torch.eye(5, dtype=torch.float64) - gamma * P, torch.arange(5.0, dtype=torch.float64) - 2)


def tabular(**kw):
    # sigma 0.1 on integer states: k(s, s') = exp(-50) between neighbours, so the critic is a table
    return KernelCritic(kernel=GaussianKernel(sigma=0.1), in_dim=1, out_dim=1, capacity=10, **({"p0": 1e4} | kw))


@pytest.mark.parametrize("terminal_state", [None, 3])
@pytest.mark.parametrize("td_mode", ["lstd", "bootstrap"])
def test_sequential_td0_reaches_the_values_of_the_chain(terminal_state, td_mode):
    # "lstd": the exact recursive LSTD, whose solution on a table is the values (up to the prior 1 / p0);
    # "bootstrap": RLS towards targets from the current weights, forgetting the early (wrong) targets
    c = tabular(td_mode=td_mode, forgetting=1.0 if td_mode == "lstd" else 0.95)
    loss = KernelValueLoss(c, gamma=0.8)
    td = chain(terminal_state=terminal_state)
    for _ in range(1 if td_mode == "lstd" else 10):
        loss.update_critic(td)
    states = torch.arange(5.0, dtype=torch.float64).unsqueeze(-1)
    V = true_values(0.8, terminal_state)
    reached = [0, 1, 2] if terminal_state == 3 else [0, 1, 2, 3, 4]  # the episode ends on reaching 3
    assert int(c.size) == len(reached)  # a next state enters no dictionary
    assert torch.allclose(c(states).squeeze(-1)[reached], V[reached], rtol=0, atol=2e-3 * float(V.abs().max()))


@pytest.mark.parametrize("estimator", [ValueEstimators.TD0, ValueEstimators.TDLambda])
def test_block_updates_with_torchrls_estimators_reach_the_values_of_the_chain(estimator):
    c = tabular(forgetting=0.5)
    loss = KernelValueLoss(c, gamma=0.8, block=True)
    loss.make_value_estimator(estimator, lmbda=0.9) if estimator is ValueEstimators.TDLambda else loss.make_value_estimator(estimator)
    td = chain()
    for _ in range(80):  # fitted value evaluation: each block regresses on targets from the weights before it
        metrics = loss.update_critic(td.clone())
    V = true_values(0.8)
    values = c(torch.arange(5.0, dtype=torch.float64).unsqueeze(-1)).squeeze(-1)
    assert torch.allclose(values, V, rtol=0, atol=1e-3 * float(V.abs().max()))
    assert float(metrics["td_error"]) < 0.05 and float(metrics["dict_size"]) == 5.0
    out = loss(td.clone())
    assert set(out.keys()) == {"loss_value", "td_error", "dict_size"} and not out["loss_value"].requires_grad


def test_a_batch_of_critics_learns_a_rollout_in_torchrls_layout_as_each_alone():
    td = torch.stack([chain(40), chain(40, terminal_state=3)])  # [R, T]
    runs = tabular(batch_shape=(2,))
    batched = KernelValueLoss(runs, gamma=0.8, runs_first=True)
    batched.update_critic(td)
    for r in range(2):
        alone = tabular()
        KernelValueLoss(alone, gamma=0.8).update_critic(td[r])
        assert torch.allclose(runs[r].alpha, alone.alpha, rtol=1e-12, atol=1e-12) and torch.equal(runs[r].count, alone.count)
    with pytest.raises(ValueError, match=r"batch size \(\*B, \*S\) with B = the critic's batch_shape \(2,\), got \(40, 2\)"):
        batched.update_critic(td.transpose(0, 1))


def test_the_value_loss_names_what_is_wrong():
    with pytest.raises(ValueError, match="out_dim=1, got out_dim=2"):
        KernelValueLoss(critic(B=()))
    with pytest.raises(TypeError, match="must be a KernelCritic"):
        KernelValueLoss(torch.nn.Linear(3, 1))
    loss = KernelValueLoss(tabular())
    with pytest.raises(KeyError, match=r"KernelValueLoss needs the key .*next.*reward.* in its input tensordict"):
        loss.update_critic(chain(5).exclude(("next", "reward")))
    assert ("next", "reward") in loss.in_keys and "observation" in loss.in_keys


def test_a_trainable_kernel_value_loss_has_a_gradient():
    c = tabular(trainable=True)
    loss = KernelValueLoss(c, gamma=0.8)
    td = chain(50)
    c.add_to_dictionary(td["observation"])
    loss(td)["loss_value"].backward()
    assert c.alpha.grad is not None and float(c.alpha.grad.abs().sum()) > 0


@pytest.fixture(scope="module")
def ppo():
    return load_script("pendulum_ppo")


def test_the_kernel_critic_is_the_value_network_of_torchrls_ppo_unchanged(ppo):
    # one collected Pendulum-v1 batch: ClipPPOLoss's critic loss trains the trainable kernel critic through its
    # optimizer (the loss falls), and the closed-form step fits GAE's targets better than the weights before it
    from torchrl.envs import GymEnv
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    torch.manual_seed(0)
    env = GymEnv("Pendulum-v1")
    env.set_seed(0)
    actor = ppo.make_actor(env)
    with torch.no_grad():
        batch = env.rollout(300, actor, break_when_any_done=False)
    for kind in ("kernel-grad", "kernel"):
        value = ppo.make_critic(kind, 3)
        value.module.add_to_dictionary(batch["observation"])
        gae = GAE(gamma=0.9, lmbda=0.95, value_network=value)
        td = batch.clone()
        with torch.no_grad():
            gae(td)
        before = (td["value_target"] - td["state_value"]).square().mean()
        if kind == "kernel-grad":
            loss = ClipPPOLoss(actor, value, critic_coeff=1.0)
            optim = torch.optim.Adam(value.parameters(), lr=0.5)
            first = None
            for _ in range(30):
                loss_critic = loss(td)["loss_critic"]
                first = float(loss_critic.detach()) if first is None else first
                optim.zero_grad()
                loss_critic.backward()
                optim.step()
            assert float(loss_critic) < 0.5 * first
        else:
            KernelValueLoss(value, gamma=0.9, block=True, grow_dictionary=False).update_critic(td)
            after = (td["value_target"] - value(td.clone())["state_value"]).square().mean()
            assert float(after) < 0.1 * float(before)


def test_the_example_runs_and_writes_its_rows(ppo, tmp_path):
    out = tmp_path / "runs.jsonl"
    ppo.main(["--critic", "kernel", "--seeds", "0", "--frames", "1000", "--out", str(out)])
    row = ppo.json.loads(out.read_text())
    assert row["critic"] == "kernel" and row["frames"] == 1000 and 0 < row["dict_size"] <= 400
    assert all(torch.isfinite(torch.tensor(row[k])) for k in ("final_return", "last_batches_return", "value_error"))
    with pytest.raises(SystemExit):
        ppo.main(["--frames", "10", "--out", str(out)])
