"""The action network (eq. (8)), batched over independent runs, and its TorchRL policy."""
from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey

from torchrl_kdhp._compile import call_compiled, compile_step, declared_sizes
from torchrl_kdhp.nets import BatchedMLP, WrapsBatchedMLP
from torchrl_kdhp.validation import NULL, POSITIVE, check, one_of

__all__ = ["MLPActor", "make_actor_policy", "acting_function", "exploring_policy", "GaussianExploration", "policy_actor", "export_policy", "BOUND_MODES"]

BOUND_MODES = ("straight_through", "projected", "clamp", "tanh")
STRAIGHT_THROUGH = ("straight_through", "projected")  # the modes whose derivatives are the unbounded net's
JACOBIANS_AT_BOUND = ("straight_through", "zero")


class _StraightThroughClamp(torch.autograd.Function):
    """``clamp(x, -bound, bound)`` in the forward pass, the identity in the backward pass."""

    generate_vmap_rule = True

    @staticmethod
    def forward(x: torch.Tensor, bound: float) -> torch.Tensor:
        return x.clamp(-bound, bound)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        pass

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        return grad, None

    @staticmethod
    def jvp(ctx, x_tangent: torch.Tensor, bound_tangent):
        return x_tangent


class MLPActor(WrapsBatchedMLP):
    """The paper's action network u(s), eq. (8): ``in_dim -> hidden sigmoid -> out_dim linear``.

    One independent net per element of ``batch_shape`` (see :class:`~torchrl_kdhp.nets.BatchedMLP`),
    optionally made odd and bounded:

    - ``odd=True``: ``u(s) = net(s) - net(-s)`` with no output bias, so ``u(0) = 0`` and
      ``u(-s) = -u(s)``: the pendulums' optimal controller is odd, and KDHP learns in 9.2 trials
      with it against 41.2 without (docs/results/kdhp_settings.md, row ``plain_actor``).
    - ``action_bound``: ``|u| <= action_bound``, applied per ``bound_mode``:
      ``"straight_through"`` clamps in the forward pass and passes the gradient through
      unchanged (a plain clamp has no gradient once the actor saturates, so learning stalls there),
      ``"projected"`` is ``"straight_through"`` whose step never pushes a saturated action further out:
      where ``u`` is at the bound and the loss's ``dL/du`` would move it outwards, that sample's ``dL/du``
      is zeroed (:meth:`step_cotangent`; a projected gradient step on the action), so the unbounded net's
      output cannot grow without limit behind the clamp, while a step back inside still passes,
      ``"clamp"`` is a plain clamp (zero gradient beyond the bound),
      ``"tanh"`` is ``bound * tanh(net / bound)`` (smooth, never reaches the bound).
    - ``jacobian_at_bound`` (with ``"straight_through"`` or ``"projected"``): what :meth:`input_jacobian` gives where the
      action is at the bound. ``"straight_through"``: the unbounded net's Jacobian, the derivative the
      actor's own step uses. ``"zero"``: the clamped actor's exact derivative, 0 there, while the actor's
      parameter gradient stays straight-through: the closed loop ``D = F + G du/dx`` of a dual heuristic
      critic's target (eq. 14) is then the plant's as driven, not the unbounded net's.

    Args:
        in_dim (int): state size n.
        out_dim (int): action size m. Defaults to 1.
        hidden (int): hidden units. Defaults to 5 (the paper).
        batch_shape (sequence of int): run dimensions ``B``. Defaults to ``()``.
        activation (str): ``"sigmoid"`` (the paper) or ``"tanh"``.
        init_range (float): uniform init range. Defaults to 0.5 (the paper).
        input_scale (sequence of float, optional): states are divided by it (length ``in_dim``).
        action_bound (float, optional): defaults to 10.0 (m/s^2, the envs' bound); ``None`` = unbounded.
        odd (bool): antisymmetrise the net. Defaults to False (the paper).
        bound_mode (str): ``"straight_through"`` (default), ``"projected"``, ``"clamp"`` or ``"tanh"``.
        jacobian_at_bound (str): ``"straight_through"`` (default) or ``"zero"``, :meth:`input_jacobian` where
            the straight-through bound is active.
        dtype, device, generator: as in :class:`~torchrl_kdhp.nets.BatchedMLP`.

    Shapes: ``forward(x (*S, *B, in_dim)) -> u (*S, *B, out_dim)``;
    ``input_jacobian(x) -> du/dx (*S, *B, out_dim, in_dim)``.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp.actors import MLPActor
        >>> g = torch.Generator().manual_seed(0)
        >>> actor = MLPActor(in_dim=4, batch_shape=(8,), odd=True, generator=g)
        >>> x = torch.randn(8, 4, dtype=torch.float64)
        >>> actor(x).shape
        torch.Size([8, 1])
        >>> bool(torch.all(actor(torch.zeros(8, 4, dtype=torch.float64)) == 0))
        True
        >>> actor.input_jacobian(x).shape  # du/dx for eq. (14)
        torch.Size([8, 1, 4])
    """

    def __init__(
        self,
        *,
        in_dim: int,
        out_dim: int = 1,
        hidden: int = 5,
        batch_shape: Sequence[int] = (),
        activation: str = "sigmoid",
        init_range: float = 0.5,
        input_scale: Sequence[float] | torch.Tensor | None = None,
        action_bound: float | None = 10.0,
        odd: bool = False,
        bound_mode: str = "straight_through",
        jacobian_at_bound: str = "straight_through",
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        check("action_bound", action_bound, NULL | POSITIVE)
        check("bound_mode", bound_mode, one_of(BOUND_MODES))
        self.action_bound = None if action_bound is None else float(action_bound)
        self.bound_mode = bound_mode
        self.jacobian_at_bound = check("jacobian_at_bound", jacobian_at_bound, one_of(JACOBIANS_AT_BOUND))
        self.odd = bool(odd)
        self.net = BatchedMLP(
            in_dim=in_dim,
            out_dim=out_dim,
            hidden=hidden,
            batch_shape=batch_shape,
            activation=activation,
            init_range=init_range,
            output_bias=not self.odd,  # an odd net has no constant term
            input_scale=input_scale,
            dtype=dtype,
            device=device,
            generator=generator,
        )

    def unbounded(self, x: torch.Tensor) -> torch.Tensor:
        """The net's output before the action bound, ``(*S, *B, out_dim)``."""
        if self.odd:
            return self.net(x) - self.net(-x)
        return self.net(x)

    def forward(self, x: torch.Tensor, *, surrogate: bool = False) -> torch.Tensor:
        """``u(x)``, eq. (8): ``x (*S, *B, in_dim) -> (*S, *B, out_dim)``.

        ``surrogate=True`` returns the function whose derivatives the actor learns with, in plain tensor
        operations (for ``torch.func`` transforms under ``torch.compile``): with ``bound_mode=
        "straight_through"`` the unbounded net (its derivatives are the straight-through ones, its value
        is not clamped), otherwise ``u(x)`` itself.
        """
        u = self.unbounded(x)
        bound = self.action_bound
        if bound is None or (surrogate and self.bound_mode in STRAIGHT_THROUGH):
            return u
        if self.bound_mode in STRAIGHT_THROUGH:
            return _StraightThroughClamp.apply(u, bound)
        if self.bound_mode == "clamp":
            return u.clamp(-bound, bound)
        return bound * torch.tanh(u / bound)

    def act(self, x: torch.Tensor) -> torch.Tensor:
        """:meth:`forward`'s values in plain tensor operations (no custom autograd function), for acting
        under ``no_grad`` and for ``torch.compile``; gradients through it would not be straight-through."""
        return self.surrogate_value(self.forward(x, surrogate=True))

    def surrogate_value(self, u: torch.Tensor) -> torch.Tensor:
        """:meth:`forward`'s value from the output of ``forward(x, surrogate=True)`` (the clamp it leaves out)."""
        if self.action_bound is not None and self.bound_mode in STRAIGHT_THROUGH:
            return u.clamp(-self.action_bound, self.action_bound)
        return u

    def input_jacobian(self, x: torch.Tensor, *, create_graph: bool = False) -> torch.Tensor:
        """``du/dx (*S, *B, out_dim, in_dim)`` at ``x (*S, *B, in_dim)``, for eq. (14).

        Computed by autograd through :meth:`forward`, so it is the derivative the actor's
        own backward uses: with ``bound_mode="straight_through"`` it ignores the clamp (the
        unbounded net's Jacobian; with ``jacobian_at_bound="zero"`` it is zero where the bound is
        active, :meth:`at_bound`), with ``"clamp"`` it is zero where the bound is active.
        Each output row depends only on its own input row (runs and samples are
        independent), so the gradient of the summed output is exact; one backward pass per
        action component.

        Args:
            x: the states.
            create_graph: keep the graph, to differentiate the Jacobian further (e.g. with
                respect to the actor's weights). Defaults to False (a detached result).
        """
        return self.forward_and_input_jacobian(x, create_graph=create_graph)[1]

    def forward_and_input_jacobian(
        self, x: torch.Tensor, *, create_graph: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``u(x)`` with its graph to the parameters, and :meth:`input_jacobian`, from one forward pass.

        The learners need both at the same ``x``; sharing the forward pass saves one. ``u``'s graph
        also reaches ``x`` (a fresh leaf when ``x`` does not require grad), which costs its backward
        only a few flops.
        """
        with torch.enable_grad():
            xg = x if x.requires_grad else x.detach().requires_grad_(True)
            u = self(xg)
            rows = [
                torch.autograd.grad(u[..., j].sum(), xg, retain_graph=True, create_graph=create_graph)[0]
                for j in range(self.out_dim)
            ]
        return u, self.at_bound(u, torch.stack(rows, dim=-2))

    def at_bound(self, u: torch.Tensor, dudx: torch.Tensor) -> torch.Tensor:
        """``dudx (*S, *B, out_dim, in_dim)`` with ``jacobian_at_bound="zero"``'s rows zeroed where ``|u| >=``
        the bound (``u``: :meth:`forward`'s value or the surrogate's, the same test), else ``dudx`` itself."""
        if self.jacobian_at_bound == "straight_through" or self.bound_mode not in STRAIGHT_THROUGH or self.action_bound is None:
            return dudx
        return torch.where(u.abs().unsqueeze(-1) >= self.action_bound, 0.0, dudx)

    def step_cotangent(self, u: torch.Tensor, dLdu: torch.Tensor) -> torch.Tensor:
        """The ``dL/du (*S, *B, out_dim)`` the actor's parameter step pulls back through ``u`` (:meth:`forward`'s
        value or the surrogate's): with ``bound_mode="projected"`` zero where ``u`` is at the bound and a
        descent step (``-dL/du``) would move it further out; ``dLdu`` itself otherwise."""
        if self.bound_mode != "projected" or self.action_bound is None:
            return dLdu
        outward = ((u >= self.action_bound) & (dLdu < 0)) | ((u <= -self.action_bound) & (dLdu > 0))
        return torch.where(outward, 0.0, dLdu)

    def extra_repr(self) -> str:
        extra = f", jacobian_at_bound={self.jacobian_at_bound!r}" if self.jacobian_at_bound != "straight_through" else ""
        return f"odd={self.odd}, action_bound={self.action_bound}, bound_mode={self.bound_mode!r}{extra}"


def policy_actor(policy: TensorDictModule | MLPActor) -> MLPActor | None:
    """The :class:`MLPActor` inside a policy made by :func:`make_actor_policy` (or the actor itself); None if none."""
    module = policy.module if isinstance(policy, TensorDictModule) else policy
    module = getattr(module, "actor", module)
    return module if isinstance(module, MLPActor) else None


def make_actor_policy(
    actor: MLPActor, *, in_key: NestedKey = "observation", out_key: NestedKey = "action", compile: bool = False
) -> TensorDictModule:
    """Wrap an actor as a TensorDict policy for ``env.rollout(...)`` and ``torchrl.collectors.Collector``.

    The policy reads ``in_key (*S, *B, in_dim)`` and writes ``out_key (*S, *B, out_dim)``.
    Per-run weights pair with the environment's runs by position, so the environment's
    ``batch_size`` must end with the actor's ``batch_shape`` (typically equal to it; a
    mismatch raises a ``ValueError`` that names the expected shape). A ``Collector`` calls
    the policy on tensordicts of the environment's batch size, so it works as long as the
    environment is a single batched env of ``batch_size == actor.batch_shape``; a
    ``ParallelEnv``/multi-worker collector that splits the runs would need one actor slice
    per worker. An observation of another dtype than the actor's (e.g. float32 under TorchRL's
    ``DoubleToFloat`` with the default float64 actor) is cast to the actor's, and the action back to the
    observation's. The policy is stateless: pass ``auto_register_policy_transforms=False`` to the ``Collector``
    to silence torchrl 0.15's ``InitTracker`` ``FutureWarning`` (nothing needs registering).
    Collectors run the policy under ``no_grad``; :meth:`MLPActor.input_jacobian` still works
    there (it enables grad locally). ``compile=True`` runs :meth:`MLPActor.act` through
    ``torch.compile`` whenever grad is off (the same actions; eager, differentiable, when grad is on).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_kdhp.actors import MLPActor, make_actor_policy
        >>> actor = MLPActor(in_dim=4, batch_shape=(3,), generator=torch.Generator().manual_seed(0))
        >>> policy = make_actor_policy(actor)
        >>> td = TensorDict(observation=torch.zeros(3, 4, dtype=torch.float64), batch_size=[3])
        >>> policy(td)["action"].shape
        torch.Size([3, 1])
    """
    module = _CompiledActing(actor) if compile else actor
    return TensorDictModule(_InObservationDtype(module), in_keys=[in_key], out_keys=[out_key])


def acting_function(actor: MLPActor, *, compile: bool = False) -> Callable[[torch.Tensor], torch.Tensor]:
    """``x -> u``, :meth:`MLPActor.act` on plain tensors, for a loop that holds no TensorDict (the real-time path:
    ``scripts/realtime.py``). ``compile=True``: through ``torch.compile`` whenever grad is off, as
    :func:`make_actor_policy`'s compiled policy (the same actions; one graph for any batch of runs, one more for a
    single run): one call instead of the eager forward's dozen small operations."""
    return _CompiledActing(actor) if compile else actor.act


