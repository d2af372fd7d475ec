"""Per-run block kernels of the batched kernel critic: each run's ``K^-1`` and ``P`` touched on its filled block only.

A batch of kernel critics keeps every run's ``K^-1`` and ``P`` in one ``(*B, a, a)`` buffer, and a tensor program
works on the leading block of the batch's widest dictionary: a run whose dictionary holds ``n`` elements in a
batch whose widest holds ``w`` reads and writes ``w^2`` entries for its ``n^2``. In Table III's runs (100 runs,
dictionaries of about 55, the widest 132) that is five times the traffic, and the step is bound by it. These
kernels loop over each run's own block:

- :func:`block_symv`: ``y = M x`` on each run's leading ``n_r x n_r`` block of a symmetric ``M`` (``K^-1`` or ``P``),
  zero beyond it (where ``x`` is zero and the block has no coupling, so the dense product is zero there too);
- :func:`block_rank1_scale_`: ``P <- ((P - v v^T) / rows) * shrink`` on each run's leading block, in place: eq. (17)'s
  rank-1 update, the forgetting's row division and the constant-trace scale in one pass, the arithmetic of the
  dense expression element for element (its padding, where ``v`` is zero and ``rows`` and ``shrink`` are one, is
  left as it is, as the dense expression leaves it);
- :func:`block_rls_`: the bootstrap critic's whole RLS step on ``P`` (eqs. 15 and 17 with the forgetting): the product
  ``P k``, the gain, and the rank-1 update with the row division and the constant-trace scale, each run's block read
  from memory once (the update follows the product while the block is in cache; the two kernels above read it twice
  and write it once);
- :func:`block_add_pending_`: a deferred rank-1 update of ``K^-1`` applied to the runs that have one pending.

They are plain C, compiled once per machine with the system's C compiler (``CC``, else ``cc``) into a cache folder
(``TORCHRL_KDHP_CACHE_DIR``, default ``~/.cache/torchrl_kdhp``), loaded with :mod:`ctypes`, and registered as
``torch.library`` ops (``torch.ops.torchrl_kdhp.*``, with fake kernels for tracing), so a compiled learning step
calls them from its graph. Where no compiler works, or
with ``TORCHRL_KDHP_NATIVE=0``, :func:`available` is False and the critic runs its dense tensor code instead (the
same numbers to rounding: tests/test_kernel_critic.py compares the two).
"""
from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import torch

__all__ = ["available", "block_add_pending_", "block_rls_", "block_symv", "block_rank1_scale_", "disabled", "enabled"]

