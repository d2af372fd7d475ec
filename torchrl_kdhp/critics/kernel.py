"""Kernel critic of KDHP: ALD-sparsified dictionary (eqs. 9-12) and kernel RLS-TD (eqs. 13-17).

lambda(x) = sum_i alpha_i k(x, x_i) (eq. 7) over a dictionary {x_i} that grows by the
approximate-linear-dependence test. Everything is batched over ``batch_shape``
independent learners, each with its own dictionary, preallocated to ``capacity``:
unfilled slots hold zeros in the dictionary, zero rows in ``alpha``, zero rows and
columns in ``Kinv``, and a ``p0 * I`` block (zero cross terms) in ``P``. Features are
exactly zero in unfilled slots, so the updates leave that padding untouched and a new
element enters with alpha = 0 and P block p0 I (with ``growth="krls"``, Engel's exact growth instead).
``Kinv`` and ``P``, the (slots x slots) matrices, hold only their leading ``allocated`` slots, grown by
half as the dictionary fills (the same padding), so their blocks stay near-dense in memory: a batched
learning step at 100 runs took 1.2 to 1.9 times as long on capacity-padded buffers (docs/benchmarks.md).
A batch of learners runs its mat-vecs with ``Kinv`` and ``P`` and ``P``'s update on each learner's own filled
block (:mod:`torchrl_kdhp.critics.blocks`), not the batch's widest, where those kernels could be built.
Options beyond the paper's eqs.: RLS-TD(lambda) (``trace_decay``), forgetting with a bounded P.
"""
from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import torch
from torch import nn

from torchrl_kdhp.critics import blocks
from torchrl_kdhp.kernels import Kernel
from torchrl_kdhp.nets import adopt_runs_, in_order
from torchrl_kdhp.validation import (
    BOOL, NON_NEGATIVE, batch_shape_of, check, integer, number, one_of, positive, positive_int,
)

__all__ = ["KernelCritic", "in_order"]

TD_MODES = ("bootstrap", "lstd")
GROWTHS = ("zero", "krls")


def _slot_products(A: torch.Tensor, E: torch.Tensor) -> torch.Tensor:
    """``A E[j]`` for each ``j``: ``A (*B, p, n)`` and the trace ``E (*B, n, n, w)`` (slot last) give ``(*B, n, p, w)``,
    ``out[j, l, i] = sum_k A[l, k] E[j, k, i]``. Eagerly one batched matmul; compiled, ``n`` products along the slots
    (a matmul there was an external call of its own, slower than the rest of the trace's work in the step)."""
    if torch.compiler.is_compiling():
        return sum(A[..., None, :, k, None] * E[..., :, k, None, :] for k in range(E.shape[-2]))
    return A.unsqueeze(-3) @ E


