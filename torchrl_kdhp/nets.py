"""Batched one-hidden-layer networks: R independent runs as one tensor program.

The paper's action and critic networks (Sec. III, eqs. (8) and (13)) are 3-layer nets:
inputs -> hidden sigmoid units 1 / (1 + e^-x) -> linear outputs, weights initialised
uniformly in [-0.5, 0.5]. :class:`BatchedMLP` holds one such net per independent run,
stacked along leading batch dimensions, so every run has its own weights and all runs
share one forward and one backward pass.
"""
from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from torch import nn

from torchrl_kdhp.validation import batch_shape_of, check, integer, positive, positive_int

__all__ = ["BatchedMLP", "ACTIVATIONS", "keep_runs_"]

ACTIVATIONS = {"sigmoid": torch.sigmoid, "tanh": torch.tanh}


def _check_input_scale(input_scale, in_dim: int, dtype, device) -> torch.Tensor | None:
    if input_scale is None:
        return None
    scale = torch.as_tensor(input_scale, dtype=dtype, device=device).detach().clone()
    if scale.shape != (in_dim,):
        raise ValueError(
            f"input_scale must have length in_dim={in_dim}, got shape {tuple(scale.shape)}"
        )
    if not bool(torch.all(scale > 0)) or not bool(torch.all(torch.isfinite(scale))):
        raise ValueError(f"input_scale must be finite and > 0, got {scale.tolist()}")
    return scale


def divergence_bound(dtype: torch.dtype) -> float:
    """The magnitude past which a learned tensor of ``dtype`` counts as diverged: the square root of the dtype's
    largest value (1.3e154 in float64, 1.8e19 in float32), past which the product of two such entries, as the next
    step's mat-vecs and rank-1 updates form them, overflows to inf."""
    return torch.finfo(dtype).max ** 0.5


def diverged(tensors, batch_dims: int) -> torch.Tensor | None:
    """Whether each run's entries of ``tensors`` (floating ones, each with the same ``batch_dims`` leading run
    dims) have diverged: an entry inf, NaN, or beyond :func:`divergence_bound` in magnitude; bool ``(*B,)``, or
    None when there is no such tensor. The tensors of one dtype are tested together, one concatenation and one
    comparison (checked after every learning step: per tensor it was a few small operations each)."""
    by_dtype: dict[torch.dtype, list[torch.Tensor]] = {}
    for t in tensors:
        if t.is_floating_point():
            by_dtype.setdefault(t.dtype, []).append(t.detach().flatten(batch_dims))
    out = None
    for dtype, flat in by_dtype.items():
        entries = flat[0] if len(flat) == 1 else torch.cat(flat, -1)
        bad = ~(entries.abs() <= divergence_bound(dtype)).all(-1)  # NaN compares False
        out = bad if out is None else out | bad
    return out


def any_part(parts: dict[str, torch.Tensor], batch_shape: Sequence[int]) -> torch.Tensor:
    """Whether any of :func:`diverged`'s per-part masks ``parts`` is True, per run: bool ``batch_shape``."""
    out = None
    for bad in parts.values():
        out = bad if out is None else out | bad
    return torch.zeros(tuple(batch_shape), dtype=torch.bool) if out is None else out


def adopt_runs_(module: nn.Module, selected: nn.Module, only: set[str] | None = None) -> None:
    """Make ``module`` hold the tensors of ``selected``, a ``select_runs`` copy of it (the same submodules, each
    with the chosen runs' tensors), in place: each parameter keeps its identity (an optimizer over it stays
    valid) with the selected data, the buffers and every submodule's ``batch_shape`` are the selected ones.
    ``only`` (qualified names, as ``named_parameters`` gives them) limits the tensors adopted to those."""
    pairs = zip(module.named_modules(remove_duplicate=False), selected.named_modules(remove_duplicate=False))
    for (prefix, mine), (_, theirs) in pairs:
        if mine is theirs:
            continue
        wanted = lambda name: only is None or (f"{prefix}.{name}" if prefix else name) in only  # noqa: E731
        for name, p in mine._parameters.items():
            if p is not None and wanted(name):
                p.data, p.grad = theirs._parameters[name].data, None  # a gradient of the old batch's shape goes
        mine._buffers.update({k: b for k, b in theirs._buffers.items() if wanted(k)})
        if "batch_shape" in vars(theirs):
            mine.batch_shape = theirs.batch_shape


