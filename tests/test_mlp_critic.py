"""BatchedMLP (the shared batched net) and MLPCritic, against independent per-run references."""
from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from torchrl_kdhp.critics.mlp import MLPCritic
from torchrl_kdhp.nets import BatchedMLP

F64 = torch.float64
R, N_IN, N_OUT, H = 4, 3, 2, 5


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _reference(net: BatchedMLP, r: int) -> nn.Sequential:
    """Run r's net as a plain torch Sequential holding copies of its weights."""
    act = nn.Sigmoid() if net.activation == "sigmoid" else nn.Tanh()
    seq = nn.Sequential(
        nn.Linear(net.in_dim, net.hidden, dtype=F64),
        act,
        nn.Linear(net.hidden, net.out_dim, bias=net.b2 is not None, dtype=F64),
    )
    with torch.no_grad():
        seq[0].weight.copy_(net.W1[r])
        seq[0].bias.copy_(net.b1[r])
        seq[2].weight.copy_(net.W2[r])
        if net.b2 is not None:
            seq[2].bias.copy_(net.b2[r])
    return seq


@pytest.mark.parametrize("activation", ["sigmoid", "tanh"])
@pytest.mark.parametrize("output_bias", [True, False])
def test_forward_and_gradients_match_separate_sequentials(activation, output_bias):
    net = BatchedMLP(
        in_dim=N_IN, out_dim=N_OUT, batch_shape=(R,), activation=activation,
        output_bias=output_bias, generator=_gen(),
    )
    x = torch.randn(R, N_IN, dtype=F64, generator=_gen(1))
    y = net(x)
    assert y.shape == (R, N_OUT)
    weights = torch.randn(R, N_OUT, dtype=F64, generator=_gen(2))
    (y * weights).sum().backward()
    for r in range(R):
        seq = _reference(net, r)
        y_r = seq(x[r])
        torch.testing.assert_close(y[r], y_r, rtol=1e-12, atol=1e-12)
        (y_r * weights[r]).sum().backward()
        torch.testing.assert_close(net.W1.grad[r], seq[0].weight.grad, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(net.b1.grad[r], seq[0].bias.grad, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(net.W2.grad[r], seq[2].weight.grad, rtol=1e-12, atol=1e-12)
        if output_bias:
            torch.testing.assert_close(net.b2.grad[r], seq[2].bias.grad, rtol=1e-12, atol=1e-12)
    if not output_bias:
        assert net.b2 is None


def test_extra_leading_dims_broadcast_over_runs():
    net = BatchedMLP(in_dim=N_IN, out_dim=N_OUT, batch_shape=(R,), generator=_gen())
    x = torch.randn(7, R, N_IN, dtype=F64, generator=_gen(1))
    y = net(x)
    assert y.shape == (7, R, N_OUT)
    for r in range(R):
        torch.testing.assert_close(y[:, r], _reference(net, r)(x[:, r]), rtol=1e-12, atol=1e-12)


def test_multi_dim_batch_shape_and_unbatched():
    net = BatchedMLP(in_dim=N_IN, out_dim=1, batch_shape=(2, 3), generator=_gen())
    assert net(torch.zeros(2, 3, N_IN, dtype=F64)).shape == (2, 3, 1)
    single = BatchedMLP(in_dim=N_IN, out_dim=1, generator=_gen())
    assert single.W1.shape == (H, N_IN)
    assert single(torch.zeros(N_IN, dtype=F64)).shape == (1,)
    assert single(torch.zeros(6, N_IN, dtype=F64)).shape == (6, 1)


def test_input_scale_divides_inputs():
    scale = [2.0, 0.5, 4.0]
    scaled = BatchedMLP(in_dim=N_IN, out_dim=N_OUT, batch_shape=(R,), input_scale=scale, generator=_gen())
    plain = BatchedMLP(in_dim=N_IN, out_dim=N_OUT, batch_shape=(R,), generator=_gen())
    x = torch.randn(R, N_IN, dtype=F64, generator=_gen(1))
    torch.testing.assert_close(scaled(x), plain(x / torch.tensor(scale, dtype=F64)))
    assert "input_scale" in dict(scaled.named_buffers())
    assert "input_scale" in scaled.state_dict()


@pytest.mark.parametrize("opt_cls", [torch.optim.SGD, torch.optim.Adam])
def test_optimizer_on_summed_loss_equals_separate_steps(opt_cls):
    net = BatchedMLP(in_dim=N_IN, out_dim=N_OUT, batch_shape=(R,), generator=_gen())
    refs = [_reference(net, r) for r in range(R)]
    x = torch.randn(3, R, N_IN, dtype=F64, generator=_gen(1))  # 3 samples per run
    target = torch.randn(3, R, N_OUT, dtype=F64, generator=_gen(2))
    opt = opt_cls(net.parameters(), lr=0.3)
    ref_opts = [opt_cls(seq.parameters(), lr=0.3) for seq in refs]
    for _ in range(3):
        opt.zero_grad()
        (net(x) - target).square().sum().backward()
        opt.step()
        for r, (seq, ref_opt) in enumerate(zip(refs, ref_opts)):
            ref_opt.zero_grad()
            (seq(x[:, r]) - target[:, r]).square().sum().backward()
            ref_opt.step()
    for r, seq in enumerate(refs):
        torch.testing.assert_close(net.W1[r], seq[0].weight, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(net.b1[r], seq[0].bias, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(net.W2[r], seq[2].weight, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(net.b2[r], seq[2].bias, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("opt_cls", [torch.optim.SGD, torch.optim.Adam])
def test_zero_loss_run_is_unchanged(opt_cls):
    net = BatchedMLP(in_dim=N_IN, out_dim=N_OUT, batch_shape=(R,), generator=_gen())
    before = copy.deepcopy(net.state_dict())
    opt = opt_cls(net.parameters(), lr=0.3)
    x = torch.randn(R, N_IN, dtype=F64, generator=_gen(1))
    mask = torch.ones(R, 1, dtype=F64)
    mask[1] = 0.0  # run 1 has no loss
    (mask * net(x).square()).sum().backward()
    opt.step()
    for name, p in net.named_parameters():
        # exact on any CPU: run 1's loss is multiplied by 0, so its gradient is exactly 0 (finite activations),
        # and both SGD (p - lr * 0) and Adam (moments 0, step lr * 0 / (0 + eps)) leave p's bits as they were
        assert torch.equal(p[1], before[name][1]), name
        assert not torch.equal(p[0], before[name][0]), name


def test_init_range_and_seeding():
    net = BatchedMLP(in_dim=N_IN, out_dim=N_OUT, batch_shape=(50,), init_range=0.3, generator=_gen(5))
    for name, p in net.named_parameters():
        assert p.dtype == F64
        assert float(p.detach().abs().max()) <= 0.3, name
        assert float(p.detach().abs().max()) > 0.2, name  # actually spread over the range
    again = BatchedMLP(in_dim=N_IN, out_dim=N_OUT, batch_shape=(50,), init_range=0.3, generator=_gen(5))
    other = BatchedMLP(in_dim=N_IN, out_dim=N_OUT, batch_shape=(50,), init_range=0.3, generator=_gen(6))
    for (name, p), q, o in zip(net.named_parameters(), again.parameters(), other.parameters()):
        assert torch.equal(p, q), name
        assert not torch.equal(p, o), name
    # the runs do not share weights
    assert not torch.equal(net.W1[0], net.W1[1])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(in_dim=0), "in_dim"),
        (dict(in_dim=2.5), "in_dim"),  # a wrong type: TypeError
        (dict(in_dim=True), "in_dim"),  # a bool is not a count
        (dict(out_dim=-1), "out_dim"),
        (dict(hidden=0), "hidden"),
        (dict(init_range=0.0), "init_range"),
        (dict(init_range=-1.0), "init_range"),
        (dict(activation="relu"), "activation"),
        (dict(input_scale=[1.0, 1.0]), "input_scale"),
        (dict(input_scale=[1.0, 0.0, 1.0]), "input_scale"),
        (dict(batch_shape=(-1,)), "batch_shape"),
    ],
)
def test_bad_constructor_arguments_name_the_field(kwargs, field):
    full = dict(in_dim=N_IN, out_dim=N_OUT) | kwargs
    wrong_type = isinstance(kwargs.get("in_dim"), (bool, float))
    with pytest.raises(TypeError if wrong_type else ValueError, match=field):
        BatchedMLP(**full)


def test_bad_input_shape_names_expected_shape():
    net = BatchedMLP(in_dim=N_IN, out_dim=N_OUT, batch_shape=(R,))
    with pytest.raises(ValueError, match=r"\(\*S, 4, 3\)"):
        net(torch.zeros(R, N_IN + 1, dtype=F64))
    with pytest.raises(ValueError, match=r"\(\*S, 4, 3\)"):
        net(torch.zeros(R + 1, N_IN, dtype=F64))
    with pytest.raises(ValueError, match="x must have shape"):
        net(torch.zeros(N_IN, dtype=F64))


def test_mlp_critic_is_the_paper_net():
    critic = MLPCritic(in_dim=4, batch_shape=(R,), generator=_gen())
    assert (critic.in_dim, critic.out_dim, critic.net.hidden) == (4, 4, 5)
    assert critic.net.activation == "sigmoid" and critic.net.init_range == 0.5
    x = torch.randn(R, 4, dtype=F64, generator=_gen(1))
    lam = critic(x)
    assert lam.shape == (R, 4) and lam.dtype == F64
    for r in range(R):
        torch.testing.assert_close(lam[r], _reference(critic.net, r)(x[r]), rtol=1e-12, atol=1e-12)
    assert MLPCritic(in_dim=6, out_dim=3)(torch.zeros(6, dtype=F64)).shape == (3,)
    assert MLPCritic(in_dim=4, batch_shape=(R,), generator=_gen()).state_dict().keys() == critic.state_dict().keys()
    with pytest.raises(ValueError, match="hidden"):
        MLPCritic(in_dim=4, hidden=0)