def symmetric_matvec(M: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``M x`` for symmetric ``M (*B, w, w)`` (the critic's ``K^-1`` and ``P``) and ``x (*B, w)``: ``(*B, w)``.

    Eagerly a batched matmul. In a compiled step, the same product as ``x^T M`` (the sum over ``M``'s rows of
    ``x_j M[j, :]``): Inductor vectorizes that reduction along each row, where ``M @ x`` became a dot product
    per row ending in a horizontal sum of the vector lanes (measured in docs/benchmarks.md). The two sum in
    other orders, so they agree to rounding, not bitwise."""
    if torch.compiler.is_compiling():
        return (x.unsqueeze(-1) * M).sum(-2)
    return (M @ x.unsqueeze(-1)).squeeze(-1)


class KernelCritic(nn.Module):
    """Batched kernel critic: lambda(x) = sum_i alpha_i k(x, x_i), eq. (7).

    Holds, per learner, a dictionary of at most ``capacity`` points chosen by the
    ALD test (eqs. 9-12) with the incrementally updated inverse gram matrix, the
    weights ``alpha`` and the RLS matrix ``P``. Learning is closed-form: one RLS step
    towards a given target (:meth:`rls_update`) or one RLS-TD step of the DHP
    equation lambda(x_t) ~ dc/dx_t + gamma D(x_t)^T lambda(x_{t+1}) (eqs. 13-17,
    :meth:`td_update`). With ``out_dim=1`` and ``D=None`` it is the scalar HDP critic
    V(x) ~ c + gamma V(x_{t+1}).

    Buffers (``B = batch_shape``, ``d = capacity``, ``m = in_dim``, ``n = out_dim``):
    ``points (*B, d, m)`` the dictionary, padded; ``count (*B,)`` its fill (long);
    ``Kinv (*B, a, a)`` the inverse of ``K + ridge I`` over the filled slots; ``alpha (*B, d, n)``;
    ``P (*B, a, a)`` ("bootstrap") or ``(*B, a n, a n)`` ("lstd"), with ``a`` = :attr:`allocated` slots
    (at least the fill, at most ``d``; :meth:`width` grows them; beyond the fill they are the padding).

    Args:
        kernel (Kernel): a kernel of :mod:`torchrl_kdhp.kernels`; moved to ``dtype``/``device``.
        in_dim (int): state dimension m.
        out_dim (int): output dimension n (the costate lambda: n = m; HDP value: 1).
        capacity (int): the dictionary budget d; when full the dictionary stops growing
            and learning continues on the existing elements.
        ald_threshold (float): a sample enters when its ALD residual delta (eq. 12)
            exceeds it; > 0. Defaults to 1e-3.
        forgetting (float): the RLS forgetting factor mu of eqs. (15)-(17), in (0, 1].
            Defaults to 1.0.
        p0 (float): P0 = p0 I, > 0. Defaults to 1.0.
        batch_shape (sequence of int): shape of the batch of independent learners.
            Defaults to ``()``.
        td_mode (str): ``"bootstrap"`` (RLS regression of lambda(x_t) onto the target
            computed with the current weights, one d x d P shared by the n outputs) or
            ``"lstd"`` (exact recursive LSTD of the vector TD equation, unknown
            vec(alpha^T) of size d n, features k(x)^T kron I_n, P of size (d n)^2).
            Defaults to ``"bootstrap"``.
        ridge (float): added to the gram diagonal for the inverse used by the ALD
            test, >= 0. Defaults to 1e-8.
        trace_decay (float): lambda of RLS-TD(lambda), in [0, 1) (the paper's Sec. IV-A sets 0.6). 0 is
            eqs. (15)-(17), RLS-TD(0). With lambda > 0 each TD error also corrects the earlier states of the
            trajectory, as the lambda-return does: an eligibility trace, an n x n matrix per slot ``E[..., j, l, i]``
            (slot ``i`` last, so the step's loops run along the slots; held over the allocated slots),
            ``E_t = gamma lambda E_{t-1} D_{t-1}^T + U_t``,
            where ``U_t`` is ``k(x_t)^T kron I_n`` ("lstd", the recursive LSTD(lambda) of the vector TD
            equation) or the RLS gain of x_t kron I_n ("bootstrap": each sample's RLS correction applied to
            its lambda-return). Pass ``done`` to :meth:`td_update` at the end of a trajectory to clear it.
            Defaults to 0.0.
        bounded_forgetting (bool): with ``forgetting < 1``, keep trace(P) over the filled slots at most its
            prior's, ``p0`` per filled slot ("lstd": per slot and output), by scaling P down when it grows
            past it (constant-trace RLS). Exponential forgetting alone inflates P without bound in the
            directions the data does not excite (wind-up); this bounds every eigenvalue of P. Defaults to False.
        growth (str): how the weights grow with the dictionary. ``"zero"``: a new element enters with alpha = 0
            and a fresh ``p0`` block of P, the data already seen does not inform it. ``"krls"``: exact online
            growth as Engel, Mannor & Meir's kernel RLS (2004, Table 1): every step regresses on the projection
            ``a_t = K^-1 k(x_t)`` of its sample onto the dictionary (a sample that has just entered is its own
            projection), each sample keeps the projection it had when it was seen, and ``p0`` is unused. In
            "bootstrap" mode P is ``(A^T A)^-1`` over those projections and a new element's coefficient takes
            the residual of the sample that entered. In "lstd" mode P is the inverse of the LSTD(lambda) matrix
            ``sum_s z_s (a_s - gamma D_s^T a'_s)^T`` (kron I_n) over the projections, with no prior: the weights
            are exactly its solution (a new element's coefficient solves the TD equation at the sample that
            entered, the others are unchanged). With ``trace_decay > 0``, "lstd" only. Defaults to ``"zero"``.
        bounded_trace (bool): with ``trace_decay > 0``, the trace's decay through ``D^T`` may turn it but not
            grow it: per learner its norm after the decay is at most ``gamma lambda`` times its norm before, so
            ``|E| <= max |U| / (1 - gamma lambda)``. Without it, a closed loop that has become unstable
            (``|gamma lambda D| > 1``) amplifies the trace step after step (measured: 3.6 to 1,360 in 40
            steps, then alpha and the actor's weights to 1e142). Defaults to False.
        trainable (bool): hold the weights ``alpha`` as a parameter, so that gradient methods can train them
            (e.g. the critic as the value network of one of TorchRL's losses, its optimizer over
            ``critic.parameters()``); the closed-form updates work the same. False keeps ``alpha`` a buffer:
            the critic has no parameters, and an optimizer over them is an error, not a silent no-op.
            Defaults to False.
        dtype (torch.dtype): floating dtype of the buffers. Defaults to float64.
        device (torch.device, optional): device of the buffers.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp.kernels import GaussianKernel
        >>> from torchrl_kdhp.critics import KernelCritic
        >>> critic = KernelCritic(kernel=GaussianKernel(sigma=1.0), in_dim=2, out_dim=2,
        ...                       capacity=50, batch_shape=(3,))
        >>> x = torch.randn(3, 2, dtype=torch.float64)
        >>> critic.add_to_dictionary(x)
        tensor([True, True, True])
        >>> critic.size
        tensor([1, 1, 1])
        >>> x_next = 0.9 * x
        >>> td_error = critic.td_update(x, x_next, grad_cost=2 * x, gamma=0.95)
        >>> critic(x).shape
        torch.Size([3, 2])
    """

    def __init__(
        self,
        *,
        kernel: Kernel,
        in_dim: int,
        out_dim: int,
        capacity: int,
        ald_threshold: float = 1e-3,
        forgetting: float = 1.0,
        p0: float = 1.0,
        batch_shape: Sequence[int] = (),
        td_mode: str = "bootstrap",
        ridge: float = 1e-8,
        trace_decay: float = 0.0,
        bounded_forgetting: bool = False,
        growth: str = "zero",
        bounded_trace: bool = False,
        trainable: bool = False,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        if not isinstance(kernel, Kernel):
            raise TypeError(f"critic.kernel must be a torchrl_kdhp.kernels.Kernel, got {type(kernel).__name__}")
        self.in_dim = positive_int("critic.in_dim", in_dim)
        self.out_dim = positive_int("critic.out_dim", out_dim)
        self.capacity = positive_int("critic.capacity", capacity)
        self.ald_threshold = positive("critic.ald_threshold", ald_threshold)
        self.p0 = positive("critic.p0", p0)
        self.forgetting = float(check("critic.forgetting", forgetting, number(0, 1, low_open=True)))
        self.ridge = float(check("critic.ridge", ridge, NON_NEGATIVE))
        self.trace_decay = trace_decay = float(check("critic.trace_decay", trace_decay, number(0, 1, high_open=True)))
        self.bounded_forgetting = check("critic.bounded_forgetting", bounded_forgetting, BOOL)
        self.td_mode = check("critic.td_mode", td_mode, one_of(TD_MODES))
        check("critic.growth", growth, one_of(GROWTHS))
        if growth == "krls" and trace_decay > 0 and td_mode == "bootstrap":
            # the bootstrap trace holds RLS gains: the step that adds an element gives it the whole error
            # through K^-1's new column (gain 1 / delta), which a trace would carry on to later errors (it did
            # diverge: NaN within 200 steps); "lstd"'s trace holds the samples' projections instead
            raise ValueError(f"critic.growth='krls' with trace_decay = {trace_decay} needs td_mode='lstd' "
                             f"(the bootstrap trace takes trace_decay = 0 with it), got td_mode='bootstrap'")
        self.growth = growth
        self.bounded_trace = check("critic.bounded_trace", bounded_trace, BOOL)
        self.batch_shape = batch_shape_of("critic.batch_shape", batch_shape)
        if kernel.scale is not None and kernel.scale.shape[0] != in_dim:
            raise ValueError(f"kernel.scale must have length in_dim = {in_dim}, got {kernel.scale.shape[0]}")
        self.kernel = kernel.to(dtype=dtype, device=device)

        B, d, m, n = self.batch_shape, self.capacity, self.in_dim, self.out_dim
        a = min(d, self._FIRST_ALLOCATION)
        N = a if td_mode == "bootstrap" else a * n
        fkw = {"dtype": dtype, "device": device}
        self.register_buffer("points", torch.zeros(*B, d, m, **fkw))
        self.register_buffer("count", torch.zeros(B, dtype=torch.long, device=device))
        self.register_buffer("Kinv", torch.zeros(*B, a, a, **fkw))
        self.trainable = check("critic.trainable", trainable, BOOL)
        alpha = torch.zeros(*B, d, n, **fkw)
        if self.trainable:  # the same name in state_dict either way
            self.alpha = nn.Parameter(alpha)
        else:
            self.register_buffer("alpha", alpha)
        self.register_buffer("P", (p0 * torch.eye(N, **fkw)).expand(*B, N, N).clone())
        self.register_buffer("_slots", torch.arange(d, device=device), persistent=False)
        self.register_buffer("_eye_n", torch.eye(n, **fkw), persistent=False)
        self.register_buffer("_fill", torch.zeros(*B, d, **fkw), persistent=False)
        # the eligibility trace of RLS-TD(lambda): transient (cleared at each trajectory's end), not saved;
        # allocation-sized as Kinv and P (a compiled step's write of its leading block rewrites the buffer)
        trace_shape = (*B, n, n, a if trace_decay > 0 else 0)  # (output j, output l, slot i)
        self.register_buffer("trace", torch.zeros(trace_shape, **fkw), persistent=False)
        self.register_buffer("_just_added", torch.zeros(B, dtype=torch.bool, device=device), persistent=False)
        # K^-1's rank-1 update left by ``ald_step(defer=True)`` for :meth:`apply_deferred`: transient, all zero
        # between learning steps; allocation-sized as Kinv. A learner that added has a nonzero row (its v's
        # new-slot entry is -1 / sqrt(delta + ridge)), so the row says which learners are pending
        self.register_buffer("_pending_v", torch.zeros(*B, a, **fkw), persistent=False)
        self._native = blocks.available()  # the per-run block kernels (:meth:`_blocks`)

    # ------------------------------------------------------------------ views
    @property
    def size(self) -> torch.Tensor:
        """Dictionary fill per learner, LongTensor ``(*batch_shape,)``."""
        return self.count

    @property
    def dictionary(self) -> torch.Tensor:
        """The stored points: ``(size, in_dim)`` when ``batch_shape == ()``; otherwise the
        padded buffer ``(*batch_shape, capacity, in_dim)`` (rows beyond :attr:`size` are 0)."""
        if len(self.batch_shape) == 0:
            return self.points[: int(self.count)]
        return self.points

    # ------------------------------------------------------------- shape checks
    def _check(self, name: str, t: torch.Tensor, *trailing: int, samples: tuple[int, ...] = ()) -> None:
        expected = (*samples, *self.batch_shape, *trailing)
        if tuple(t.shape) != expected:
            raise ValueError(f"{name} must have shape {expected} (*S, *batch_shape, ...), got {tuple(t.shape)}")

    def _check_mask(self, mask: torch.Tensor | None, name: str = "mask", samples: tuple[int, ...] = ()) -> None:
        if mask is not None:
            self._check(name, mask, samples=samples)
            if mask.dtype != torch.bool:
                raise TypeError(f"{name} must be a bool tensor, got {mask.dtype}")

    def sample_shape(self, x: torch.Tensor) -> torch.Size:
        """The leading sample dims ``S`` of ``x (*S, *batch_shape, in_dim)``; a ``ValueError`` naming the
        expected shape if ``x`` has another."""
        nb = len(self.batch_shape)
        if x.ndim < nb + 1 or x.shape[-1] != self.in_dim or tuple(x.shape[x.ndim - 1 - nb : -1]) != self.batch_shape:
            raise ValueError(
                f"x must have shape (*S, *batch_shape, in_dim) = (*S, {tuple(self.batch_shape)}, {self.in_dim}), "
                f"got {tuple(x.shape)}"
            )
        return x.shape[: x.ndim - 1 - nb]


    # ---------------------------------------------------------------- features
    def varying_sizes(self):
        """``(buffer, dims)`` of the buffers whose sizes change while a run learns, for a compiled step to take as
        symbolic (:meth:`~torchrl_kdhp.training.OnlineLearner.varying_sizes`): the runs' dims of every per-run
        buffer, and the allocated slots of K^-1, P and the trace (they grow with the dictionary)."""
        runs = tuple(range(len(self.batch_shape)))
        nb = len(runs)
        for t in (self.points, self.count, self.alpha, self._fill, self._just_added):
            yield t, runs
        yield self.Kinv, (*runs, nb, nb + 1)
        yield self._pending_v, (*runs, nb)
        yield self.P, (*runs, nb, nb + 1)
        yield self.trace, (*runs, nb + 2)

    def _blocks(self, kinv: bool = False, pending: bool = False) -> bool:
        """Whether a step runs the per-run block kernels (:mod:`torchrl_kdhp.critics.blocks`) on ``P`` (``kinv``:
        on ``K^-1``): where they were built, for a batch of more than one learner (one learner's block is the whole
        width), float64 on the CPU, ``P`` one shared (slots x slots) matrix ("bootstrap"; ``K^-1`` in either mode),
        and not while ``torch.export`` traces or inside :func:`~torchrl_kdhp.critics.blocks.disabled` (an exported
        program cannot call them). ``pending``: ``K^-1``'s rank-1
        update (:meth:`apply_deferred`, an eager insertion), on the kernel for a single learner too: the same
        numbers as a batch's, and no gather, scatter or host sync where none is pending."""
        return (self._native and (kinv or pending or self.td_mode == "bootstrap") and (pending or self.count.numel() > 1)
                and self.Kinv.dtype == torch.float64 and self.Kinv.device.type == "cpu" and not torch.compiler.is_exporting()
                and blocks.enabled())

    def _refresh_fill(self) -> None:
        """``_fill (*B, d)``: 1.0 in the slots that hold a dictionary element, 0.0 elsewhere."""
        self._fill.copy_(self._slots < self.count.unsqueeze(-1))

    def width(self, extra: int = 0) -> int:
        """The slots any learner uses (plus ``extra``, at most capacity): the hot paths work on this
        leading block of the padded buffers, so their cost follows the fill, not the capacity. Grows
        ``Kinv``, ``P`` and the trace to hold them (:meth:`reserve`)."""
        w = min(int(self.count.max()) + extra, self.capacity)
        self.reserve(w)
        return w

    _FIRST_ALLOCATION = 64  # slots of Kinv and P at the start (Table III's single-link dictionaries end near 54)

    @property
    def allocated(self) -> int:
        """The slots ``Kinv``, ``P`` and the trace hold now (their leading block of the ``capacity``)."""
        return self.Kinv.shape[-1]

    @property
    def reps(self) -> int:
        """Rows of ``P`` per slot: 1 ("bootstrap": one P shared by the outputs) or ``out_dim`` ("lstd": theta
        index ``i n + j``). A Python constant, not ``P.shape[-1] // allocated``: in a compiled step dynamic in
        the allocation that quotient is symbolic, and its index arithmetic ran in every element of P's
        update (the compiled step at 100 runs took 1.4 times as long, measured)."""
        return 1 if self.td_mode == "bootstrap" else self.out_dim

    def reserve(self, width: int) -> None:
        """Grow ``Kinv``, ``P`` and the trace to hold more than ``width`` slots (or the capacity), by half at
        a time (rounded up to 8 slots), so that few calls grow them: the new slots get the padding (zeros in
        ``Kinv`` and the trace, ``p0 I`` in ``P``), the filled block is copied. The tensor-only calls
        (:meth:`ald_step`, :meth:`td_step`, :meth:`evaluate`) need ``width <= allocated``: :meth:`width`
        reserves its own. (A block narrower than its buffer keeps a compiled step's graph for every width: a
        block as wide as the buffer is a case of its own to dynamo, one more graph each time the fill reached
        the allocation.)"""
        a = self.allocated
        if width < a or a == self.capacity:
            return
        self._reallocate(min(self.capacity, max(int(width) + 1, -(-(a * 3 // 2) // 8) * 8)))

    def _reallocate(self, a: int) -> None:
        """``Kinv``, ``P`` and the trace of ``a`` slots, their leading block kept (or cut to ``a``), padding
        elsewhere."""
        B, reps, old = self.count.shape, self.reps, min(a, self.allocated)
        Kinv = self.Kinv.new_zeros(*B, a, a)
        Kinv[..., :old, :old] = self.Kinv[..., :old, :old]
        eye = torch.eye(a * reps, dtype=self.P.dtype, device=self.P.device)
        P = (self.p0 * eye).expand(*B, a * reps, a * reps).clone()
        P[..., : old * reps, : old * reps] = self.P[..., : old * reps, : old * reps]
        self._buffers["Kinv"], self._buffers["P"] = Kinv, P
        pending_v = self._pending_v.new_zeros(*B, a)
        pending_v[..., :old] = self._pending_v[..., :old]
        self._buffers["_pending_v"] = pending_v
        if self.trace_decay > 0:
            n = self.out_dim
            trace = self.trace.new_zeros(*B, n, n, a)
            trace[..., :old] = self.trace[..., :old]
            self._buffers["trace"] = trace

    def features(self, x: torch.Tensor, width: int | None = None) -> torch.Tensor:
        """Kernel features k(x) = [k(x, x_1), ..., k(x, x_d)], exactly 0 in unfilled slots.

        ``x (*B, in_dim) -> (*B, width)``, ``width`` the leading slots (default: capacity).
        """
        w = self.capacity if width is None else width
        return self.kernel(x.unsqueeze(-2), self.points[..., :w, :]).squeeze(-2) * self._fill[..., :w]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """lambda(x) = sum_i alpha_i k(x, x_i), eq. (7); differentiable in x.

        ``x (*S, *batch_shape, in_dim) -> (*S, *batch_shape, out_dim)``; the optional
        leading sample dims ``S`` broadcast against the learners. Padded slots contribute
        exactly 0 because their alpha rows are 0.
        """
        self.sample_shape(x)
        return self.evaluate(x, self.width())

    def evaluate(self, x: torch.Tensor, width: int) -> torch.Tensor:
        """:meth:`forward` over the leading ``width`` slots (at least the fill), without shape checks: the
        tensor-only form :meth:`forward` and a compiled learning step share."""
        w = width
        return (self.kernel(x.unsqueeze(-2), self.points[..., :w, :]) @ self.alpha[..., :w, :]).squeeze(-2)

    # --------------------------------------------------------- ALD, eqs. (9)-(12)
    def _ald(self, x: torch.Tensor, width: int) -> tuple[torch.Tensor, torch.Tensor]:
        """delta (eq. 12) and the coefficients c = K^-1 k (eq. 11) over the leading ``width`` slots,
        ``(*B,)`` and ``(*B, width)``."""
        k = self.features(x, width)  # k_{t-1}(x_t)
        if self._blocks(kinv=True):
            c = blocks.block_symv(self.Kinv, k, self.count)  # eq. (11), each learner on its own filled block
        else:
            c = symmetric_matvec(self.Kinv[..., :width, :width], k)  # eq. (11)
        delta = self.kernel.diag(x.unsqueeze(-2)).squeeze(-1) - (k * c).sum(-1)  # eq. (12)
        return delta, c

    @torch.no_grad()
    def ald_residual(self, x: torch.Tensor) -> torch.Tensor:
        """ALD residual delta (eq. 12) of ``x (*B, in_dim)`` against each dictionary: ``(*B,)``."""
        self._check("x", x, self.in_dim)
        return self._ald(x, self.width())[0]

    @torch.no_grad()
    def add_to_dictionary(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """ALD test of one sample per learner (eqs. 9-12, Steps 2-3); adds it where delta > ald_threshold.

        An empty dictionary accepts its first sample; a full one accepts nothing.
        K^-1 is updated by the Schur complement in O(d^2). Leading sample dims ``S`` are tested one
        sample after the other, in row-major order (each sees the dictionary the ones before it left).

        Args:
            x (torch.Tensor): ``(*S, *batch_shape, in_dim)``.
            mask (torch.Tensor, optional): bool ``(*S, *batch_shape)``; False learners are unchanged.

        Returns:
            bool ``(*S, *batch_shape)``: which learners added their sample.
        """
        S = self.sample_shape(x)
        self._check_mask(mask, samples=S)
        if S.numel() <= 1:
            return in_order(S, self._add_one, x, mask)
        # A sample's residual against a dictionary can only shrink as the dictionary grows (the posterior
        # variance of a Gaussian process with noise ``ridge``), so the samples that fail the test against the
        # current one fail it later too: only the others are tested in turn, giving the sequential result (but
        # for a residual within rounding of the threshold, whose batched and one-sample sums may round apart).
        N, nb, w = S.numel(), len(self.batch_shape), self.width()
        xs = x.reshape(N, *self.batch_shape, self.in_dim)
        k = self.kernel(xs.movedim(0, nb), self.points[..., :w, :]) * self._fill[..., :w].unsqueeze(-2)  # (*B, N, w)
        c = k @ self.Kinv[..., :w, :w]  # K^-1 is symmetric: the rows are eq. (11)'s coefficients
        delta = (self.kernel.diag(xs.movedim(0, nb)) - (k * c).sum(-1)).movedim(-1, 0)  # (N, *B)
        candidate = self._ald_accepts(delta, None if mask is None else mask.reshape(N, *self.batch_shape))
        added = torch.zeros_like(candidate)
        for i in candidate.reshape(N, -1).any(-1).nonzero().flatten().tolist():
            added[i] = self._add_one(xs[i], candidate[i])
        return added.reshape(*S, *self.batch_shape)

    def _add_one(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        w = self.width(extra=1)  # the filled block and the one new slot it may take
        delta, c = self._ald(x, w)
        added = self._ald_accepts(delta, mask)
        if not bool(added.any()):
            return added
        self._ald_insert(x, delta, c, added)
        return added

    def ald_step(self, x: torch.Tensor, width: int, mask: torch.Tensor | None = None, defer: bool = False) -> torch.Tensor:
        """:meth:`add_to_dictionary` over the leading ``width`` slots (at least the fill + 1, or the capacity),
        without shape checks or a data-dependent branch: the tensor-only form a compiled learning step
        uses (a learner that adds nothing leaves its buffers bitwise unchanged).

        ``defer``: leave K^-1's rank-1 update to :meth:`apply_deferred` (call it after this step, before the
        next ALD test), which applies it to the learners that added an element only, so that a compiled step
        does not rewrite every learner's K^-1 on every step (on most steps no learner adds). The dictionary,
        the fill and ``alpha``'s padding are updated here, so a ``td_step`` between the two sees the new
        element; with ``growth="zero"`` only, whose TD step does not read K^-1 (a ``ValueError`` otherwise)."""
        if defer and self.growth != "zero":
            raise ValueError(f"ald_step(defer=True) needs growth='zero' (the 'krls' TD step reads K^-1), got {self.growth!r}")
        delta, c = self._ald(x, width)
        added = self._ald_accepts(delta, mask)
        self._ald_insert(x, delta, c, added, defer=defer)
        return added

    @torch.no_grad()
    def apply_deferred(self) -> None:
        """Apply the K^-1 update a deferred :meth:`ald_step` left, to the learners that added an element (the same
        rank-1 update as :meth:`add_to_dictionary`'s: where the block kernels run, one native pass over those
        learners' blocks, for a batch or a single learner; otherwise an eager gather, the update and a scatter, a
        host sync); a no-op when none is pending."""
        if self._blocks(pending=True):
            blocks.block_add_pending_(self.Kinv, self._pending_v, self.count)
            return
        a = self.allocated
        K, V = self.Kinv.view(-1, a, a), self._pending_v.view(-1, a)
        runs = V.ne(0).any(-1).nonzero().squeeze(-1)
        if runs.numel() == 0:
            return
        w = int(self.count.max())  # a pending v is zero beyond its new element's slot, < count
        v = V[runs, :w]
        K[runs, :w, :w] = K[runs, :w, :w].addcmul_(v.unsqueeze(-1), v.unsqueeze(-2))
        V[runs] = 0.0

    def applies_pending_in_step(self) -> bool:
        """Whether a step that deferred ``K^-1``'s update (``ald_step(defer=True)``) applies it itself with
        :meth:`apply_deferred` at its end: where the block kernel runs (an op a compiled step calls from its graph,
        touching only the learners that added, with no host sync); elsewhere the eager update is left until after
        the step (a compiled step would trace it as a rewrite of every learner's ``K^-1``)."""
        return self._blocks(pending=True)

    def _ald_accepts(self, delta: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        added = ((delta > self.ald_threshold) | (self.count == 0)) & (self.count < self.capacity)
        return added if mask is None else added & mask

    def _ald_insert(self, x: torch.Tensor, delta: torch.Tensor, c: torch.Tensor, added: torch.Tensor, defer: bool = False) -> None:
        """Write ``x`` into the next slot of the learners where ``added``, updating ``K^-1`` (eqs. 9-12; with
        ``defer``, its update kept for :meth:`apply_deferred`)."""
        w = c.shape[-1]
        # inverse of [[K, k], [k^T, k_tt + ridge]]: K^-1 += v v^T / s, v = c - e_new, s = delta + ridge
        new_slot = self._slots[:w] == self.count.unsqueeze(-1)  # (*B, w)
        v = c - new_slot.to(c.dtype)
        v = torch.where(added.unsqueeze(-1), v * (delta + self.ridge).rsqrt().unsqueeze(-1), 0.0)
        if defer:
            self._pending_v[..., :w].copy_(v)
        elif self._blocks(pending=True) and not torch.compiler.is_compiling():  # apply_deferred's kernel: the same numbers
            blocks.block_add_pending_(self.Kinv, v.contiguous(), self.count + 1)  # v (a temporary) left zero
        else:
            self.Kinv[..., :w, :w].addcmul_(v.unsqueeze(-1), v.unsqueeze(-2))
        write = (new_slot & added.unsqueeze(-1)).unsqueeze(-1)
        points = self.points[..., :w, :]
        points.copy_(torch.where(write, x.unsqueeze(-2), points))
        if self.growth == "krls":  # Engel: the new element's own projection is e_new
            if self.td_mode == "bootstrap":  # P's new diagonal 1 ("lstd": its new block, at the next step)
                Pdiag = self.P[..., :w, :w].diagonal(dim1=-2, dim2=-1)
                Pdiag.copy_(torch.where(write.squeeze(-1), 1.0, Pdiag))
            self._just_added.copy_(added)
        self.count += added
        self._refresh_fill()

    @torch.no_grad()
    def build_dictionary(self, samples: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Offline ALD sparsification over a sample set (the paper's Steps 1-4).

        Args:
            samples (torch.Tensor): ``(*batch_shape, N, in_dim)``, tested in order.
            mask (torch.Tensor, optional): bool ``(*batch_shape,)``; False learners are unchanged.

        Returns:
            LongTensor ``(*batch_shape,)``: how many samples each learner added.
        """
        self._check("samples", samples, samples.shape[-2] if samples.ndim >= 2 else -1, self.in_dim)
        n_added = torch.zeros_like(self.count)
        for t in range(samples.shape[-2]):
            n_added += self.add_to_dictionary(samples[..., t, :], mask)
        self._just_added.zero_()  # "krls" growth: these samples are not regressed on
        return n_added

    # ----------------------------------------------------- RLS / RLS-TD, eqs. (15)-(17)
    def _forget(self, mask: torch.Tensor | None, width: int, minus: torch.Tensor | None = None) -> None:
        """P /= mu on the filled block only, so the unfilled p0 I padding is not inflated; on the leading
        ``width`` slots (at least the fill: beyond it P is p0 I with no coupling, which this leaves alone).
        ``minus``: ``v (*B, width)``, eq. (17)'s ``P -= v v^T`` first, in the same write of P.

        Each filled row of P is divided by mu, every other row by 1: an unfilled slot's row is 0 but for its
        p0 on the diagonal (the updates' vectors are exactly 0 there), so this is the filled block divided
        and the padding kept, exactly, without a diagonal mask in the pass over P (the masked write made the
        compiled P update 1.5 to 3 times as long, measured). Compiled, the new block is computed out of place
        and written once (in-place updates of P's diagonal view made a compiled step copy all of P several
        times: 126 ms a step at 100 runs, measured; an in-place rank-1 update before it, 16 ms instead of
        5 ms at 100 runs and 146 slots); eagerly, P is updated and divided in place."""
        reps = self.reps
        P = self.P[..., : width * reps, : width * reps]
        if self._blocks():  # each run's own block, in one pass: the same arithmetic as the dense code below
            if minus is None and self.forgetting == 1.0:
                return
            filled, rows = self._forget_rows(mask, width)  # rows all 1 without forgetting
            bounded = self.bounded_forgetting and self.forgetting != 1.0
            shrink = self._shrink(P, minus, rows, mask, filled) if bounded else torch.ones_like(filled[..., 0])
            n = self.count if mask is None else torch.where(mask, self.count, 0)
            blocks.block_rank1_scale_(self.P, torch.zeros_like(rows) if minus is None else minus, rows, shrink, n)
            return
        in_place = not self.bounded_forgetting and not torch.compiler.is_compiling()
        if minus is not None and (in_place or self.forgetting == 1.0):
            P.addcmul_(minus.unsqueeze(-1), minus.unsqueeze(-2), value=-1.0)
            minus = None
        if self.forgetting == 1.0:
            return
        filled, rows = self._forget_rows(mask, width)
        rows = rows.unsqueeze(-1)  # (*B, N, 1)
        if in_place:
            P.div_(rows)
            return
        base = P if minus is None else torch.addcmul(P, minus.unsqueeze(-1), minus.unsqueeze(-2), value=-1.0)
        new = base / rows
        if self.bounded_forgetting:  # constant-trace RLS: trace(P) over the filled slots <= p0 per slot
            B = self.count.shape  # the batch from a tensor: a compiled step stays dynamic in it
            shrink = self._shrink(P, minus, rows.squeeze(-1), mask, filled)
            new = new * torch.where(filled > 0, shrink.view(*B, 1), 1.0).unsqueeze(-1)  # the padding keeps p0
        P.copy_(new)

    def _forget_rows(self, mask: torch.Tensor | None, width: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(filled, rows)``, each ``(*B, N)`` over the leading ``width`` slots' ``N`` rows of P: 1.0 where the slot
        is filled, and the row's divisor, mu where filled and learning, 1 elsewhere (all 1 at mu = 1)."""
        filled = self._fill[..., :width]
        if self.reps > 1:
            filled = filled.repeat_interleave(self.reps, dim=-1)
        learning = filled > 0 if mask is None else (filled > 0) & mask.unsqueeze(-1)
        return filled, torch.where(learning, torch.full_like(filled, self.forgetting), 1.0)

    def _shrink(self, P: torch.Tensor, minus: torch.Tensor | None, rows: torch.Tensor, mask: torch.Tensor | None,
                filled: torch.Tensor) -> torch.Tensor:
        """Bounded forgetting's scale of each learner's filled block, ``(*B,)``: trace(P) over the filled slots after
        the update, ``((P - v v^T) / rows)``'s diagonal (``P``, ``minus = v``, ``rows`` and ``filled`` of
        :meth:`_forget_rows` over the same leading slots), brought down to at most ``p0`` per filled slot; 1 where it
        is below, or not learning. Summed from P's diagonal by the same arithmetic as the update's (a compiled step
        then makes one pass over P; it computed the new block, summed its diagonal, then scaled it: three)."""
        budget = self.p0 * filled.sum(-1)
        diag = P.diagonal(dim1=-2, dim2=-1)
        if minus is not None:
            diag = torch.addcmul(diag, minus, minus, value=-1.0)
        total = (diag / rows * filled).sum(-1)
        over = total > budget if mask is None else (total > budget) & mask
        return torch.where(over, budget / total.clamp_min(torch.finfo(total.dtype).tiny), 1.0)

    def _shared_rls_step(self, phi: torch.Tensor, err: torch.Tensor, mask: torch.Tensor | None,
                         traced: bool = True) -> torch.Tensor | None:
        """RLS with one d x d P shared by the n outputs (eqs. 15-17 with D = 0), then the forgetting, on the
        leading ``phi.shape[-1]`` slots (the rest of P and alpha is untouched padding). Returns the eligibility
        trace with this step's gains (:meth:`_eligibility`; None at ``trace_decay = 0``, or not ``traced``: a plain
        RLS step, :meth:`rls_update`'s, has no trace), for :meth:`_decay_trace`."""
        w = phi.shape[-1]
        P, alpha = self.P[..., :w, :w], self.alpha[..., :w, :]
        fused = self.growth != "krls" and self._blocks()
        if self.growth == "krls":
            g, v = self._krls_gain(phi, P)
        elif fused:  # eqs. (15) and (17) and the forgetting on each run's own block, in one pass over it
            n = self.count if mask is None else torch.where(mask, self.count, 0)  # 0: P kept, gain 0
            bound = self.p0 if self.bounded_forgetting and self.forgetting != 1.0 else math.inf
            g, v = blocks.block_rls_(self.P, phi, n, self.forgetting, bound), None
        else:
            Pphi = symmetric_matvec(P, phi)  # P_t k(x_t)
            denom = self.forgetting + (phi * Pphi).sum(-1)  # eq. (15) denominator
            v = Pphi * denom.rsqrt().unsqueeze(-1)  # P k k^T P / denom = v v^T, kept exactly symmetric
            g = Pphi / denom.unsqueeze(-1)  # eq. (15) gain
        if mask is not None:
            if not fused:
                v = torch.where(mask.unsqueeze(-1), v, 0.0)
                g = torch.where(mask.unsqueeze(-1), g, 0.0)
            err = torch.where(mask.unsqueeze(-1), err, 0.0)
        E = None
        if self.trace_decay == 0 or not traced:
            alpha.add_(g.unsqueeze(-1) * err.unsqueeze(-2))  # eq. (16)
        else:  # RLS-TD(lambda): the gain kron I_n enters the trace, alpha_i += E_i err
            E = self._eligibility(g)
            alpha.add_(_slot_products(err.unsqueeze(-2), E).squeeze(-2).mT)  # alpha_i += E_i err
        if not fused:
            self._forget(mask, w, minus=v)  # eq. (17) (eagerly in place: no (w, w) temporary), then P /= mu
        return E

    def _newest_slot(self, w: int) -> torch.Tensor:
        """bool ``(*B, w)``: the slot of each learner's newest dictionary element (its last filled one)."""
        return self._slots[:w] == (self.count - 1).unsqueeze(-1)

    def _krls_gain(self, phi: torch.Tensor, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Engel's KRLS step (Engel, Mannor & Meir 2004, Table 1) on the leading ``w`` slots: the gain ``g``
        with ``alpha += g err^T`` and the ``v`` with ``P -= v v^T``.

        ``P = (A^T A)^-1`` over the projections ``a_s = K^-1 k(x_s)`` of the samples seen. A sample the ALD
        test has just added (:meth:`add_to_dictionary`) is its own projection ``e_new``: its coefficient
        takes the whole error through ``K^-1``'s new column, ``g = K^-1 e_new`` (alpha_old -= a_old err /
        delta, alpha_new = err / delta), and P gains a unit diagonal entry with no coupling (done at the
        insertion). Any other sample: ``q = P a / (mu + a^T P a)``, ``g = K^-1 q``, ``P -= P a a^T P / (mu +
        a^T P a)``.
        """
        w = phi.shape[-1]
        Kinv = self.Kinv[..., :w, :w]
        a = (Kinv @ phi.unsqueeze(-1)).squeeze(-1)  # eq. (11): the projection of x_t
        Pa = (P @ a.unsqueeze(-1)).squeeze(-1)
        denom = self.forgetting + (a * Pa).sum(-1)
        q = Pa / denom.unsqueeze(-1)
        v = Pa * denom.rsqrt().unsqueeze(-1)
        new_column = self._newest_slot(w).to(phi.dtype)
        added = self._just_added.unsqueeze(-1)
        g = (Kinv @ torch.where(added, new_column, q).unsqueeze(-1)).squeeze(-1)
        v = torch.where(added, 0.0, v)
        self._just_added.zero_()  # after its last use: ``added`` is a view of it
        return g, v

    def _lstd_step(
        self, phi: torch.Tensor, phi_next: torch.Tensor | None, D: torch.Tensor | None, gamma: float,
        err: torch.Tensor, mask: torch.Tensor | None,
    ) -> torch.Tensor | None:
        """Exact recursive LSTD of the vector TD equation, rank-n Woodbury update of P = A^-1; returns the
        eligibility trace with this step's features (None without ``phi_next``, or at ``trace_decay = 0``).

        theta = vec(alpha^T) (slot-major, index i n + j for slot i, output j), features
        Phi(x) = k(x)^T kron I_n (n x dn), V^T = Phi(x) - gamma D^T Phi(x'). Runs on the leading
        ``w = phi.shape[-1]`` slots, the block ``P[:w n, :w n]``: an unfilled slot's features are 0,
        so its rows and columns of P stay p0 I with no coupling and the update leaves them alone.
        """
        n, w = self.out_dim, phi.shape[-1]
        N, B = w * n, self.count.shape  # the batch from a tensor: a compiled step stays dynamic in it
        block = self.P[..., :N, :N]
        P = block.contiguous()  # one copy in and one out: the matmuls below then run on dense blocks
        krls = self.growth == "krls"
        if krls:  # the step regresses on the projections onto the dictionary; the new element's is e_new
            Kinv = self.Kinv[..., :w, :w]
            new_slot = self._newest_slot(w)
            added = self._just_added.clone()
            phi = torch.where(added.unsqueeze(-1), new_slot.to(phi.dtype), (Kinv @ phi.unsqueeze(-1)).squeeze(-1))
            if phi_next is not None:
                phi_next = (Kinv @ phi_next.unsqueeze(-1)).squeeze(-1)
            self._just_added.zero_()
        # Phi^T[(i, j), l] = k_i(x) delta_jl; V^T[l, (i, j)] = k_i(x) delta_lj - gamma k_i(x') D[j, l]
        PhiT = (phi.unsqueeze(-1).unsqueeze(-1) * self._eye_n).reshape(*B, N, n)
        Vt = phi.unsqueeze(-2).unsqueeze(-1) * self._eye_n.unsqueeze(-2)  # (*B, n, w, n)
        if phi_next is not None:
            Dt = self._eye_n if D is None else D.mT.unsqueeze(-2)
            Vt = Vt - gamma * phi_next.unsqueeze(-2).unsqueeze(-1) * Dt
        Vt = Vt.reshape(*B, n, N)
        E = None
        if phi_next is not None and self.trace_decay > 0:  # RLS-TD(lambda): the trace of the features takes their place in the gain
            E = self._eligibility(phi if mask is None else torch.where(mask.unsqueeze(-1), phi, 0.0))
            PhiT = E.permute(*range(len(B)), -1, -3, -2).reshape(*B, N, n)  # slot-major rows (i, j), as theta
        elif phi_next is not None and mask is not None:
            PhiT = torch.where(mask.view(*B, 1, 1), PhiT, 0.0)
        PU = P @ PhiT  # (*B, N, n)
        S = self.forgetting * self._eye_n + Vt @ PU  # eq. (15) denominator, n x n
        Gt = torch.linalg.solve(S.mT, PU.mT)  # gain G^T = (P U S^-1)^T, (n, N)
        if mask is not None:
            Gt = torch.where(mask.view(*B, 1, 1), Gt, 0.0)
            Vt = torch.where(mask.view(*B, 1, 1), Vt, 0.0)
            err = torch.where(mask.unsqueeze(-1), err, 0.0)
        VtP = Vt @ P
        if krls:
            Gt, grown = self._krls_lstd_growth(P, PU, Vt, VtP, Gt, new_slot, added)
        step = (err.unsqueeze(-2) @ Gt).view(*B, w, n)  # eq. (16): theta += G err
        self.alpha[..., :w, :].add_(Kinv @ step if krls else step)  # "krls": theta holds K alpha
        P.view(-1, N, N).baddbmm_(Gt.mT.reshape(-1, N, n), VtP.reshape(-1, n, N), alpha=-1.0)  # eq. (17)
        block.copy_(torch.where(added.view(*B, 1, 1), grown, P) if krls else P)
        return E

    def _krls_lstd_growth(
        self, P: torch.Tensor, PU: torch.Tensor, Vt: torch.Tensor, VtP: torch.Tensor, Gt: torch.Tensor,
        new_slot: torch.Tensor, added: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """"lstd" with "krls" growth: the gain ``G^T (n, N)`` and the new ``P`` of a learner whose sample has just
        entered the dictionary (its other learners' gain unchanged; the caller picks their P), from the step's
        products ``PU = P z``, ``V^T`` and ``V^T P`` over the leading ``w`` slots (the new slot's block of P the
        prior's ``p0 I``, no cross terms).

        With the new slot last, z its trace (``z_new = I_n``: the sample is its own projection and the slot
        held nothing before), ``V^T = [V_o^T, C]``, ``C = I - gamma D^T a'_new``, the old matrix ``M = P^-1``
        becomes ``M' = [[mu M + z_o V_o^T, z_o C], [V_o^T, C]] = [[I, z_o], [0, I]] [[mu M, 0], [V_o^T, C]]``, so
        ``P' = [[P, -P z_o], [-C^-1 V_o^T P, C^-1 (V_o^T P z_o + mu I)]] / mu`` (the caller's forgetting step
        divides by mu) and ``theta' = P' b'`` keeps the old weights and gives the new slot ``C^-1 err``."""
        n, (*B, N, _) = self.out_dim, P.shape
        w = N // n
        e = new_slot.to(P.dtype)  # (*B, w)
        old = 1.0 - e.repeat_interleave(n, dim=-1)  # (*B, N): 0 on the new slot's n rows
        C = (Vt.view(*B, n, w, n) * e[..., None, :, None]).sum(-2)  # (*B, n, n): V^T's block at the new slot
        Cinv = torch.linalg.inv(torch.where(added.view(*B, 1, 1), C, self._eye_n))  # the others' C unused
        PU_o, VtP_o = PU * old.unsqueeze(-1), VtP * old.unsqueeze(-2)
        corner = Cinv @ ((Vt * old.unsqueeze(-2)) @ PU_o + self.forgetting * self._eye_n)  # (*B, n, n)
        rows, cols = e[..., :, None, None, None], e[..., None, None, :, None]  # the new slot as rows, as columns
        grown = (P * old.unsqueeze(-1) * old.unsqueeze(-2)
                 - (PU_o.view(*B, w, n, 1, n) * cols).reshape(*B, N, N)  # -P z_o in the new slot's columns
                 - (rows * (Cinv @ VtP_o).view(*B, 1, n, w, n)).reshape(*B, N, N)  # -C^-1 V_o^T P in its rows
                 + (rows * cols * corner.view(*B, 1, n, 1, n)).reshape(*B, N, N))
        Gt_new = (Cinv.mT.unsqueeze(-2) * e[..., None, :, None]).reshape(*B, n, N)  # G = e_new kron C^-1
        return torch.where(added.view(*B, 1, 1), Gt_new, Gt), grown

    @torch.no_grad()
    def rls_update(
        self, x: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None, *, block: bool = False
    ) -> torch.Tensor:
        """One RLS step of lambda(x) towards ``target`` on the current dictionary.

        In "lstd" mode the same step runs on the (d n)^2 P (P kron I_n while only this
        method is used), so both modes give the same weights. Leading sample dims ``S`` are one RLS step
        each, in row-major order: with ``forgetting = 1`` the weights after them are the regularized
        least-squares fit to all of them, whatever their order.

        Args:
            x (torch.Tensor): ``(*S, *batch_shape, in_dim)``.
            target (torch.Tensor): ``(*S, *batch_shape, out_dim)``.
            mask (torch.Tensor, optional): bool ``(*S, *batch_shape)``; False samples are not learned (a
                learner with none is unchanged).
            block (bool): learn the samples ``S`` as one block, a rank-``N`` Woodbury step of eqs. (15)-(17)
                (chunked, a few batched matrix products instead of a Python loop over samples), for a minibatch
                or a replay sample. The forgetting factor then applies once per call: the block weighs as one
                step's data, ``P_new^-1 = mu P^-1 + Phi^T Phi``. With ``forgetting = 1`` the result is the
                sequential one (the least-squares fit is the same), up to rounding. ``td_mode="bootstrap"``,
                ``growth="zero"`` and ``trace_decay = 0`` only. Defaults to False.

        Returns:
            ``(*S, *batch_shape, out_dim)``: the error target - lambda(x) before each update (before the
            block, with ``block=True``).
        """
        S = self.sample_shape(x)
        self._check("target", target, self.out_dim, samples=S)
        self._check_mask(mask, samples=S)
        if check("block", block, BOOL):
            return self._rls_block(x, target, mask, S)
        return in_order(S, self._rls_one, x, target, mask)

    _BLOCK_CHUNK = 256  # samples per Woodbury step of a block update: an (N, N) Cholesky factor each

    def _rls_block(self, x: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None, S: torch.Size) -> torch.Tensor:
        """:meth:`rls_update` with ``block=True``: forgetting once (``P / mu`` on the filled block), then the
        samples in chunks, each ``P -= Z^T Z``, ``Z = L^-1 Phi P``, ``L L^T = I + Phi P Phi^T`` (exactly
        symmetric), ``alpha += P Phi^T (L L^T)^-1 err``: eq. (17)'s and (16)'s block forms."""
        for name, value, allowed in (("td_mode", self.td_mode, "bootstrap"), ("growth", self.growth, "zero"),
                                     ("trace_decay", self.trace_decay, 0.0)):  # fmt: skip
            if value != allowed:
                raise ValueError(f"a block update needs critic.{name} = {allowed!r}, got {value!r}")
        B, nb, N, w = self.batch_shape, len(self.batch_shape), S.numel(), self.width()
        xs = x.reshape(N, *B, self.in_dim).movedim(0, nb)  # (*B, N, m)
        phi = self.kernel(xs, self.points[..., :w, :]) * self._fill[..., :w].unsqueeze(-2)  # (*B, N, w)
        y = target.reshape(N, *B, self.out_dim).movedim(0, nb)  # (*B, N, n)
        err = y - phi @ self.alpha[..., :w, :]
        learner = None
        if mask is not None:
            keep = mask.reshape(N, *B).movedim(0, nb).unsqueeze(-1)
            phi, learner = torch.where(keep, phi, 0.0), keep.squeeze(-1).any(-1)  # a zero row teaches nothing
        self._forget(learner, w)
        P, alpha = self.P[..., :w, :w], self.alpha[..., :w, :]
        eye = torch.eye(min(N, self._BLOCK_CHUNK), dtype=phi.dtype, device=phi.device)
        for lo in range(0, N, self._BLOCK_CHUNK):
            Phi, yc = phi[..., lo : lo + self._BLOCK_CHUNK, :], y[..., lo : lo + self._BLOCK_CHUNK, :]
            e = yc - Phi @ alpha  # the error against the weights the chunks before left
            PhiP = Phi @ P  # (*B, c, w)
            c = Phi.shape[-2]
            L = torch.linalg.cholesky(eye[:c, :c] + PhiP @ Phi.mT)
            alpha.add_(PhiP.mT @ torch.cholesky_solve(e, L))
            Z = torch.linalg.solve_triangular(L, PhiP, upper=False)
            P.sub_(Z.mT @ Z)
        return err.movedim(nb, 0).reshape(*S, *B, self.out_dim)

    def _rls_one(self, x: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        w = self.width()
        phi = self.features(x, w)
        err = target - (phi.unsqueeze(-2) @ self.alpha[..., :w, :]).squeeze(-2)
        if self.td_mode == "bootstrap":
            self._shared_rls_step(phi, err, mask, traced=False)  # its forgetting included; no trace, as "lstd"'s
        else:
            self._lstd_step(phi, None, None, 0.0, err, mask)
            self._forget(mask, w)
        return err

    @torch.no_grad()
    def td_update(
        self,
        x: torch.Tensor,
        x_next: torch.Tensor,
        grad_cost: torch.Tensor,
        D: torch.Tensor | None = None,
        gamma: float = 0.95,
        mask: torch.Tensor | None = None,
        done: torch.Tensor | None = None,
        terminal: torch.Tensor | None = None,
        *,
        block: bool = False,
        lam_next: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """One kernel RLS-TD step of lambda(x_t) ~ dc/dx_t + gamma D^T lambda(x_{t+1}), eqs. (13)-(17).

        Leading sample dims ``S`` are one step each, in row-major order, so a time-ordered batch (a
        trajectory ``(T, *batch_shape, ...)``) is learned as it was lived, traces included. A shuffled replay
        sample is learned in the order given: each step bootstraps on the weights the steps before it left,
        so its result depends on that order (the least-squares fixed point it moves towards does not).

        Args:
            x (torch.Tensor): x_t, ``(*S, *batch_shape, in_dim)``.
            x_next (torch.Tensor): x_{t+1}, ``(*S, *batch_shape, in_dim)``.
            grad_cost (torch.Tensor): the total derivative dc/dx_t, ``(*S, *batch_shape, out_dim)``
                (the cost itself for an HDP critic with out_dim = 1).
            D (torch.Tensor, optional): the total derivative dx_{t+1}/dx_t of eq. (14),
                ``(*S, *batch_shape, out_dim, out_dim)``; None means identity.
            gamma (float): discount. Defaults to 0.95.
            mask (torch.Tensor, optional): bool ``(*S, *batch_shape)``; False learners are unchanged.
            done (torch.Tensor, optional): bool ``(*S, *batch_shape)``: the trajectory ends with this
                transition (a failure or a time limit); the eligibility trace (``trace_decay > 0``) is cleared
                after the step. The target itself is still bootstrapped (see ``terminal``).
            terminal (torch.Tensor, optional): bool ``(*S, *batch_shape)``: x_{t+1} is terminal, it has no
                cost-to-go: the target is ``grad_cost`` alone. The paper's protocol passes none: its limits
                end a trial, not the dynamics, so the cost-to-go past them is the model's.
            block (bool): the samples ``S`` as one minibatch: every target is computed with the weights before
                the step (as a target network would), then one block RLS step towards them
                (:meth:`rls_update` with ``block=True``, whose conditions apply). Defaults to False.
            lam_next (torch.Tensor, optional): ``(*S, *batch_shape, out_dim)``, the costate at x_{t+1} the target
                bootstraps on in place of this critic's own lambda(x_{t+1}) (0 where ``terminal``): e.g. one
                expanded through a model (:class:`~torchrl_kdhp.objectives.KDHPLoss`'s ``target_horizon``).
                ``td_mode="bootstrap"`` only (LSTD's step needs the features of x_{t+1}).

        Returns:
            ``(*S, *batch_shape, out_dim)``: the TD residual grad_cost + gamma D^T lambda(x_{t+1})
            - lambda(x_t) before each update (``lam_next`` in place of lambda(x_{t+1}) where given).
        """
        S = self.sample_shape(x)
        self._check("x_next", x_next, self.in_dim, samples=S)
        self._check("grad_cost", grad_cost, self.out_dim, samples=S)
        if D is not None:
            self._check("D", D, self.out_dim, self.out_dim, samples=S)
        self._check_mask(mask, samples=S)
        self._check_mask(done, "done", samples=S)
        self._check_mask(terminal, "terminal", samples=S)
        if lam_next is not None:
            self._check("lam_next", lam_next, self.out_dim, samples=S)
            if self.td_mode != "bootstrap":
                raise ValueError(f"lam_next needs td_mode='bootstrap' (LSTD's step needs the features of x_next), "
                                 f"got td_mode={self.td_mode!r}")  # fmt: skip
        if check("block", block, BOOL):
            lam_next = self(x_next) if lam_next is None else lam_next
            if terminal is not None:
                lam_next = torch.where(terminal.unsqueeze(-1), 0.0, lam_next)
            back = lam_next if D is None else (lam_next.unsqueeze(-2) @ D).squeeze(-2)
            return self.rls_update(x, grad_cost + gamma * back, mask, block=True)  # its error: target - lambda(x)

        def step(x, x_next, grad_cost, D, mask, done, terminal, lam_next):
            return self.td_step(x, x_next, grad_cost, D, gamma, mask, self.width(), done, terminal, lam_next)

        return in_order(S, step, x, x_next, grad_cost, D, mask, done, terminal, lam_next)

    def td_step(
        self, x: torch.Tensor, x_next: torch.Tensor, grad_cost: torch.Tensor, D: torch.Tensor | None,
        gamma: float, mask: torch.Tensor | None, width: int, done: torch.Tensor | None = None,
        terminal: torch.Tensor | None = None, lam_next: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """:meth:`td_update` of one sample over the leading ``width`` slots (at least the fill), without shape
        checks: the tensor-only form a compiled learning step uses. Slots beyond the fill have zero features,
        so a wider block gives the same update. ``lam_next (*B, out_dim)``: the costate at x_{t+1} to bootstrap on
        instead of this critic's (``td_mode="bootstrap"``)."""
        w = width
        both = self.kernel(torch.stack((x, x_next), -2), self.points[..., :w, :]) * self._fill[..., :w].unsqueeze(-2)
        phi, phi_next = both.unbind(-2)
        if terminal is not None:  # no cost-to-go past a terminal state: lambda(x_{t+1}) and its features are 0
            phi_next = torch.where(terminal.unsqueeze(-1), 0.0, phi_next)
        alpha = self.alpha[..., :w, :]
        lam = (phi.unsqueeze(-2) @ alpha).squeeze(-2)
        if lam_next is None:
            lam_next = phi_next.unsqueeze(-2) @ alpha  # (*B, 1, n)
        else:  # given: zero past a terminal state, as the features give it
            lam_next = (lam_next if terminal is None else torch.where(terminal.unsqueeze(-1), 0.0, lam_next)).unsqueeze(-2)
        back = lam_next.squeeze(-2) if D is None else (lam_next @ D).squeeze(-2)  # D^T lambda(x_{t+1})
        err = grad_cost + gamma * back - lam  # eq. (16) residual
        if self.td_mode == "bootstrap":
            E = self._shared_rls_step(phi, err, mask)  # its forgetting included
        else:
            E = self._lstd_step(phi, phi_next, D, gamma, err, mask)
            self._forget(mask, w)
        if E is not None:
            self._decay_trace(E, D, gamma, mask, done)
        return err

    def _decay_trace(self, E: torch.Tensor, D: torch.Tensor | None, gamma: float, mask: torch.Tensor | None,
                     done: torch.Tensor | None) -> None:
        """The trace for the next step, ``gamma lambda E D_t^T`` (each slot's n x n matrix times ``D_t^T``) from this
        step's ``E (*B, n, n, w)`` (:meth:`_eligibility`'s), cleared where ``done``; learners not in ``mask`` keep
        theirs. The one write of the trace buffer in a step (its leading ``w`` slots)."""
        B = self.count.shape
        old = self.trace[..., : E.shape[-1]]
        turned = E if D is None else _slot_products(D, E)  # (E D^T)[j, l, i] = sum_k D[l, k] E[j, k, i]
        if self.bounded_trace and D is not None:  # |E D^T| <= |E|: D may turn the trace, not grow it
            before, after = E.square().sum((-3, -2, -1)), turned.square().sum((-3, -2, -1))
            ratio = torch.where(after > before, (before / after.clamp_min(torch.finfo(E.dtype).tiny)).sqrt(), 1.0)
            turned = turned * ratio.view(*B, 1, 1, 1)
        decayed = gamma * self.trace_decay * turned
        if done is not None:
            decayed = torch.where(done.view(*B, 1, 1, 1), 0.0, decayed)
        if mask is not None:  # a learner not in the mask added nothing: its E is its trace
            decayed = torch.where(mask.view(*B, 1, 1, 1), decayed, old)
        old.copy_(decayed)

    def _eligibility(self, u: torch.Tensor) -> torch.Tensor:
        """The trace with this step's ``U = u kron I_n`` added (``u (*B, w)``: the RLS gain, or "lstd"'s features), as
        ``(*B, n, n, w)``, out of place: the buffer is written once, by :meth:`_decay_trace` (a compiled step's
        in-place add to the buffer's leading slots rewrote the whole buffer, every step)."""
        U = self._eye_n.unsqueeze(-1) * u.unsqueeze(-2).unsqueeze(-2)  # U[j, l, i] = delta_jl u_i
        return U if self.trace_decay == 0 else self.trace[..., : u.shape[-1]] + U

    def __getitem__(self, run: int) -> KernelCritic:
        """Run ``run``'s critic alone (``batch_shape == ()``), a copy of its dictionary, weights, P and trace:
        e.g. one run's critic of a batched experiment's checkpoint."""
        R = self._runs()
        return self.select_runs(check("run", run, integer(-R, R - 1)))

    def select_runs(self, index: torch.Tensor | int) -> KernelCritic:
        """A new critic holding copies of the runs ``index`` (1-D ``batch_shape``): ``batch_shape ==
        (len(index),)`` for a LongTensor, ``()`` for an int."""
        self._runs()
        new = copy.copy(self)
        new._modules = dict(self._modules)
        shared = ("_slots", "_eye_n")  # the same for every run; every other buffer has the runs first
        new._buffers = {k: b if k in shared else b[index].clone() for k, b in self._buffers.items()}
        new._parameters = {k: nn.Parameter(p.detach()[index].clone(), requires_grad=p.requires_grad)
                           for k, p in self._parameters.items()}  # fmt: skip
        new._non_persistent_buffers_set = set(self._non_persistent_buffers_set)
        new.batch_shape = torch.Size([]) if isinstance(index, int) else torch.Size([len(index)])
        return new

    def keep_runs_(self, index: torch.Tensor) -> None:
        """Keep only the runs ``index`` (a 1-D LongTensor), in place: their dictionaries, weights, P, K^-1 and
        traces (the parameters keep their identity)."""
        adopt_runs_(self, self.select_runs(index))

    def _runs(self) -> int:
        if len(self.batch_shape) != 1:
            raise ValueError(f"selecting runs needs a 1-D batch_shape, got {tuple(self.batch_shape)}")
        return self.batch_shape[0]

    # ------------------------------------------------------------- checkpoints
    def _config(self) -> dict:
        return {
            "kernel": self.kernel.config(),
            "in_dim": self.in_dim,
            "out_dim": self.out_dim,
            "capacity": self.capacity,
            "batch_shape": list(self.batch_shape),
            "td_mode": self.td_mode,
            "p0": self.p0,
            "growth": self.growth,
        }

    def __setstate__(self, state: dict) -> None:
        """Unpickled (``torch.save`` of the module, a process pool): whether the block kernels run is this
        machine's, not the pickling one's."""
        super().__setstate__(state)
        self._native = blocks.available()

    def get_extra_state(self) -> dict:
        return self._config()

    def set_extra_state(self, state: dict) -> None:
        """The config was checked in :meth:`_load_from_state_dict`; nothing else to restore."""

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
    ) -> None:
        theirs = state_dict.get(prefix + "_extra_state")
        if theirs is not None:
            ours = self._config()
            theirs = {"growth": "zero", **theirs}  # checkpoints from before the option had zero growth
            diff = [f"{k}: checkpoint {theirs.get(k)!r}, this critic {v!r}" for k, v in ours.items() if theirs.get(k) != v]
            if diff:
                raise ValueError("KernelCritic checkpoint does not match this critic's config; " + "; ".join(diff))
        self._adopt_allocation(state_dict, prefix)
        super()._load_from_state_dict(
            state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
        )
        self._refresh_fill()

    def _adopt_allocation(self, state_dict, prefix: str) -> None:
        """Take the checkpoint's allocated slots (any from its fill to the capacity; a checkpoint from before
        the buffers grew holds the capacity), so that its ``Kinv`` and ``P`` load as they are."""
        Kinv, P, count = (state_dict.get(prefix + k) for k in ("Kinv", "P", "count"))
        if not all(torch.is_tensor(t) for t in (Kinv, P, count)) or Kinv.ndim < 2:
            return  # missing keys: load_state_dict reports them
        a, reps = Kinv.shape[-1], self.reps
        fill = int(count.max()) if count.numel() else 0
        if Kinv.shape[-2] != a or P.shape[-2:] != (a * reps, a * reps) or not max(1, fill) <= a <= self.capacity:
            raise ValueError(f"KernelCritic checkpoint: Kinv {tuple(Kinv.shape)} and P {tuple(P.shape)} must be "
                             f"(*B, a, a) and (*B, {reps} a, {reps} a) with the fill {fill} <= a <= capacity "
                             f"{self.capacity}")  # fmt: skip
        if a != self.allocated:
            self._reallocate(a)

    def extra_repr(self) -> str:
        return (
            f"in_dim={self.in_dim}, out_dim={self.out_dim}, capacity={self.capacity}, "
            f"batch_shape={tuple(self.batch_shape)}, td_mode={self.td_mode!r}, "
            f"ald_threshold={self.ald_threshold}, forgetting={self.forgetting}, p0={self.p0}, "
            f"trace_decay={self.trace_decay}, bounded_forgetting={self.bounded_forgetting}, growth={self.growth!r}, "
            f"bounded_trace={self.bounded_trace}, trainable={self.trainable}"
        )