def keep_optimizer_runs_(optimizer: torch.optim.Optimizer, index: torch.Tensor, runs: int) -> None:
    """Index the per-run entries of ``optimizer``'s state (a momentum, Adam's moments: the tensors whose leading
    dim is ``runs``) to the runs ``index``, before :func:`keep_runs_` narrows the parameters themselves."""
    for state in optimizer.state.values():
        for key, value in list(state.items()):
            if torch.is_tensor(value) and value.ndim >= 1 and value.shape[0] == runs:
                state[key] = value[index]


def keep_runs_(modules: Sequence[nn.Module], index: torch.Tensor) -> None:
    """Narrow every per-run module inside ``modules`` (those with a ``keep_runs_`` method: batched nets, and so
    the actors and MLP critics built on them, kernel critics, learned models, exploration noise) to the runs
    ``index`` (a 1-D LongTensor of their leading batch dim), in place, each once, so that every holder of them
    (a loss, a policy, an agent) sees the narrower batch: what :func:`~torchrl_kdhp.training.run_protocol` does
    when finished runs leave the batch."""
    seen: set[int] = set()

    def visit(m: nn.Module) -> None:
        if id(m) in seen:
            return
        seen.add(id(m))
        if callable(getattr(m, "keep_runs_", None)):
            m.keep_runs_(index)
            return
        for child in m.children():
            visit(child)

    for m in modules:
        visit(m)


def in_order(samples: torch.Size, step, *tensors: torch.Tensor | None) -> torch.Tensor:
    """``step`` on each sample of ``tensors`` (each ``(*samples, ...)``, or None), one after the other in
    row-major order (a time-ordered batch in time order); its results stacked as ``(*samples, ...)``.
    With no sample dims, ``step(*tensors)``."""
    if not samples:
        return step(*tensors)
    N = samples.numel()
    flat = [None if t is None else t.reshape(N, *t.shape[len(samples):]) for t in tensors]
    out = [step(*(None if t is None else t[i] for t in flat)) for i in range(N)]
    return torch.stack(out).reshape(*samples, *out[0].shape)