class GaussianExploration(TensorDictModuleBase):
    """Adds ``N(0, std^2)`` noise to each run's action, then clamps it to ``|u| <= bound``: exploration for a
    learner that must see actions vary apart from the state (ADHDP's ``Q(x, u)``).

    Run ``i`` draws from its own generator (``generators[i]``), in blocks of ``block`` steps, so its noise does
    not depend on the other runs of the batch. Acts on one transition per run: ``key (*B, m)``, ``B = (len(
    generators),)``.
    """

    def __init__(self, std: float, bound: float | None, generators: Sequence[torch.Generator], out_dim: int, *,
                 dtype: torch.dtype = torch.float64, key: NestedKey = "action", block: int = 1000) -> None:  # fmt: skip
        super().__init__()
        self.std = float(check("exploration_std", std, POSITIVE))
        self.bound = None if bound is None else float(bound)
        self.generators, self.out_dim, self.dtype, self.block = list(generators), int(out_dim), dtype, int(block)
        self.in_keys = self.out_keys = [key]
        self._noise, self._at = None, self.block

    def _draw(self) -> torch.Tensor:
        if self._at == self.block:
            self._noise = torch.stack([torch.randn(self.block, self.out_dim, generator=g, dtype=self.dtype) for g in self.generators], 1)
            self._at = 0
        self._at += 1
        return self._noise[self._at - 1]

    def keep_runs_(self, index: torch.Tensor) -> None:
        """Keep only the runs ``index`` (a 1-D LongTensor): their generators and the rest of their current block,
        so each goes on drawing what it would have drawn in the whole batch."""
        self.generators = [self.generators[i] for i in index.tolist()]
        if self._noise is not None:
            self._noise = self._noise[:, index]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = self.in_keys[0]
        return tensordict.set(key, self.perturb(tensordict.get(key)))

    def perturb(self, u: torch.Tensor) -> torch.Tensor:
        """The noisy, clamped action for the action tensor ``u (R, m)`` (what :meth:`forward` writes), drawing
        this step's noise."""
        if u.shape != (len(self.generators), self.out_dim):
            raise ValueError(f"GaussianExploration acts on one action per run, shape ({len(self.generators)}, {self.out_dim}), got {tuple(u.shape)}")
        u = u + self.std * self._draw().to(u)
        return u if self.bound is None else u.clamp(-self.bound, self.bound)


