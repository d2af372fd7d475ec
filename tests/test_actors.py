"""MLPActor (eq. (8)), its input Jacobian (for eq. (14)) and its TorchRL policy."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch._dynamo.utils import counters
from torchrl.collectors import Collector
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import check_env_specs

from torchrl_kdhp.actors import MLPActor, make_actor_policy
from torchrl_kdhp.nets import keep_runs_

F64 = torch.float64
R, N = 4, 3


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _x(*shape: int, seed: int = 1, scale: float = 1.0) -> torch.Tensor:
    return scale * torch.randn(*shape, dtype=F64, generator=_gen(seed))


class _DoubleIntegratorEnv(EnvBase):
    """A tiny batched env: x = [p, v], p' = p + 0.1 v, v' = v + 0.1 u; done when |p| > 1."""

    batch_locked = True

    def __init__(self, runs: int, seed: int = 0):
        super().__init__(batch_size=torch.Size([runs]))
        self.observation_spec = Composite(
            observation=Unbounded(shape=(runs, 2), dtype=F64), shape=(runs,)
        )
        self.action_spec = Bounded(low=-10.0, high=10.0, shape=(runs, 1), dtype=F64)
        self.reward_spec = Unbounded(shape=(runs, 1), dtype=F64)
        self._gen = torch.Generator().manual_seed(seed)
        self._x = torch.zeros(runs, 2, dtype=F64)

    def _reset(self, tensordict):
        fresh = torch.rand(*self.batch_size, 2, dtype=F64, generator=self._gen) - 0.5
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(*self.batch_size, 1)
            self._x = torch.where(mask, fresh, self._x)
        else:
            self._x = fresh
        return TensorDict(observation=self._x.clone(), batch_size=self.batch_size)

    def _step(self, tensordict):
        x, u = tensordict["observation"], tensordict["action"]
        x_next = x + 0.1 * torch.cat([x[..., 1:], u], dim=-1)
        done = x_next[..., :1].abs() > 1.0
        self._x = x_next
        return TensorDict(
            observation=x_next,
            reward=-x_next.square().sum(-1, keepdim=True),
            done=done,
            terminated=done.clone(),
            batch_size=self.batch_size,
        )

    def _set_seed(self, seed):
        self._gen.manual_seed(seed)


def test_forward_shapes_and_defaults():
    actor = MLPActor(in_dim=4, batch_shape=(R,), generator=_gen())
    assert (actor.in_dim, actor.out_dim, actor.net.hidden) == (4, 1, 5)
    assert actor.action_bound == 10.0 and actor.bound_mode == "straight_through" and not actor.odd
    assert actor.net.b2 is not None
    assert actor(_x(R, 4)).shape == (R, 1)
    assert actor(_x(9, R, 4)).shape == (9, R, 1)


@pytest.mark.parametrize("out_dim", [1, 2])
def test_odd_actor_is_odd(out_dim):
    actor = MLPActor(in_dim=N, out_dim=out_dim, batch_shape=(R,), odd=True, generator=_gen())
    assert actor.net.b2 is None
    assert torch.equal(actor(torch.zeros(R, N, dtype=F64)), torch.zeros(R, out_dim, dtype=F64))
    x = _x(5, R, N)
    torch.testing.assert_close(actor(-x), -actor(x), rtol=0, atol=1e-15)
    torch.testing.assert_close(actor(x), actor.net(x) - actor.net(-x))


@pytest.mark.parametrize("bound_mode", ["straight_through", "projected", "clamp", "tanh"])
def test_bound_respected(bound_mode):
    actor = MLPActor(in_dim=N, batch_shape=(R,), action_bound=0.2, bound_mode=bound_mode, generator=_gen())
    x = _x(200, R, N, scale=5.0)
    u, raw = actor(x), actor.unbounded(x)
    assert bool((u.abs() <= 0.2).all())
    assert bool((raw.abs() > 0.2).any()) and bool((raw.abs() < 0.2).any())  # both regimes exercised
    if bound_mode == "tanh":
        torch.testing.assert_close(u, 0.2 * torch.tanh(raw / 0.2))
    else:
        torch.testing.assert_close(u, raw.clamp(-0.2, 0.2), rtol=0, atol=0)


def test_unbounded_actor():
    actor = MLPActor(in_dim=N, batch_shape=(R,), action_bound=None, init_range=3.0, generator=_gen())
    x = _x(50, R, N, scale=5.0)
    torch.testing.assert_close(actor(x), actor.net(x), rtol=0, atol=0)


def _param_grads(actor: MLPActor, x: torch.Tensor, bounded: bool) -> list[torch.Tensor]:
    actor.zero_grad()
    (actor(x) if bounded else actor.unbounded(x)).sum().backward()
    return [p.grad.clone() for p in actor.parameters()]


def test_straight_through_gradient_is_unclipped_gradient():
    actor = MLPActor(in_dim=N, batch_shape=(R,), action_bound=0.2, odd=True, generator=_gen())
    x = _x(50, R, N, scale=5.0)
    assert bool((actor.unbounded(x).abs() > 0.2).any())
    for g_bounded, g_raw in zip(_param_grads(actor, x, True), _param_grads(actor, x, False)):
        torch.testing.assert_close(g_bounded, g_raw, rtol=0, atol=0)


def test_clamp_gradient_is_zero_beyond_bound():
    actor = MLPActor(in_dim=N, batch_shape=(R,), action_bound=0.2, bound_mode="clamp", generator=_gen())
    x = _x(R, N, scale=5.0)
    raw = actor.unbounded(x).detach()
    assert bool((raw.abs() > 0.2).any()) and bool((raw.abs() < 0.2).any())
    actor.zero_grad()
    actor(x).sum().backward()
    saturated = (raw.abs() > 0.2).squeeze(-1)  # (R,) per run
    assert bool((actor.net.W1.grad[saturated] == 0).all())
    assert bool((actor.net.W2.grad[saturated] == 0).all())
    assert bool((actor.net.W2.grad[~saturated] != 0).any())
    xg = x.clone().requires_grad_(True)
    actor(xg).sum().backward()
    assert bool((xg.grad[saturated] == 0).all())


def test_projected_step_never_pushes_a_saturated_action_further_out():
    projected = MLPActor(in_dim=N, batch_shape=(R,), action_bound=0.2, odd=True, bound_mode="projected", generator=_gen())
    through = MLPActor(in_dim=N, batch_shape=(R,), action_bound=0.2, odd=True, generator=_gen())
    x = _x(40, R, N, scale=3.0)
    dLdu = _x(40, R, 1, seed=2)
    raw = through.unbounded(x).detach()
    outward = ((raw >= 0.2) & (dLdu < 0)) | ((raw <= -0.2) & (dLdu > 0))
    inward = (raw.abs() >= 0.2) & ~outward
    assert bool(outward.any()) and bool(inward.any()) and bool((raw.abs() < 0.2).any())
    u = projected(x)
    torch.testing.assert_close(u, through(x), rtol=0, atol=0)  # the same clamped action
    step = projected.step_cotangent(u.detach(), dLdu)
    assert bool((step[outward] == 0).all())
    torch.testing.assert_close(step[~outward], dLdu[~outward], rtol=0, atol=0)  # inside, or back inside: as given
    torch.testing.assert_close(through.step_cotangent(u.detach(), dLdu), dLdu, rtol=0, atol=0)
    # the parameter gradient is the unbounded net's through the kept samples only
    projected.zero_grad()
    (u * step).sum().backward()
    expected = torch.autograd.grad((through.unbounded(x) * torch.where(outward, 0.0, dLdu)).sum(), list(through.parameters()))
    for p, e in zip(projected.parameters(), expected):
        torch.testing.assert_close(p.grad, e, rtol=0, atol=0)
    torch.testing.assert_close(projected.input_jacobian(x), through.input_jacobian(x), rtol=0, atol=0)


@pytest.mark.parametrize("out_dim", [1, 2])
def test_jacobian_at_bound_zero_is_the_clamps_derivative_and_the_step_stays_straight_through(out_dim):
    # the same weights three ways: straight-through with the exact Jacobian at the bound, a plain clamp (whose
    # autograd derivative is the exact one), plain straight-through (whose parameter gradient is the unclipped one)
    kw = dict(in_dim=N, out_dim=out_dim, batch_shape=(R,), action_bound=0.2, odd=True)
    zero = MLPActor(**kw, jacobian_at_bound="zero", generator=_gen())
    clamp = MLPActor(**kw, bound_mode="clamp", generator=_gen())
    through = MLPActor(**kw, generator=_gen())
    x = _x(30, R, N, scale=3.0)
    raw = zero.unbounded(x).detach()
    assert bool((raw.abs() > 0.2).any()) and bool((raw.abs() < 0.2).any())  # both kinds of rows occur
    u, jac = zero.forward_and_input_jacobian(x)
    torch.testing.assert_close(jac, clamp.input_jacobian(x), rtol=0, atol=0)
    assert bool((jac[raw.abs() > 0.2] == 0).all()) and bool((jac[raw.abs() < 0.2] != 0).any())
    torch.testing.assert_close(u, through(x), rtol=0, atol=0)
    for g_zero, g_through in zip(_param_grads(zero, x, True), _param_grads(through, x, True)):
        torch.testing.assert_close(g_zero, g_through, rtol=0, atol=0)
    # the surrogate's value gives the same rows (the fused step's test)
    torch.testing.assert_close(zero.at_bound(zero(x, surrogate=True), through.input_jacobian(x)), jac, rtol=0, atol=0)
    with pytest.raises(ValueError, match="jacobian_at_bound"):
        MLPActor(in_dim=N, jacobian_at_bound="clamp")


@pytest.mark.parametrize("out_dim", [1, 2])
@pytest.mark.parametrize("odd", [False, True])
@pytest.mark.parametrize("bound_mode", ["straight_through", "projected", "tanh"])
def test_input_jacobian_matches_per_run_autograd(out_dim, odd, bound_mode):
    actor = MLPActor(
        in_dim=N, out_dim=out_dim, batch_shape=(R,), odd=odd, bound_mode=bound_mode,
        action_bound=0.5, input_scale=[0.5, 1.0, 2.0], init_range=1.0, generator=_gen(),
    )
    x = _x(R, N, scale=2.0)
    jac = actor.input_jacobian(x)
    assert jac.shape == (R, out_dim, N)
    for r in range(R):
        net_r = actor.net

        def u_r(x_r, r=r):
            # run r alone: its own weights, an unbatched net built from them
            W1, b1, W2 = net_r.W1[r], net_r.b1[r], net_r.W2[r]
            b2 = net_r.b2[r] if net_r.b2 is not None else 0.0

            def f(s):
                return W2 @ torch.sigmoid(W1 @ (s / net_r.input_scale) + b1) + b2

            raw = f(x_r) - f(-x_r) if odd else f(x_r)
            # straight_through differentiates the unclipped net
            return 0.5 * torch.tanh(raw / 0.5) if bound_mode == "tanh" else raw

        ref = torch.autograd.functional.jacobian(u_r, x[r])
        torch.testing.assert_close(jac[r], ref, rtol=1e-12, atol=1e-12)
    assert not jac.requires_grad


def test_input_jacobian_extra_dims_and_graph():
    actor = MLPActor(in_dim=N, out_dim=2, batch_shape=(R,), generator=_gen())
    x = _x(6, R, N)
    jac = actor.input_jacobian(x)
    assert jac.shape == (6, R, 2, N)
    torch.testing.assert_close(jac[3], actor.input_jacobian(x[3]))
    with torch.no_grad():  # as inside a Collector
        torch.testing.assert_close(actor.input_jacobian(x), jac)
    jac_g = actor.input_jacobian(x, create_graph=True)
    assert jac_g.requires_grad
    jac_g.sum().backward()
    assert actor.net.W1.grad is not None and bool((actor.net.W1.grad != 0).any())


def test_input_jacobian_agrees_with_torch_func():
    # torch.func transforms see the same straight-through derivative, also when saturated
    actor = MLPActor(in_dim=N, out_dim=2, action_bound=0.1, odd=True, generator=_gen())
    x = _x(8, N, scale=5.0)
    assert bool((actor.unbounded(x).abs() > 0.1).any())
    jac = torch.func.vmap(torch.func.jacrev(actor))(x)
    torch.testing.assert_close(actor.input_jacobian(x), jac, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(torch.func.vmap(torch.func.jacfwd(actor))(x), jac, rtol=1e-12, atol=1e-12)


def test_init_range_and_seeding():
    a = MLPActor(in_dim=4, batch_shape=(30,), init_range=0.5, generator=_gen(3))
    b = MLPActor(in_dim=4, batch_shape=(30,), init_range=0.5, generator=_gen(3))
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.equal(p, q)
        assert float(p.detach().abs().max()) <= 0.5


def test_policy_on_tensordict():
    actor = MLPActor(in_dim=2, batch_shape=(R,), generator=_gen())
    policy = make_actor_policy(actor)
    td = TensorDict(observation=_x(R, 2), batch_size=[R])
    out = policy(td)
    assert out["action"].shape == (R, 1)
    torch.testing.assert_close(out["action"], actor(td["observation"]))
    custom = make_actor_policy(actor, in_key=("agent", "obs"), out_key="u")
    td2 = TensorDict({("agent", "obs"): _x(R, 2)}, batch_size=[R])
    assert custom(td2)["u"].shape == (R, 1)


def test_policy_in_env_rollout():
    env = _DoubleIntegratorEnv(R)
    check_env_specs(env, seed=0)
    actor = MLPActor(in_dim=2, batch_shape=(R,), odd=True, generator=_gen())
    policy = make_actor_policy(actor)
    env.set_seed(0)
    traj = env.rollout(20, policy, break_when_any_done=False)
    assert traj.batch_size == (R, 20)
    assert traj["action"].shape == (R, 20, 1)
    torch.testing.assert_close(traj["action"], actor(traj["observation"].transpose(0, 1)).transpose(0, 1))
    # a wrong-sized env is refused with the expected shape in the message
    with pytest.raises(ValueError, match=r"\(\*S, 4, 2\)"):
        _DoubleIntegratorEnv(R + 1).rollout(2, policy)


def test_policy_in_collector():
    env = _DoubleIntegratorEnv(R)
    actor = MLPActor(in_dim=2, batch_shape=(R,), generator=_gen())
    collector = Collector(
        env, make_actor_policy(actor), frames_per_batch=R * 5, total_frames=R * 10,
        auto_register_policy_transforms=False,  # the actor is stateless: no InitTracker needed
    )
    batches = []
    for batch in collector:
        batches.append(batch)
    collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        assert batch.batch_size == (R, 5)
        with torch.no_grad():
            expected = actor(batch["observation"].transpose(0, 1)).transpose(0, 1)
        torch.testing.assert_close(batch["action"], expected)  # run r acted with run r's weights


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(action_bound=0.0), "action_bound"),
        (dict(action_bound=-1.0), "action_bound"),
        (dict(action_bound="10"), "action_bound"),
        (dict(bound_mode="sigmoid"), "bound_mode"),
        (dict(in_dim=0), "in_dim"),
        (dict(out_dim=0), "out_dim"),
        (dict(hidden=-2), "hidden"),
        (dict(init_range=0), "init_range"),
        (dict(activation="relu"), "activation"),
        (dict(input_scale=[1.0, -1.0, 1.0]), "input_scale"),
    ],
)
def test_bad_arguments_name_the_field(kwargs, field):
    wrong_type = kwargs == {"action_bound": "10"}  # a value of the wrong type: TypeError
    with pytest.raises(TypeError if wrong_type else ValueError, match=field):
        MLPActor(**(dict(in_dim=N) | kwargs))


def test_bad_input_shape():
    actor = MLPActor(in_dim=N, batch_shape=(R,))
    with pytest.raises(ValueError, match=r"\(\*S, 4, 3\)"):
        actor(torch.zeros(R, N + 1, dtype=F64))
    with pytest.raises(ValueError, match=r"\(\*S, 4, 3\)"):
        actor.input_jacobian(torch.zeros(2, N, dtype=F64))


@pytest.mark.parametrize("bound_mode", ["straight_through", "projected", "clamp", "tanh"])
def test_act_gives_forward_values_without_the_autograd_function(bound_mode):
    # act() is forward's value in plain tensor ops (what compiled acting and the fused step use)
    actor = MLPActor(in_dim=N, out_dim=2, action_bound=0.1, odd=True, bound_mode=bound_mode, generator=_gen())
    x = _x(8, N, scale=5.0)
    assert bool((actor.unbounded(x).abs() > 0.1).any())  # some saturated
    with torch.no_grad():
        assert torch.equal(actor.act(x), actor(x))
    # the surrogate is what the actor differentiates: its Jacobian is input_jacobian's
    jac = torch.func.vmap(torch.func.jacrev(lambda s: actor(s, surrogate=True)))(x)
    torch.testing.assert_close(actor.input_jacobian(x), jac, rtol=1e-12, atol=1e-12)


def test_a_compiled_policy_compiles_once_for_any_smaller_batch_when_runs_leave_it():
    # finished runs leave the batch (keep_runs_): the acting graph, compiled at the first call with the batch as
    # a symbolic size, serves 4, 3 and 2 runs as it served 8 (dynamo gives 1 run a graph of its own)
    actor = MLPActor(in_dim=N, batch_shape=(8,), odd=True, generator=_gen())
    policy = make_actor_policy(actor, compile=True)
    x = _x(8, N, scale=2.0)
    graphs = []
    counters.clear()
    with torch.no_grad():
        for keep in (None, [0, 2, 4, 6], [0, 1, 3], [0, 2], [1]):
            if keep is not None:
                keep_runs_([policy], torch.tensor(keep))
                x = x[keep]
            u = policy(TensorDict(observation=x, batch_size=[len(x)]))["action"]
            torch.testing.assert_close(u, actor.act(x), rtol=1e-13, atol=1e-15)
            graphs.append(counters["stats"]["unique_graphs"])
    assert actor.batch_shape == (1,) and graphs == [1, 1, 1, 1, 2]


def test_the_acting_function_acts_as_the_actor_on_plain_tensors():
    # the real-time path's acting: actor.act itself eagerly; compiled, the compiled policy's function (one run here)
    from torchrl_kdhp.actors import acting_function

    actor = MLPActor(in_dim=N, batch_shape=(1,), odd=True, action_bound=0.1, generator=_gen())
    assert acting_function(actor) == actor.act
    acting, x = acting_function(actor, compile=True), _x(1, N, scale=2.0)
    with torch.no_grad():  # to rounding: generated code may round differently from eager kernels
        for scale, clamped in ((1.0, False), (30.0, True)):  # the net's output 0.06 and 0.52 against the bound 0.1
            torch.testing.assert_close(acting(scale * x), actor.act(scale * x), rtol=1e-13, atol=1e-15)
            assert bool((acting(scale * x).abs() == 0.1).all()) == clamped
    assert acting(x).requires_grad  # grad on: the eager, differentiable actor


def test_compiled_policy_acts_like_the_eager_one():
    actor = MLPActor(in_dim=N, batch_shape=(3,), odd=True, generator=_gen())
    td = TensorDict(observation=_x(3, N, scale=2.0), batch_size=[3])
    eager, compiled = make_actor_policy(actor), make_actor_policy(actor, compile=True)
    with torch.no_grad():  # equal up to rounding: generated code may round differently from eager kernels
        torch.testing.assert_close(compiled(td.clone())["action"], eager(td.clone())["action"], rtol=1e-13, atol=1e-15)
    out = compiled(td.clone())["action"]  # grad on: the eager, differentiable actor
    assert out.requires_grad