class BatchedMLP(nn.Module):
    """A one-hidden-layer MLP with independent weights for every element of ``batch_shape``.

    ``y = W2 act(W1 (x / input_scale) + b1) + b2``, evaluated for all runs at once with
    batched matmuls. Run ``r`` uses only ``W1[r], b1[r], W2[r], b2[r]``.

    Training: the runs are independent, so the gradient of the *summed* loss of all runs
    with respect to run ``r``'s slice is the gradient of run ``r``'s own loss. Any
    elementwise optimizer (``torch.optim.SGD``, ``Adam``, ...) on that summed loss therefore
    updates every run exactly as a separate optimizer would; no special optimizer is
    needed. Operations that couple elements (``clip_grad_norm_`` over a whole parameter)
    break this independence.

    Args:
        in_dim (int): input size.
        out_dim (int): output size.
        hidden (int): hidden units. Defaults to 5 (the paper).
        batch_shape (sequence of int): run dimensions ``B``; one net per element.
            Defaults to ``()`` (a single net).
        activation (str): ``"sigmoid"`` (1 / (1 + e^-x), the paper) or ``"tanh"``.
        init_range (float): weights and biases are drawn uniformly in
            ``[-init_range, init_range]``. Defaults to 0.5 (the paper).
        output_bias (bool): whether the output layer has a bias ``b2``. Defaults to True.
        input_scale (sequence of float, optional): length ``in_dim``, > 0; inputs are divided
            by it before the first layer. Stored as a buffer.
        dtype (torch.dtype): defaults to ``torch.float64``.
        device (torch.device, optional): parameter device.
        generator (torch.Generator or sequence of them, optional): for seeded initialisation.
            Parameters are drawn in the order W1, b1, W2, b2. A sequence gives one generator per
            run (1-D ``batch_shape``): run ``r`` then draws exactly what an unbatched net built
            with ``generator[r]`` draws, so batched and one-by-one runs start equal.

    Parameters: ``W1 (*B, hidden, in_dim)``, ``b1 (*B, hidden)``, ``W2 (*B, out_dim, hidden)``,
    ``b2 (*B, out_dim)`` or ``None``.

    Shapes: ``forward(x)`` takes ``x (*S, *B, in_dim)`` with any extra leading dims ``S``
    (e.g. many test states per run) and returns ``(*S, *B, out_dim)``.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp.nets import BatchedMLP
        >>> g = torch.Generator().manual_seed(0)
        >>> net = BatchedMLP(in_dim=4, out_dim=1, batch_shape=(3,), generator=g)
        >>> net.W1.shape, net.W2.shape
        (torch.Size([3, 5, 4]), torch.Size([3, 1, 5]))
        >>> net(torch.zeros(3, 4, dtype=torch.float64)).shape
        torch.Size([3, 1])
        >>> net(torch.zeros(10, 3, 4, dtype=torch.float64)).shape  # 10 states for each of the 3 runs
        torch.Size([10, 3, 1])
        >>> opt = torch.optim.SGD(net.parameters(), lr=0.3)
        >>> net(torch.randn(3, 4, dtype=torch.float64)).square().sum().backward()
        >>> opt.step()  # each run's slice moves by its own gradient
    """

    def __init__(
        self,
        *,
        in_dim: int,
        out_dim: int,
        hidden: int = 5,
        batch_shape: Sequence[int] = (),
        activation: str = "sigmoid",
        init_range: float = 0.5,
        output_bias: bool = True,
        input_scale: Sequence[float] | torch.Tensor | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        generator: torch.Generator | Sequence[torch.Generator] | None = None,
    ) -> None:
        super().__init__()
        self.in_dim = positive_int("in_dim", in_dim)
        self.out_dim = positive_int("out_dim", out_dim)
        self.hidden = positive_int("hidden", hidden)
        self.batch_shape = batch_shape_of("batch_shape", batch_shape)
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        self.activation = activation
        self.init_range = positive("init_range", init_range)
        self.register_buffer("input_scale", _check_input_scale(input_scale, in_dim, dtype, device))

        B = self.batch_shape

        per_run = isinstance(generator, Sequence)
        if per_run and (len(B) != 1 or len(generator) != B[0]):
            raise ValueError(
                f"generator as a sequence needs one generator per run and a 1-D batch_shape, "
                f"got {len(generator)} generators for batch_shape {tuple(B)}"
            )

        def uniform(*shape: int) -> nn.Parameter:
            if per_run:  # run r draws exactly what an unbatched net with generator[r] draws
                w = torch.stack([self._uniform(shape, dtype, device, g) for g in generator])
            else:
                w = self._uniform((*B, *shape), dtype, device, generator)
            return nn.Parameter(w)

        self.W1 = uniform(hidden, in_dim)
        self.b1 = uniform(hidden)
        self.W2 = uniform(out_dim, hidden)
        self.b2 = uniform(out_dim) if output_bias else None

    def select_runs(self, index: torch.Tensor | int) -> BatchedMLP:
        """A new net holding copies of the runs ``index`` (1-D ``batch_shape``): ``batch_shape == (len(index),)``
        for a LongTensor of runs, ``()`` for one run's int (``net[i]``)."""
        if len(self.batch_shape) != 1:
            raise ValueError(f"select_runs needs a 1-D batch_shape, got {tuple(self.batch_shape)}")
        one = isinstance(index, int)
        if one and not -self.batch_shape[0] <= index < self.batch_shape[0]:
            raise IndexError(f"run {index} is out of range for {self.batch_shape[0]} runs")
        new = copy.copy(self)
        new._parameters = {
            k: None if p is None else nn.Parameter(p.detach()[index].clone(), requires_grad=p.requires_grad)
            for k, p in self._parameters.items()
        }
        new._buffers = dict(self._buffers)
        new.batch_shape = torch.Size([]) if one else torch.Size([len(index)])
        return new

    def keep_runs_(self, index: torch.Tensor) -> None:
        """Keep only the runs ``index`` (a 1-D LongTensor), in place (the parameters keep their identity)."""
        adopt_runs_(self, self.select_runs(index))

    def varying_sizes(self):
        """``(parameter, dims)``: the runs' dims of each parameter, the sizes a compiled step takes as symbolic
        (:meth:`~torchrl_kdhp.training.OnlineLearner.varying_sizes`)."""
        runs = tuple(range(len(self.batch_shape)))
        return [(p, runs) for p in self.parameters()]

    def __getitem__(self, run: int) -> BatchedMLP:
        """Run ``run``'s net alone (``batch_shape == ()``), a copy."""
        return self.select_runs(check("run", run, integer()))

    def _uniform(self, shape, dtype, device, generator) -> torch.Tensor:
        w = torch.empty(*shape, dtype=dtype, device=device)
        return w.uniform_(-self.init_range, self.init_range, generator=generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x (*S, *B, in_dim) -> (*S, *B, out_dim)``."""
        nb = len(self.batch_shape)  # runs checked against W1's (not the Python batch_shape): compiled calls stay dynamic
        if x.ndim < nb + 1 or x.shape[-1] != self.in_dim or x.shape[x.ndim - nb - 1 : -1] != self.W1.shape[:nb]:
            raise ValueError(
                f"x must have shape (*S, {', '.join(map(str, (*self.batch_shape, self.in_dim)))}) "
                f"(*S, *batch_shape, in_dim), got {tuple(x.shape)}"
            )
        if self.input_scale is not None:
            x = x / self.input_scale
        h = torch.matmul(self.W1, x.unsqueeze(-1)).squeeze(-1) + self.b1
        h = ACTIVATIONS[self.activation](h)
        y = torch.matmul(self.W2, h.unsqueeze(-1)).squeeze(-1)
        if self.b2 is not None:
            y = y + self.b2
        return y

    def extra_repr(self) -> str:
        return (
            f"in_dim={self.in_dim}, out_dim={self.out_dim}, hidden={self.hidden}, "
            f"batch_shape={tuple(self.batch_shape)}, activation={self.activation!r}, "
            f"output_bias={self.b2 is not None}, input_scale={self.input_scale is not None}"
        )


class WrapsBatchedMLP(nn.Module):
    """Base of the modules built on one :class:`BatchedMLP` held as ``self.net``: its sizes, read through."""

    net: BatchedMLP

    @property
    def in_dim(self) -> int:
        return self.net.in_dim

    @property
    def out_dim(self) -> int:
        return self.net.out_dim

    @property
    def batch_shape(self) -> torch.Size:
        return self.net.batch_shape

    def select_runs(self, index: torch.Tensor | int):
        """A new module holding copies of the runs ``index`` (a LongTensor; an int for one run, ``batch_shape == ()``)."""
        new = copy.copy(self)
        new._modules = {**self._modules, "net": self.net.select_runs(index)}
        return new

    def __getitem__(self, run: int):
        """Run ``run`` alone (``batch_shape == ()``), a copy: e.g. one run's actor of a batched experiment."""
        return self.select_runs(check("run", run, integer()))
