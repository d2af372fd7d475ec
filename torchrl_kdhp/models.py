"""Plant models identified online from the observed transitions, for a learner whose plant is unknown.

The paper assumes the plant's model is known; on a rig it is known only roughly, and sometimes not at all.
A :class:`LearnedModel` takes the nominal model's place in a learner's loss: the stage cost, the sizes and
the metadata stay the designer's (the cost is chosen, not identified), the dynamics ``x' = x + delta(x, u)``
are fitted to the transitions ``(x_t, u_t, x_{t+1})`` the learner sees, one model per run, and ``F = dx'/dx``,
``G = dx'/du`` come from autograd through the fit as they do through the nominal model
(:meth:`PlantModel.derivatives`). :class:`~torchrl_kdhp.training.protocol.OnlineLearner` calls
:meth:`LearnedModel.update` on each transition before the critic and the actor learn on it.

- :class:`RLSModel`: linear in its parameters, ``delta = W^T phi(z)`` with ``phi`` the monomials of the
  scaled ``z = [x, u] / scale`` up to a degree (1: a linear model ``x' = x + A z + c``), learned by
  recursive least squares (exact: after any transitions, ``W`` is their regularized least-squares fit).
- :class:`MLPModel`: ``delta = dt * scale_x * MLP(z)`` (the scaled state's rate of change), one gradient
  step on the one-step prediction error per transition.
"""
from __future__ import annotations

import copy
import itertools
from collections.abc import Sequence

import torch
from torch import nn

from torchrl_kdhp.nets import ACTIVATIONS, BatchedMLP, adopt_runs_, in_order, keep_optimizer_runs_
from torchrl_kdhp.plants import PlantModel
from torchrl_kdhp.validation import BOOL, POSITIVE, batch_shape_of, check, integer, number, positive, positive_int, sequence

MODEL_NETWORKS = ("linear", "mlp")