_SOURCE = r"""
#include <float.h>
#include <math.h>
#include <stdint.h>

/* y[r, :w] = M[r, :n_r, :n_r] x[r, :n_r], zero from n_r on; M symmetric, so summed over its rows
   (y += x_i M[i, :]), each row's inner loop contiguous and vectorized. */
void block_symv(int64_t R, int64_t w, const double* restrict M, int64_t sMr, int64_t sMi,
                const double* restrict x, int64_t sx, const int64_t* restrict n, double* restrict y, int64_t sy) {
    for (int64_t r = 0; r < R; ++r) {
        const double* Mr = M + r * sMr;
        const double* xr = x + r * sx;
        double* restrict yr = y + r * sy;
        int64_t nr = n[r] < w ? n[r] : w;
        for (int64_t j = 0; j < w; ++j) yr[j] = 0.0;
        for (int64_t i = 0; i < nr; ++i) {
            const double xi = xr[i];
            const double* restrict row = Mr + i * sMi;
            for (int64_t j = 0; j < nr; ++j) yr[j] += xi * row[j];
        }
    }
}

/* P[r, i, j] = ((P[r, i, j] - v_i v_j) / rows_i) * shrink_r for i, j < n_r (at most w), in place. */
void block_rank1_scale(int64_t R, int64_t w, double* restrict P, int64_t sPr, int64_t sPi, const double* restrict v,
                       int64_t sv, const double* restrict rows, int64_t srows, const double* restrict shrink,
                       const int64_t* restrict n) {
    for (int64_t r = 0; r < R; ++r) {
        double* Pr = P + r * sPr;
        const double* vr = v + r * sv;
        const double* rr = rows + r * srows;
        const double s = shrink[r];
        const int64_t nr = n[r] < w ? n[r] : w;
        for (int64_t i = 0; i < nr; ++i) {
            double* restrict row = Pr + i * sPi;
            const double vi = vr[i], ri = rr[i];
            for (int64_t j = 0; j < nr; ++j) row[j] = ((row[j] - vi * vr[j]) / ri) * s;
        }
    }
}

/* K[r, :n_r, :n_r] += v_r v_r^T, then v_r = 0, for each run whose v_r is not zero on its first n_r entries (zero
   beyond them): a deferred rank-1 update of K^-1, applied to the runs that have one, the others untouched. Each
   entry one fused multiply-add, as ATen's vectorized addcmul_ (the dense code's update) rounds it on CPUs with FMA. */
void block_add_pending(int64_t R, int64_t w, double* restrict K, int64_t sKr, int64_t sKi, double* restrict v,
                       int64_t sv, const int64_t* restrict n) {
    for (int64_t r = 0; r < R; ++r) {
        double* restrict vr = v + r * sv;
        const int64_t nr = n[r] < w ? n[r] : w;
        int pending = 0;
        for (int64_t j = 0; j < nr; ++j) pending |= vr[j] != 0.0;
        if (!pending) continue;
        double* Kr = K + r * sKr;
        for (int64_t i = 0; i < nr; ++i) {
            double* restrict row = Kr + i * sKi;
            const double vi = vr[i];
            for (int64_t j = 0; j < nr; ++j) row[j] = fma(vi, vr[j], row[j]);
        }
        for (int64_t j = 0; j < nr; ++j) vr[j] = 0.0;
    }
}

/* The bootstrap RLS step of eqs. (15) and (17) with the forgetting, on each run's leading n_r block of P, in place:
   y = P x (as block_symv), d = mu + x.y, the gain g = y / d (written, zero from n_r on), v = y / sqrt(d), then
   P <- ((P - v v^T) / mu) * shrink, shrink bringing the block's trace down to bound * n_r where it is above (bound
   infinite: 1). The block is read from memory once: its update follows its product while it is in cache. v: scratch. */
void block_rls(int64_t R, int64_t w, double* restrict P, int64_t sPr, int64_t sPi, const double* restrict x, int64_t sx,
               const int64_t* restrict n, double mu, double bound, double* restrict g, int64_t sg,
               double* restrict v) {
    for (int64_t r = 0; r < R; ++r) {
        double* Pr = P + r * sPr;
        const double* xr = x + r * sx;
        double* restrict gr = g + r * sg;
        const int64_t nr = n[r] < w ? n[r] : w;
        for (int64_t j = 0; j < w; ++j) gr[j] = 0.0;
        if (nr <= 0) continue;
        for (int64_t i = 0; i < nr; ++i) {  /* y, in g */
            const double xi = xr[i];
            const double* restrict row = Pr + i * sPi;
            for (int64_t j = 0; j < nr; ++j) gr[j] += xi * row[j];
        }
        double s = 0.0;
        for (int64_t j = 0; j < nr; ++j) s += xr[j] * gr[j];
        const double d = mu + s, rs = 1.0 / sqrt(d);
        for (int64_t j = 0; j < nr; ++j) {
            v[j] = gr[j] * rs;
            gr[j] = gr[j] / d;
        }
        double shrink = 1.0;
        if (bound < INFINITY) {
            double total = 0.0;
            for (int64_t i = 0; i < nr; ++i) total += (Pr[i * sPi + i] - v[i] * v[i]) / mu;
            const double budget = bound * (double)nr;
            if (total > budget) shrink = budget / (total > DBL_MIN ? total : DBL_MIN);
        }
        for (int64_t i = 0; i < nr; ++i) {
            double* restrict row = Pr + i * sPi;
            const double vi = v[i];
            for (int64_t j = 0; j < nr; ++j) row[j] = ((row[j] - vi * v[j]) / mu) * shrink;
        }
    }
}
"""
# -ffp-contract=off: the products and sums as written (no fused multiply-add), as the eager dense code rounds them;
# -fno-math-errno: sqrt as the instruction (correctly rounded either way), no libm call
_FLAGS = ("-O3", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-fPIC", "-shared")


def _cpu_key() -> str:
    """What the compiled code depends on besides its source and flags: the CPU (``-march=native``)."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [line for line in f if line.startswith(("model name", "flags"))][:2]
    except OSError:
        lines = []
    return platform.machine() + "".join(lines)


@functools.lru_cache(maxsize=1)
def _library() -> ctypes.CDLL | None:
    """The compiled kernels (built on first use, then read from the cache folder), or None where they cannot be."""
    if os.environ.get("TORCHRL_KDHP_NATIVE", "1") == "0":
        return None
    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        return None
    key = hashlib.sha256("\0".join([_SOURCE, compiler, *_FLAGS, _cpu_key()]).encode()).hexdigest()[:20]
    folder = Path(os.environ.get("TORCHRL_KDHP_CACHE_DIR") or Path.home() / ".cache" / "torchrl_kdhp")
    path = folder / f"critic_blocks_{key}.so"
    try:
        if not path.exists():
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder) as tmp:
                src, out = Path(tmp) / "blocks.c", Path(tmp) / "blocks.so"
                src.write_text(_SOURCE)
                subprocess.run([compiler, *_FLAGS, str(src), "-o", str(out)], check=True, capture_output=True, timeout=120)
                os.replace(out, path)  # atomic: processes building at once each write a whole file
        lib = ctypes.CDLL(str(path))
    except (OSError, subprocess.SubprocessError) as err:
        warnings.warn(f"the kernel critic's block kernels could not be built ({err}); using its dense tensor code", stacklevel=3)
        return None
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    lib.block_symv.argtypes = [i64, i64, ptr, i64, i64, ptr, i64, ptr, ptr, i64]
    lib.block_rank1_scale.argtypes = [i64, i64, ptr, i64, i64, ptr, i64, ptr, i64, ptr, ptr]
    lib.block_rls.argtypes = [i64, i64, ptr, i64, i64, ptr, i64, ptr, ctypes.c_double, ctypes.c_double, ptr, i64, ptr]
    lib.block_add_pending.argtypes = [i64, i64, ptr, i64, i64, ptr, i64, ptr]
    lib.block_symv.restype = lib.block_rank1_scale.restype = lib.block_rls.restype = lib.block_add_pending.restype = None
    return lib


def available() -> bool:
    """Whether the block kernels can run here (built, or found in the cache folder)."""
    return _library() is not None


_DISABLED = [0]  # the depth of :func:`disabled` contexts


@contextlib.contextmanager
def disabled():
    """Within it, kernel critics run their dense tensor code, not these kernels (:func:`enabled` is False): for a
    step traced into a program that a process without this package loads (``torchrl_kdhp.training.export``), which
    cannot call this package's ops."""
    _DISABLED[0] += 1
    try:
        yield
    finally:
        _DISABLED[0] -= 1


def enabled() -> bool:
    """False inside :func:`disabled`."""
    return _DISABLED[0] == 0


def _flat(t: torch.Tensor, trailing: int, name: str) -> torch.Tensor:
    """``t`` as ``(R, *trailing dims)`` without a copy, its last dim contiguous; a ``ValueError`` otherwise. A tensor
    with one batch dim is that already (no view: a view costs about 2 us, a good part of these calls' overhead)."""
    if t.ndim == trailing + 1:
        flat = t
    else:
        flat = t.view(t.shape[: t.ndim - trailing].numel(), *t.shape[t.ndim - trailing :])
    if flat.shape[-1] > 1 and flat.stride(-1) != 1:
        raise ValueError(f"{name} needs a contiguous last dim, got strides {tuple(t.stride())}")
    return flat


def _sizes(n: torch.Tensor) -> torch.Tensor:
    """The sizes ``n`` as a contiguous 1-D tensor (``n`` itself when it is one)."""
    return n if n.ndim == 1 and n.is_contiguous() else n.contiguous().view(-1)


def _check(M: torch.Tensor, x: torch.Tensor, n: torch.Tensor) -> None:
    if M.dtype != torch.float64 or x.dtype != torch.float64 or n.dtype != torch.int64 or M.device.type != "cpu":
        raise TypeError(f"the block kernels take float64 CPU matrices and vectors and int64 sizes, got {M.dtype} on "
                        f"{M.device}, {x.dtype} and {n.dtype}")  # fmt: skip
    if M.shape[-1] != M.shape[-2] or x.shape[:-1] != M.shape[:-2] or n.shape != M.shape[:-2] or x.shape[-1] > M.shape[-1]:
        raise ValueError(f"the block kernels need M (*B, a, a), vectors (*B, w <= a) and sizes (*B,), got "
                         f"{tuple(M.shape)}, {tuple(x.shape)} and {tuple(n.shape)}")  # fmt: skip


def _block_symv(M: torch.Tensor, x: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    _check(M, x, n)
    Mf, xf = _flat(M, 2, "M"), _flat(x.contiguous(), 1, "x")
    nf = _sizes(n)
    y = torch.empty_like(xf)
    _library().block_symv(Mf.shape[0], xf.shape[-1], Mf.data_ptr(), Mf.stride(0), Mf.stride(1), xf.data_ptr(),
                          xf.stride(0), nf.data_ptr(), y.data_ptr(), y.stride(0))  # fmt: skip
    return y.view(x.shape)


def _block_rank1_scale(P: torch.Tensor, v: torch.Tensor, rows: torch.Tensor, shrink: torch.Tensor, n: torch.Tensor) -> None:
    _check(P, v, n)
    if rows.shape != v.shape or shrink.shape != n.shape or rows.dtype != P.dtype or shrink.dtype != P.dtype:
        raise ValueError(f"block_rank1_scale_ needs rows like v {tuple(v.shape)} and shrink like n {tuple(n.shape)}, "
                         f"float64, got {tuple(rows.shape)} and {tuple(shrink.shape)}")  # fmt: skip
    Pf = _flat(P, 2, "P")
    vf, rf = _flat(v.contiguous(), 1, "v"), _flat(rows.contiguous(), 1, "rows")
    sf, nf = _sizes(shrink), _sizes(n)
    _library().block_rank1_scale(Pf.shape[0], vf.shape[-1], Pf.data_ptr(), Pf.stride(0), Pf.stride(1), vf.data_ptr(),
                                 vf.stride(0), rf.data_ptr(), rf.stride(0), sf.data_ptr(), nf.data_ptr())  # fmt: skip


def _block_rls(P: torch.Tensor, x: torch.Tensor, n: torch.Tensor, scalars: torch.Tensor) -> torch.Tensor:
    _check(P, x, n)
    mu, bound = scalars.tolist()
    if not mu > 0 or not bound > 0:
        raise ValueError(f"block_rls_ needs a forgetting factor mu > 0 and a trace bound > 0 (inf: none), got {mu} and {bound}")
    Pf, xf = _flat(P, 2, "P"), _flat(x.contiguous(), 1, "x")
    nf = _sizes(n)
    g = torch.empty_like(xf)
    scratch = torch.empty(xf.shape[-1], dtype=xf.dtype)
    _library().block_rls(Pf.shape[0], xf.shape[-1], Pf.data_ptr(), Pf.stride(0), Pf.stride(1), xf.data_ptr(),
                         xf.stride(0), nf.data_ptr(), mu, bound, g.data_ptr(), g.stride(0), scratch.data_ptr())  # fmt: skip
    return g.view(x.shape)


def _block_add_pending(K: torch.Tensor, v: torch.Tensor, n: torch.Tensor) -> None:
    _check(K, v, n)
    if not v.is_contiguous():
        raise ValueError(f"block_add_pending_ updates v in place: it needs v contiguous, got strides {tuple(v.stride())}")
    Kf, vf, nf = _flat(K, 2, "K"), (v if v.ndim == 2 else v.view(-1, v.shape[-1])), _sizes(n)
    _library().block_add_pending(Kf.shape[0], vf.shape[-1], Kf.data_ptr(), Kf.stride(0), Kf.stride(1), vf.data_ptr(),
                                 vf.stride(0), nf.data_ptr())  # fmt: skip


# Registered with the low-level ``torch.library`` API, a CPU kernel and a fake (shape) function: a call dispatches
# in about 2 us, where ``torch.library.custom_op``'s Python autograd layer took about 6 (measured)
_OPS = torch.library.Library("torchrl_kdhp", "DEF")
_OPS.define("block_symv(Tensor M, Tensor x, Tensor n) -> Tensor")
_OPS.define("block_rank1_scale_(Tensor(a!) P, Tensor v, Tensor rows, Tensor shrink, Tensor n) -> ()")
# block_rls_'s mu and bound in a tensor: dynamo traces a module's float attributes as symbolic floats, which a float
# argument of a custom op cannot take (as floats they restarted the compiled step's analysis to specialize them:
# 10 to 15 s more compiling in a Table III run, measured)
_OPS.define("block_rls_(Tensor(a!) P, Tensor x, Tensor n, Tensor scalars) -> Tensor")
_OPS.impl("block_symv", _block_symv, "CPU")
_OPS.define("block_add_pending_(Tensor(a!) K, Tensor(b!) v, Tensor n) -> ()")
_OPS.impl("block_rls_", _block_rls, "CPU")
_OPS.impl("block_add_pending_", _block_add_pending, "CPU")
_OPS.impl("block_rank1_scale_", _block_rank1_scale, "CPU")
torch.library.register_fake("torchrl_kdhp::block_symv")(lambda M, x, n: torch.empty_like(x, memory_format=torch.contiguous_format))
torch.library.register_fake("torchrl_kdhp::block_rank1_scale_")(lambda P, v, rows, shrink, n: None)
torch.library.register_fake("torchrl_kdhp::block_add_pending_")(lambda K, v, n: None)
torch.library.register_fake("torchrl_kdhp::block_rls_")(lambda P, x, n, scalars: torch.empty_like(x, memory_format=torch.contiguous_format))


def block_symv(M: torch.Tensor, x: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """``(*B, w)``: each run's ``M[:n, :n] x[:n]`` for a symmetric ``M (*B, a, a)`` and ``x (*B, w)``, zero from
    ``n (*B,)`` on (``n`` clamped to ``[0, w]``). The op ``torch.ops.torchrl_kdhp.block_symv``."""
    return torch.ops.torchrl_kdhp.block_symv.default(M, x, n)


def block_rank1_scale_(P: torch.Tensor, v: torch.Tensor, rows: torch.Tensor, shrink: torch.Tensor, n: torch.Tensor) -> None:
    """In place, ``P[:n, :n] = ((P[:n, :n] - v v^T) / rows[:, None]) * shrink`` on each run's leading block of
    ``P (*B, a, a)``, with ``v``, ``rows (*B, w)``, ``shrink (*B,)`` and ``n (*B,)`` (clamped to ``[0, w]``; 0 leaves
    a run as it is). The op ``torch.ops.torchrl_kdhp.block_rank1_scale_``."""
    torch.ops.torchrl_kdhp.block_rank1_scale_.default(P, v, rows, shrink, n)


def block_rls_(P: torch.Tensor, x: torch.Tensor, n: torch.Tensor, mu: float, bound: float = float("inf")) -> torch.Tensor:
    """One bootstrap RLS step (eqs. 15 and 17 with forgetting ``mu``) on each run's leading block of ``P (*B, a, a)``,
    in place, in one pass over the block: ``y = P x``, ``d = mu + x^T y``, ``v = y / sqrt(d)``, then ``P = ((P - v v^T)
    / mu) * shrink``, where ``shrink`` brings the block's trace down to ``bound * n`` if it is above (constant-trace
    forgetting; ``bound`` infinite: none). Returns the gain ``g = y / d``, ``(*B, w)``, zero from ``n`` on (``n (*B,)``
    clamped to ``[0, w]``; 0 leaves a run's P as it is and gives it a zero gain). The op
    ``torch.ops.torchrl_kdhp.block_rls_``; the same arithmetic as :func:`block_symv` then :func:`block_rank1_scale_`
    with ``rows = mu``, but for the order of two sums (``x^T y`` and the trace)."""
    one = x.new_ones(())
    return torch.ops.torchrl_kdhp.block_rls_.default(P, x, n, torch.stack((one * mu, one * bound)))


def block_add_pending_(K: torch.Tensor, v: torch.Tensor, n: torch.Tensor) -> None:
    """In place, ``K[:n, :n] += v v^T`` and then ``v = 0`` for each run whose ``v`` is not zero on its first ``n``
    entries, ``K (*B, a, a)``, ``v (*B, w)`` contiguous and zero from ``n (*B,)`` on (clamped to ``[0, w]``); the other
    runs' ``K`` and ``v`` untouched: a deferred rank-1 update applied where one is pending, in one pass over each
    such run's block, without gathering the runs first. The op ``torch.ops.torchrl_kdhp.block_add_pending_``."""
    torch.ops.torchrl_kdhp.block_add_pending_.default(K, v, n)