def exploring_policy(actor: MLPActor, std: float, generators: Sequence[torch.Generator], *, compile: bool = False) -> TensorDictSequential:
    """:func:`make_actor_policy` followed by :class:`GaussianExploration` (``std``, the actor's bound, a generator
    per run): the acting policy of a learner that explores; the frozen tests still run the actor alone."""
    noise = GaussianExploration(std, actor.action_bound, generators, actor.out_dim, dtype=next(actor.parameters()).dtype)
    return TensorDictSequential(make_actor_policy(actor, compile=compile), noise)


class _InObservationDtype(torch.nn.Module):
    """``module(x)`` computed in the module's own dtype, returned in ``x``'s (nothing is cast when they agree)."""

    def __init__(self, module: torch.nn.Module) -> None:
        super().__init__()
        self.module = module
        self.dtype = next(module.parameters()).dtype
        self.__dict__["actor"] = getattr(module, "actor", module)  # the MLPActor inside (not a second submodule)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dtype == self.dtype:
            return self.module(x)
        return self.module(x.to(self.dtype)).to(x.dtype)


class _CompiledActing(torch.nn.Module):
    """The actor's forward through ``torch.compile`` when no gradient is asked for (acting), eager otherwise;
    falls back to eager with a warning if compilation fails. Holds the actor as its only submodule."""

    def __init__(self, actor: MLPActor) -> None:
        super().__init__()
        self.actor = actor
        self._compiled = compile_step(actor.act)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled():
            return self.actor(x)
        return call_compiled(self, "_compiled", self.actor, x, sizes=self._sizes)

    def _sizes(self, args: tuple) -> list[tuple[torch.Tensor, tuple[int, ...]]]:
        """The runs' dims symbolic: one graph for every batch of runs (and one for a single run)."""
        return declared_sizes([self.actor], args, tuple(range(len(self.actor.batch_shape))))