class LearnedModel(PlantModel):
    """Base of the learned models: ``x' = x + delta(z)``, ``z = [x, u] / input_scale``, one per run.

    Args:
        nominal (PlantModel): the plant whose sizes, control period, stage cost, limits' indices and initial
            box the model takes (its dynamics are not used).
        input_scale (sequence of float): ``n + m`` scales (> 0) the state and action are divided by.
        batch_shape (sequence of int): the runs ``B``; run ``r``'s model learns from run ``r``'s transitions only.
        dtype (torch.dtype): of the learned tensors. Default float64.

    Subclasses give :meth:`delta` and :meth:`_learn`. Shapes: ``x (*S, *B, n)``, ``u (*S, *B, m)``.
    """

    def __init__(self, nominal: PlantModel, *, input_scale: Sequence[float], batch_shape: Sequence[int] = (),
                 dtype: torch.dtype = torch.float64) -> None:  # fmt: skip
        if not isinstance(nominal, PlantModel):
            raise TypeError(f"nominal must be a PlantModel, got {type(nominal).__name__}")
        super().__init__(
            dt=nominal.dt, state_cost=nominal.Q.diagonal().tolist(), action_cost=nominal.R.diagonal().tolist(),
            init_low=nominal.init_low.tolist(), init_high=nominal.init_high.tolist(),
        )  # fmt: skip
        self.register_buffer("Q", nominal.Q.clone())  # a cost with off-diagonal terms is kept as it is
        self.register_buffer("R", nominal.R.clone())
        self.state_dim, self.action_dim = nominal.state_dim, nominal.action_dim
        for name in ("angle_indices", "position_index", "velocity_index", "angular_velocity_indices"):
            if hasattr(nominal, name):
                setattr(self, name, getattr(nominal, name))
        self.batch_shape = batch_shape_of("batch_shape", batch_shape)
        q = self.state_dim + self.action_dim
        scale = check("input_scale", list(input_scale), sequence(POSITIVE, q))
        self.register_buffer("input_scale", torch.tensor(scale, dtype=dtype))
        # the buffers every run shares (the cost, the initial box, the input scale): named, not told by their shape,
        # which may equal the runs' (an initial box of n entries beside n runs)
        self._shared_names = frozenset(name for name, _ in self.named_buffers())
        self.register_buffer("updates", torch.zeros(self.batch_shape, dtype=torch.long))  # transitions learned per run

    def inputs(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``z = [x, u] / input_scale``, ``(*S, *B, n + m)``."""
        return torch.cat((x, u), dim=-1) / self.input_scale

    def delta(self, z: torch.Tensor) -> torch.Tensor:
        """``x' - x`` at the scaled inputs ``z (*S, *B, n + m)``: ``(*S, *B, n)``."""
        raise NotImplementedError

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return x + self.delta(self.inputs(x, u))

    def check_inputs(self, x: torch.Tensor, u: torch.Tensor | None = None) -> None:
        """The base's checks, and the runs ``B`` as the trailing batch dims."""
        super().check_inputs(x, u)
        nb = len(self.batch_shape)
        if x.shape[x.ndim - 1 - nb : -1] != self.batch_shape:
            raise ValueError(f"state must have shape (*S, *{tuple(self.batch_shape)}, {self.state_dim}) (the model's runs "
                             f"last), got {tuple(x.shape)}")  # fmt: skip

    def update(self, x: torch.Tensor, u: torch.Tensor, x_next: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Learn from the transitions ``(x, u) -> x_next``, the leading sample dims ``S`` one after the other;
        runs where ``mask`` (bool ``(*S, *B)``) is False learn nothing. Returns the prediction error
        ``x_next - f(x, u)`` before each step, ``(*S, *B, n)``."""
        self.check_inputs(x, u)
        if x_next.shape != x.shape:
            raise ValueError(f"x_next must have x's shape {tuple(x.shape)}, got {tuple(x_next.shape)}")
        S = x.shape[: x.ndim - 1 - len(self.batch_shape)]
        if mask is None:
            mask = torch.ones(*S, *self.batch_shape, dtype=torch.bool, device=x.device)
        elif mask.shape != x.shape[:-1]:
            raise ValueError(f"mask must have shape {tuple(x.shape[:-1])}, got {tuple(mask.shape)}")

        def one(x, u, x_next, mask):
            self.updates.add_(mask.long())
            return self._learn(self.inputs(x, u), x_next - x, mask)

        return in_order(S, one, x.detach(), u.detach(), x_next.detach(), mask)

    def _learn(self, z: torch.Tensor, dx: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """One step on one transition per run: ``z (*B, n + m)``, the observed ``dx = x' - x (*B, n)``; returns
        the error before it."""
        raise NotImplementedError

    def select_runs(self, index: torch.Tensor | int) -> LearnedModel:
        """A copy holding the runs ``index`` (a LongTensor of runs of a 1-D ``batch_shape``; an int for one run)."""
        self._runs()
        new = copy.deepcopy(self)
        for name, t in list(self._per_run_tensors()):
            owner, leaf = new._owner(name)
            value = t.detach()[index].clone()
            if isinstance(getattr(owner, leaf), nn.Parameter):
                setattr(owner, leaf, nn.Parameter(value))
            else:
                owner._buffers[leaf] = value
        new.batch_shape = torch.Size([]) if isinstance(index, int) else torch.Size([len(index)])
        new._after_select()
        return new

    def keep_runs_(self, index: torch.Tensor) -> None:
        """Keep only the runs ``index`` (a 1-D LongTensor), in place, with their optimizer state (Adam's moments):
        the model goes on learning as if the other runs had never been in its batch."""
        runs = self._runs()
        for optimizer in [v for v in vars(self).values() if isinstance(v, torch.optim.Optimizer)]:
            keep_optimizer_runs_(optimizer, index, runs)
        per_run = {name for name, _ in self._per_run_tensors()}  # not the nominal plant's, which others may share
        adopt_runs_(self, self.select_runs(index), only=per_run)

    def __getitem__(self, run: int) -> LearnedModel:
        """Run ``run``'s model alone (``batch_shape == ()``), a copy."""
        return self.select_runs(check("run", run, integer()))

    def _runs(self) -> int:
        if len(self.batch_shape) != 1:
            raise ValueError(f"selecting runs needs a 1-D batch_shape, got {tuple(self.batch_shape)}")
        return self.batch_shape[0]

    def learned_tensors(self) -> list[torch.Tensor]:
        """The per-run tensors learning writes (the weights and, for RLS, ``P``), runs' batch dims first."""
        return [t for _, t in self._per_run_tensors() if t.is_floating_point()]

    def varying_sizes(self):
        """``(tensor, dims)``: the runs' dims of each per-run tensor, the sizes a compiled step takes as symbolic
        (:meth:`~torchrl_kdhp.training.OnlineLearner.varying_sizes`)."""
        runs = tuple(range(len(self.batch_shape)))
        return [(t, runs) for _, t in self._per_run_tensors()]

    def _per_run_tensors(self):
        nb = len(self.batch_shape)
        for name, t in [*self.named_parameters(), *self.named_buffers()]:
            if t.ndim >= nb and t.shape[:nb] == self.batch_shape and name not in self._shared_names:
                yield name, t

    def _owner(self, name: str) -> tuple[nn.Module, str]:
        *path, leaf = name.split(".")
        owner = self
        for p in path:
            owner = getattr(owner, p)
        return owner, leaf

    def _after_select(self) -> None:
        """Rebuild what refers to the per-run tensors after :meth:`select_runs` (an optimizer)."""


class RLSModel(LearnedModel):
    """``x' = x + W^T phi(z)``: the monomials of ``z = [x, u] / input_scale`` of degrees 0 to ``degree``, learned by
    recursive least squares, run by run.

    ``W (*B, p, n)`` starts at 0 (``x' = x``: no input moves the state) and ``P (*B, p, p)`` at ``p0 I``; after the
    transitions ``(z_k, dx_k)`` with ``forgetting = 1``, ``W`` is the ridge fit ``argmin sum_k |dx_k - W^T
    phi(z_k)|^2 + |W|^2 / p0`` (the test checks it against a direct solve). With ``forgetting < 1`` old
    transitions weigh ``forgetting^age``; ``bounded_forgetting`` keeps ``trace(P) <= p0 p`` (constant-trace RLS),
    so ``P`` cannot wind up while the state sits still near the origin and teaches nothing new.

    Args:
        nominal, input_scale, batch_shape, dtype: as :class:`LearnedModel`.
        degree (int): 1 to 3; ``p = C(n + m + degree, degree)`` features. Default 1 (linear).
        p0 (float): the prior's scale (> 0). Default 1e4.
        forgetting (float): in (0, 1]. Default 1.
        bounded_forgetting (bool): Default False.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp import make_plant
        >>> from torchrl_kdhp.models import RLSModel
        >>> plant = make_plant("cartpole")
        >>> model = RLSModel(plant, input_scale=[1.0] * 5, batch_shape=(2,))
        >>> x, u = 0.1 * torch.randn(10, 2, 4, dtype=torch.float64), torch.randn(10, 2, 1, dtype=torch.float64)
        >>> _ = model.update(x, u, plant(x, u))
        >>> F, G = model.jacobians(x[0], u[0])  # the fit's, (2, 4, 4) and (2, 4, 1)
    """

    def __init__(self, nominal: PlantModel, *, input_scale: Sequence[float], batch_shape: Sequence[int] = (),
                 degree: int = 1, p0: float = 1e4, forgetting: float = 1.0, bounded_forgetting: bool = False,
                 dtype: torch.dtype = torch.float64) -> None:  # fmt: skip
        super().__init__(nominal, input_scale=input_scale, batch_shape=batch_shape, dtype=dtype)
        self.degree = check("degree", degree, integer(1, 3))
        self.p0 = positive("p0", p0)
        self.forgetting = float(check("forgetting", forgetting, number(0, 1, low_open=True)))
        self.bounded_forgetting = check("bounded_forgetting", bounded_forgetting, BOOL)
        q = self.state_dim + self.action_dim
        self.monomials = [torch.tensor(list(itertools.combinations_with_replacement(range(q), k)), dtype=torch.long)
                          for k in range(1, self.degree + 1)]  # fmt: skip
        p = 1 + sum(len(c) for c in self.monomials)
        B = self.batch_shape
        self.register_buffer("W", torch.zeros(*B, p, self.state_dim, dtype=dtype))
        self.register_buffer("P", self.p0 * torch.eye(p, dtype=dtype).expand(*B, p, p).clone())

    @property
    def num_features(self) -> int:
        return self.W.shape[-2]

    def features(self, z: torch.Tensor) -> torch.Tensor:
        """``phi(z) (*S, *B, p)``: 1, then the monomials of each degree (``z_i``, ``z_i z_j`` with ``i <= j``, ...)."""
        parts = [torch.ones_like(z[..., :1])] + [z[..., c].prod(-1) for c in self.monomials]
        return torch.cat(parts, dim=-1)

    def delta(self, z: torch.Tensor) -> torch.Tensor:
        return (self.features(z).unsqueeze(-2) @ self.W).squeeze(-2)

    def _learn(self, z: torch.Tensor, dx: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        phi = self.features(z)  # (*B, p)
        err = dx - (phi.unsqueeze(-2) @ self.W).squeeze(-2)
        Pphi = (self.P @ phi.unsqueeze(-1)).squeeze(-1)
        gain = Pphi / (self.forgetting + (phi * Pphi).sum(-1, keepdim=True))
        W = self.W + gain.unsqueeze(-1) * err.unsqueeze(-2)
        P = (self.P - gain.unsqueeze(-1) * Pphi.unsqueeze(-2)) / self.forgetting
        P = 0.5 * (P + P.mT)
        if self.bounded_forgetting and self.forgetting < 1.0:
            budget = self.p0 * self.num_features
            total = P.diagonal(dim1=-2, dim2=-1).sum(-1)
            P = P * torch.where(total > budget, budget / total, 1.0)[..., None, None]
        keep = mask[..., None, None]
        self.W.copy_(torch.where(keep, W, self.W))
        self.P.copy_(torch.where(keep, P, self.P))
        return err

    def extra_repr(self) -> str:
        return (f"state_dim={self.state_dim}, action_dim={self.action_dim}, degree={self.degree}, features={self.num_features}, "
                f"p0={self.p0:g}, forgetting={self.forgetting:g}, bounded_forgetting={self.bounded_forgetting}, "
                f"batch_shape={tuple(self.batch_shape)}")  # fmt: skip


class MLPModel(LearnedModel):
    """``x' = x + dt * scale_x * MLP(z)``: a one-hidden-layer net (:class:`~torchrl_kdhp.nets.BatchedMLP`, one per
    run) predicts the scaled state's rate of change; each transition is one Adam step on half the squared error
    of that rate (an elementwise optimizer: each run learns from its own transitions only).

    Args:
        nominal, input_scale, batch_shape, dtype: as :class:`LearnedModel`.
        hidden (int): hidden units. Default 20.
        activation (str): ``"tanh"`` or ``"sigmoid"``. Default ``"tanh"``.
        init_range (float): uniform initial weights in ``[-init_range, init_range]``. Default 0.1.
        lr (float): Adam's rate. Default 1e-2.
        generator (torch.Generator or one per run, optional): the initial weights' draws.
    """

    def __init__(self, nominal: PlantModel, *, input_scale: Sequence[float], batch_shape: Sequence[int] = (),
                 hidden: int = 20, activation: str = "tanh", init_range: float = 0.1, lr: float = 1e-2,
                 generator: torch.Generator | Sequence[torch.Generator] | None = None,
                 dtype: torch.dtype = torch.float64) -> None:  # fmt: skip
        super().__init__(nominal, input_scale=input_scale, batch_shape=batch_shape, dtype=dtype)
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        self.lr = positive("lr", lr)
        self.net = BatchedMLP(in_dim=self.state_dim + self.action_dim, out_dim=self.state_dim,
                              hidden=positive_int("hidden", hidden), batch_shape=self.batch_shape, activation=activation,
                              init_range=init_range, dtype=dtype, generator=generator)  # fmt: skip
        self._after_select()

    def _after_select(self) -> None:
        self.net.batch_shape = self.batch_shape
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=self.lr)

    def rate_scale(self) -> torch.Tensor:
        return self.dt * self.input_scale[: self.state_dim]

    def delta(self, z: torch.Tensor) -> torch.Tensor:
        return self.rate_scale() * self.net(z)

    def _learn(self, z: torch.Tensor, dx: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        before = [p.detach().clone() for p in self.net.parameters()]
        with torch.enable_grad():
            rate = self.net(z)
            err = dx / self.rate_scale() - rate
            loss = torch.where(mask, 0.5 * err.pow(2).sum(-1), 0.0).sum()
            self.optimizer.zero_grad(set_to_none=False)
            loss.backward()
        self.optimizer.step()
        with torch.no_grad():  # Adam's moments would move a run whose gradient is 0: a masked run keeps its weights
            for p, old in zip(self.net.parameters(), before):
                p.copy_(torch.where(mask.view(*mask.shape, *(1,) * (p.ndim - mask.ndim)), p, old))
        return err.detach() * self.rate_scale()