class _Acting(torch.nn.Module):
    """``x -> u`` of a one-run actor (:meth:`MLPActor.act`) or of a fixed controller's module, for export."""

    def __init__(self, policy: torch.nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.policy.act(x) if isinstance(self.policy, MLPActor) else self.policy(x)


def export_policy(policy: torch.nn.Module, path: str | Path, *, state_dim: int, dtype: torch.dtype = torch.float64) -> Path:
    """Save ``policy`` (one run's :class:`MLPActor`, e.g. ``actor[i]``, or a fixed controller's module, as
    :func:`~torchrl_kdhp.load_agent` gives them) as a ``torch.export`` program: states ``(N, state_dim)`` in,
    actions ``(N, m)`` out, any ``N``. A process with torch alone runs it, without this package:
    ``torch.export.load(path).module()(x)``; the actions are the module's own (the same operations).

    Examples:
        >>> import tempfile, torch
        >>> actor = MLPActor(in_dim=4, odd=True, action_bound=10.0)
        >>> path = export_policy(actor, tempfile.mkdtemp() + "/policy.pt2", state_dim=4)
        >>> x = torch.randn(3, 4, dtype=torch.float64)
        >>> torch.equal(torch.export.load(path).module()(x), actor.act(x))
        True
    """
    if isinstance(policy, MLPActor) and policy.batch_shape != ():
        raise ValueError(f"export_policy takes one run's actor (actor[i], batch_shape ()), got batch_shape {tuple(policy.batch_shape)}")
    example = torch.zeros(2, state_dim, dtype=dtype)
    program = torch.export.export(_Acting(policy).eval(), (example,), dynamic_shapes={"x": {0: torch.export.Dim("N")}})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.export.save(program, path)
    return path
