from __future__ import annotations

import copy
import io
import math
import os
import subprocess
import sys
import unittest.mock

import numpy as np
import pytest
import torch
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from torchrl_kdhp.critics import KernelCritic, blocks
from torchrl_kdhp.kernels import GaussianKernel, LinearKernel, PolynomialKernel

F64 = torch.float64
MODES = ["bootstrap", "lstd"]
BUFFERS = ["points", "count", "Kinv", "alpha", "P"]


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _critic(**kw) -> KernelCritic:
    cfg = dict(kernel=GaussianKernel(sigma=1.0), in_dim=2, out_dim=2, capacity=12, ald_threshold=1e-2)
    cfg.update(kw)
    return KernelCritic(**cfg)


def _whole(critic: KernelCritic) -> KernelCritic:
    """A copy of ``critic`` whose K^-1 and P hold its whole capacity (the padding beyond its allocation): to
    compare critics whose buffers grew to other sizes (a batch grows them for its largest dictionary)."""
    critic = copy.deepcopy(critic)
    critic.reserve(critic.capacity)
    return critic


def _naive_ald(kernel, samples, threshold, capacity, margins=None):
    """ALD Steps 1-4 with a fresh solve each step (eqs. 10-12), indices of accepted samples; each test's
    ``|delta - threshold|`` is appended to ``margins`` when given."""
    kept = []
    for t in range(samples.shape[0]):
        x = samples[t : t + 1]
        if len(kept) == capacity:
            break
        if not kept:
            kept.append(t)
            continue
        Dm = samples[kept]
        k = kernel(Dm, x)[:, 0]
        delta = kernel.diag(x)[0] - k @ torch.linalg.solve(kernel(Dm, Dm), k)
        if margins is not None:
            margins.append(abs(float(delta) - threshold))
        if delta > threshold:
            kept.append(t)
    return kept


# ------------------------------------------------------------------------ ALD
@pytest.mark.parametrize("threshold", [1e-2, 1e-3])
def test_ald_dictionary_and_incremental_inverse(threshold):
    kernel = GaussianKernel(sigma=1.0)
    samples = torch.randn(300, 3, generator=_gen(0), dtype=F64)
    critic = KernelCritic(kernel=kernel, in_dim=3, out_dim=3, capacity=300, ald_threshold=threshold)
    n_added = critic.build_dictionary(samples)
    size = int(critic.size)
    assert int(n_added) == size and 10 < size < 300
    Dm = critic.dictionary
    assert Dm.shape == (size, 3)
    # the same greedy choice as a from-scratch ALD. Equal bit for bit on any CPU and thread count: the
    # dictionary holds copies of the chosen samples (no arithmetic on them), and the choice is the same
    # wherever no test's delta lies within rounding of the threshold; every delta here is at least 1e-6
    # from it (1.3e-5 and 2.0e-5 measured), far above the rounding of either computation of delta
    # (incremental or fresh solve: about cond(K) * eps, cond(K) below 5e6, so ~1e-9)
    margins = []
    chosen = _naive_ald(kernel, samples, threshold, 300, margins)
    assert min(margins) > 1e-6
    assert torch.equal(Dm, samples[chosen])
    # every sample is approximately linearly dependent on the final dictionary
    K = kernel(Dm, Dm)
    k = kernel(Dm, samples)
    delta = kernel.diag(samples) - (k * torch.linalg.solve(K, k)).sum(0)
    assert float(delta.max()) <= threshold
    # incremental K^-1 (Schur complement) equals the direct inverse of K + ridge I; the rank-1
    # updates accumulate rounding like size * cond(K) * eps (cond ~1e5 at 1e-2, ~5e6 at 1e-3)
    Kr = K + critic.ridge * torch.eye(size, dtype=F64)
    Kinv_direct = torch.linalg.inv(Kr)
    tol = max(1e-8, size * float(torch.linalg.cond(Kr)) * torch.finfo(F64).eps)
    # an absolute bound relative to the largest entry (not elementwise-relative: small entries carry the
    # same absolute rounding), with the rounding bound above, so it holds whatever the BLAS kernels
    scale = Kinv_direct.abs().max()
    assert float((critic.Kinv[:size, :size] - Kinv_direct).abs().max() / scale) <= tol
    assert torch.count_nonzero(critic.Kinv[size:]) == 0 and torch.count_nonzero(critic.Kinv[:, size:]) == 0


def test_ald_empty_accepts_first_full_stops_growing():
    critic = _critic(capacity=3, ald_threshold=10.0)  # Gaussian k(x, x) = 1 < threshold
    x = torch.randn(2, generator=_gen(1), dtype=F64)
    assert bool(critic.add_to_dictionary(x))
    assert not bool(critic.add_to_dictionary(x + 5.0))
    critic = _critic(capacity=3, ald_threshold=1e-3)
    added = critic.build_dictionary(10.0 * torch.randn(20, 2, generator=_gen(2), dtype=F64))
    assert int(added) == 3 and int(critic.size) == 3
    before = critic.points.clone()
    assert not bool(critic.add_to_dictionary(torch.full((2,), 100.0, dtype=F64)))
    assert torch.equal(critic.points, before)


# ------------------------------------------------------------ RLS regression
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("trace_decay", [0.0, 0.7])
def test_rls_equals_closed_form_ridge_solution(mode, trace_decay):
    # a plain RLS step has no eligibility trace: a critic set up for RLS-TD(lambda) regresses the same, in both modes
    g = _gen(3)
    p0 = 10.0
    critic = _critic(in_dim=3, out_dim=2, capacity=40, ald_threshold=1e-2, p0=p0, td_mode=mode, trace_decay=trace_decay)
    critic.build_dictionary(torch.randn(60, 3, generator=g, dtype=F64))
    size = int(critic.size)
    X = torch.randn(200, 3, generator=g, dtype=F64)
    Y = torch.stack([torch.sin(X[:, 0]) * X[:, 1], X[:, 2] ** 2], -1)
    for x, y in zip(X, Y):
        critic.rls_update(x, y)
    Phi = critic.kernel(X, critic.dictionary)  # (200, size)
    alpha = torch.linalg.solve(Phi.T @ Phi + torch.eye(size, dtype=F64) / p0, Phi.T @ Y)
    torch.testing.assert_close(critic.alpha[:size], alpha, rtol=1e-7, atol=1e-9)
    assert torch.count_nonzero(critic.alpha[size:]) == 0


# ------------------------------------------------------- TD fixed point (LQ)
def _linear_closed_loop(n=3, m=1, seed=4):
    """x' = A x + B u with u = -K x, K a (stabilizing) discrete LQR gain; returns Acl, Q + K^T R K."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= 1.05 / max(abs(np.linalg.eigvals(A)))  # open loop slightly unstable
    B = rng.normal(size=(n, m))
    Q = np.diag(rng.uniform(0.5, 2.0, size=n))
    R = np.diag(rng.uniform(0.5, 2.0, size=m))
    S = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
    Acl = A - B @ K
    assert max(abs(np.linalg.eigvals(Acl))) < 1.0
    return Acl, Q + K.T @ R @ K


def _td_run(critic, Acl, Qbar, gamma, steps, dhp, seed):
    n = Acl.shape[0]
    A = torch.as_tensor(Acl)
    Qb = torch.as_tensor(Qbar)
    X = torch.randn(steps, n, generator=_gen(seed), dtype=F64)
    critic.build_dictionary(X[:50])
    for x in X:
        xn = A @ x
        if dhp:
            critic.td_update(x, xn, 2 * Qb @ x, D=A, gamma=gamma)
        else:
            critic.td_update(x, xn, (x @ Qb @ x).unsqueeze(-1), gamma=gamma)


# bootstrap needs forgetting < 1 (with 1.0 it averages stale targets); for HDP the constant
# feature of (1 + x.y)^2 is contracted only by gamma per sweep, so it needs a shorter window
@pytest.mark.parametrize(
    "dhp,mode,forgetting,steps,tol",
    [
        (True, "lstd", 1.0, 400, 1e-2),
        (False, "lstd", 1.0, 400, 1e-2),
        (True, "bootstrap", 0.999, 6000, 5e-2),
        (False, "bootstrap", 0.99, 6000, 5e-2),
    ],
    ids=["DHP-lstd", "HDP-lstd", "DHP-bootstrap", "HDP-bootstrap"],
)
def test_td_fixed_point_linear_quadratic(dhp, mode, forgetting, steps, tol):
    gamma = 0.95
    Acl, Qbar = _linear_closed_loop()
    n = Acl.shape[0]
    # exact discounted value V = x^T P x, P = gamma Acl^T P Acl + Qbar
    P = solve_discrete_lyapunov(np.sqrt(gamma) * Acl.T, Qbar)
    assert np.allclose(P, gamma * Acl.T @ P @ Acl + Qbar) and min(np.linalg.eigvalsh(P)) > 0
    kernel = LinearKernel() if dhp else PolynomialKernel(degree=2)
    critic = KernelCritic(kernel=kernel, in_dim=n, out_dim=n if dhp else 1, capacity=20,
                          ald_threshold=1e-3, forgetting=forgetting, p0=1e3, td_mode=mode)
    _td_run(critic, Acl, Qbar, gamma, steps, dhp, seed=5)
    assert int(critic.size) == (n if dhp else 1 + n + n * (n + 1) // 2)  # features span the target
    Xt = torch.randn(100, n, generator=_gen(6), dtype=F64)
    Pt = torch.as_tensor(P)
    exact = 2 * Xt @ Pt if dhp else ((Xt @ Pt) * Xt).sum(-1, keepdim=True)
    approx = critic(Xt.unsqueeze(1)).squeeze(1)  # held-out states as a leading sample dim
    rel = (approx - exact).norm() / exact.norm()
    assert rel < tol, f"relative error {rel:.2e}"


# ------------------------------------------------------ batched == one by one
def _stream(R, steps, n, seed):
    g = _gen(seed)
    return dict(
        x=torch.randn(steps, R, n, generator=g, dtype=F64),
        xn=torch.randn(steps, R, n, generator=g, dtype=F64),
        gc=torch.randn(steps, R, n, generator=g, dtype=F64),
        D=0.3 * torch.randn(steps, R, n, n, generator=g, dtype=F64),
        mask=torch.rand(steps, R, generator=g) < 0.7,
    )


def _drive(critic, s, sel=slice(None), margins=None):
    """Feed the stream ``s`` (the learners ``sel``); ``margins`` gets ``|delta - ald_threshold|`` of every ALD
    test a learner in the mask makes."""
    for t in range(s["x"].shape[0]):
        mask = s["mask"][t][sel]
        x = s["x"][t][sel]
        if margins is not None:
            delta = critic.ald_residual(x)
            margins.extend((delta - critic.ald_threshold).abs()[mask].tolist())
        critic.add_to_dictionary(x, mask=mask)
        critic.td_update(x, s["xn"][t][sel], s["gc"][t][sel], D=s["D"][t][sel], gamma=0.9, mask=mask)
        critic.rls_update(s["xn"][t][sel], s["gc"][t][sel], mask=mask)


@pytest.mark.parametrize("mode", MODES)
def test_batched_equals_one_by_one(mode):
    R, n = 3, 2
    s = _stream(R, 40, n, seed=7)
    cfg = dict(capacity=10, ald_threshold=1e-2, forgetting=0.98, td_mode=mode)
    batched = _critic(batch_shape=(R,), **cfg)
    _drive(batched, s)
    assert int(batched.size.max()) == 10 and int(batched.size.min()) > 3  # growth, one full
    for r in range(R):
        single = _critic(**cfg)
        for t in range(s["x"].shape[0]):
            mask = s["mask"][t, r]
            if bool(mask):
                x = s["x"][t, r]
                single.add_to_dictionary(x)
                single.td_update(x, s["xn"][t, r], s["gc"][t, r], D=s["D"][t, r], gamma=0.9)
                single.rls_update(s["xn"][t, r], s["gc"][t, r])
        for name in BUFFERS:
            torch.testing.assert_close(getattr(_whole(batched), name)[r], getattr(_whole(single), name), rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("mode", MODES)
def test_padding_stays_p0_identity_and_zero_alpha(mode):
    critic = _critic(batch_shape=(2,), capacity=30, forgetting=0.95, p0=2.0, td_mode=mode)
    _drive(critic, _stream(2, 15, 2, seed=8))
    for r in range(2):
        s = int(critic.size[r])
        assert s < 30
        assert torch.count_nonzero(critic.alpha[r, s:]) == 0
        # unfilled theta indices: slots >= s (for every output in "lstd", slot-major: i n + j)
        idx = torch.arange(critic.P.shape[-1]) // critic.reps >= s
        assert torch.equal(critic.P[r][idx][:, idx], 2.0 * torch.eye(int(idx.sum()), dtype=F64))
        assert torch.count_nonzero(critic.P[r][idx][:, ~idx]) == 0
        assert torch.count_nonzero(critic.P[r][~idx][:, idx]) == 0


@pytest.mark.parametrize("mode", MODES)
def test_masked_learners_unchanged_bitwise(mode):
    critic = _critic(batch_shape=(3,), forgetting=0.9, td_mode=mode)
    _drive(critic, _stream(3, 10, 2, seed=9))
    before = {k: v.clone() for k, v in critic.state_dict().items() if isinstance(v, torch.Tensor)}
    mask = torch.tensor([True, False, True])
    g = _gen(10)
    x = torch.randn(3, 2, generator=g, dtype=F64) * 3
    x[1] = float("nan")  # garbage in a finished run must not leak
    y = torch.randn(3, 2, generator=g, dtype=F64)
    D = torch.randn(3, 2, 2, generator=g, dtype=F64)
    added = critic.add_to_dictionary(x, mask=mask)
    assert not bool(added[1])
    critic.td_update(x, x.flip(-1), y, D=D, mask=mask)
    critic.rls_update(x, y, mask=mask)
    for k, v in before.items():
        assert torch.equal(getattr(critic, k)[1], v[1]), k
    assert not torch.equal(critic.alpha[0], before["alpha"][0])


# ----------------------------------------------------------------- allocation
GROWING = [  # td_mode, growth, trace_decay, forgetting, bounded_forgetting
    ("bootstrap", "zero", 0.0, 1.0, False), ("bootstrap", "zero", 0.6, 0.98, True), ("bootstrap", "krls", 0.0, 1.0, False),
    ("lstd", "zero", 0.6, 0.98, True), ("lstd", "krls", 0.6, 1.0, False),
]


def _growing_pair(mode, growth, lam, mu, bounded, monkeypatch, R=3):
    """A critic whose K^-1 and P start at 8 slots and grow, and one that holds its whole capacity (60) from the
    start, driven by the same stream (ALD, RLS-TD with trajectory ends); the stream's dictionaries pass 40."""
    monkeypatch.setattr(KernelCritic, "_FIRST_ALLOCATION", 8)
    make = lambda: _critic(batch_shape=(R,), capacity=60, ald_threshold=1e-3, td_mode=mode, growth=growth,  # noqa: E731
                           trace_decay=lam, forgetting=mu, bounded_forgetting=bounded)
    grown, whole = make(), make()
    whole.reserve(60)
    assert grown.allocated == 8 and whole.allocated == 60
    g = _gen(31)
    X = 2.0 * torch.randn(150, R, 2, generator=g, dtype=F64)
    Xn, Gc = 0.9 * X + 0.2 * torch.randn(150, R, 2, generator=g, dtype=F64), torch.randn(150, R, 2, generator=g, dtype=F64)
    D = 0.9 * torch.eye(2, dtype=F64) + 0.05 * torch.randn(150, R, 2, 2, generator=g, dtype=F64)
    mask, done = torch.rand(150, R, generator=g) < 0.9, torch.rand(150, R, generator=g) < 0.05
    allocations, margins = [], []
    for t in range(150):
        margins.append(float((grown.ald_residual(X[t]) - 1e-3).abs()[mask[t]].min()) if mask[t].any() else 1.0)
        for c in (grown, whole):
            c.add_to_dictionary(X[t], mask=mask[t])
            c.td_update(X[t], Xn[t], Gc[t], D=D[t], gamma=0.9, mask=mask[t], done=done[t])
        allocations.append(grown.allocated)
    return grown, whole, allocations, min(margins)


@pytest.mark.parametrize("mode,growth,lam,mu,bounded", GROWING)
def test_growing_buffers_learn_as_capacity_sized_ones(mode, growth, lam, mu, bounded, monkeypatch):
    # K^-1 and P grown by half at a time (8, 16, 24, 40, 64 -> the capacity 60) against buffers of the whole
    # capacity: the same operations on the same leading blocks, only the row strides differ, so the same
    # dictionaries (every ALD delta is at least 3.1e-6 from the threshold, measured, far beyond any rounding:
    # asserted first) and, in the leading block, the same numbers. Measured bit for bit (difference 0.0) at 1
    # and 2 threads, with MKL held to SSE4.2 or AVX2 and ATen to AVX2; the bound, 1e-12 of each buffer's
    # scale, is for a CPU whose BLAS picks kernels by stride and so blocks the same sums otherwise (last-bit
    # rounding, 1e-16 per operation, over 150 steps of these well-conditioned updates). A batch of learners runs
    # its K^-1 and P products on the block kernels (critics/blocks.py), which loop over each learner's own block in
    # a fixed order whatever the row stride and the CPU's vector width (each output a sum in slot order, no fused
    # multiply-add, but for K^-1's update, one C fma() per entry: correctly rounded in hardware or software alike):
    # identical arithmetic on both buffers, measured 0.0 again with them, also with the kernels compiled for
    # x86-64-v2 (SSE4.2) instead of this AVX-512 CPU (their learning bit for bit the same on both); 0.0 again with
    # block_rls_ and block_add_pending_ (ATen default, AVX2 and AVX-512 kernels, 1 and 2 threads), and again with
    # K^-1's pending update on the kernel for a single learner as well (the same six settings)
    grown, whole, allocations, margin = _growing_pair(mode, growth, lam, mu, bounded, monkeypatch)
    assert margin > 1e-9
    assert sorted(set(allocations)) == [8, 16, 24, 40, 60] and allocations == sorted(allocations)
    assert int(grown.size.min()) > 40 and torch.equal(grown.count, whole.count)
    for name in ("points", "alpha", "Kinv", "P"):
        ref = getattr(whole, name)
        ours = getattr(grown, name)
        torch.testing.assert_close(ours, ref[..., : ours.shape[-2], : ours.shape[-1]], rtol=0, atol=1e-12 * float(ref.abs().max()))


def test_growing_buffers_hold_the_padding_and_the_fill(monkeypatch):
    # reserve: more than the width asked, by half at a time rounded up to 8 slots, at most the capacity; the new
    # slots are padding (zero K^-1 and trace, p0 I in P) and the filled block is copied as it is
    monkeypatch.setattr(KernelCritic, "_FIRST_ALLOCATION", 8)
    for mode, reps in (("bootstrap", 1), ("lstd", 2)):
        critic = _critic(batch_shape=(2,), capacity=50, td_mode=mode, p0=3.0, trace_decay=0.5)
        critic.build_dictionary(2.0 * torch.randn(2, 6, 2, generator=_gen(5), dtype=F64))
        st = _stream(2, 6, 2, seed=6)
        for t in range(6):
            critic.td_update(st["x"][t], st["xn"][t], st["gc"][t], D=st["D"][t], gamma=0.9, mask=st["mask"][t])
        fill = int(critic.size.max())
        assert critic.allocated == 8 and fill <= 8
        Kinv, P, trace = critic.Kinv.clone(), critic.P.clone(), critic.trace.clone()
        assert trace.shape == (2, 2, 2, 8) and torch.count_nonzero(trace) > 0  # (output, output, slot)
        for ask, expect in ((7, 8), (8, 16), (16, 24), (24, 40), (39, 40), (40, 50), (50, 50)):
            critic.reserve(ask)
            assert critic.allocated == expect, (ask, critic.allocated)
        a = critic.allocated
        assert critic.Kinv.shape == (2, a, a) and critic.P.shape == (2, a * reps, a * reps)
        assert torch.equal(critic.Kinv[:, :8, :8], Kinv) and torch.count_nonzero(critic.Kinv[:, 8:]) == 0
        assert torch.count_nonzero(critic.Kinv[:, :, 8:]) == 0
        assert torch.equal(critic.P[:, : 8 * reps, : 8 * reps], P)
        eye = 3.0 * torch.eye((a - 8) * reps, dtype=F64)
        assert torch.equal(critic.P[:, 8 * reps :, 8 * reps :], eye.expand(2, -1, -1))
        assert torch.count_nonzero(critic.P[:, : 8 * reps, 8 * reps :]) == 0
        assert critic.trace.shape == (2, 2, 2, a) and torch.equal(critic.trace[..., :8], trace)
        assert torch.count_nonzero(critic.trace[..., 8:]) == 0
        assert critic.width(extra=1) == fill + 1 and critic.allocated == a  # no shrinking


@pytest.mark.parametrize("mode", MODES)
def test_a_checkpoint_keeps_its_allocation_and_loads_into_any(mode, monkeypatch):
    # a critic grown past its first allocation saves its K^-1 and P as they are; a fresh critic (another
    # allocation) takes the checkpoint's, and so does one that holds the whole capacity (a checkpoint from
    # before the buffers grew holds the capacity: it loads too) and both then learn as the original
    monkeypatch.setattr(KernelCritic, "_FIRST_ALLOCATION", 8)
    a = _critic(batch_shape=(2,), capacity=40, ald_threshold=1e-3, td_mode=mode)
    a.build_dictionary(2.0 * torch.randn(2, 16, 2, generator=_gen(21), dtype=F64))
    _drive(a, _stream(2, 5, 2, seed=22))
    assert 8 < a.allocated < 40
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    for capacity_sized in (False, True):
        buf.seek(0)
        b = _critic(batch_shape=(2,), capacity=40, ald_threshold=1e-3, td_mode=mode)
        if capacity_sized:
            b.reserve(40)
        b.load_state_dict(torch.load(buf, weights_only=True))
        assert b.allocated == a.allocated
        for name in BUFFERS:
            assert torch.equal(getattr(a, name), getattr(b, name)), name
    old = {k: v for k, v in a.state_dict().items()}
    whole = _critic(batch_shape=(2,), capacity=40, ald_threshold=1e-3, td_mode=mode)
    whole.load_state_dict(old)
    whole.reserve(40)
    old = whole.state_dict()
    c = _critic(batch_shape=(2,), capacity=40, ald_threshold=1e-3, td_mode=mode)
    c.load_state_dict(old)
    assert c.allocated == 40
    s, margins = _stream(2, 5, 2, seed=23), []
    _drive(a, s, margins=margins)
    _drive(c, s)
    # the same operations on the same leading blocks of buffers with other row strides (allocation against
    # capacity): measured bit for bit (0.0) at 1 and 2 threads, with MKL held to SSE4.2 or AVX2 and ATen to
    # AVX2; the bound, 1e-12 of the costate's scale, is for a BLAS that blocks the same sums otherwise by
    # stride (the block kernels a batch of learners runs do the same sums whatever the stride: 0.0 with them,
    # re-measured with P's step on block_rls_ and K^-1's update on block_add_pending_ at ATen default, AVX2 and
    # AVX-512 kernels, 1 and 2 threads: a fixed loop order per run, one rounding per operation, FMA or not; 0.0
    # again with a single learner's pending K^-1 update on block_add_pending_ too).
    # Its premise, the same ALD decisions: every delta far from the threshold (asserted)
    assert min(margins) > 1e-9
    x = torch.randn(2, 2, generator=_gen(24), dtype=F64)
    torch.testing.assert_close(c(x), a(x), rtol=0, atol=1e-12 * float(a(x).abs().max()))


@pytest.mark.parametrize("break_it,match", [("P", "Kinv .* and P"), ("fill", "fill 9")])
def test_a_checkpoint_with_inconsistent_allocation_fails_clearly(break_it, match, monkeypatch):
    monkeypatch.setattr(KernelCritic, "_FIRST_ALLOCATION", 8)
    a = _critic(batch_shape=(2,), capacity=40)
    a.build_dictionary(2.0 * torch.randn(2, 7, 2, generator=_gen(25), dtype=F64))
    state = a.state_dict()
    if break_it == "P":
        state["P"] = torch.eye(9, dtype=F64).expand(2, 9, 9).clone()
    else:
        state["count"] = torch.tensor([3, 9])
    with pytest.raises(ValueError, match=match):
        _critic(batch_shape=(2,), capacity=40).load_state_dict(state)


# ---------------------------------------------------------------- checkpoints
@pytest.mark.parametrize("mode", MODES)
def test_state_dict_round_trip_partial_fill(mode):
    a = _critic(batch_shape=(2,), capacity=20, td_mode=mode)
    _drive(a, _stream(2, 6, 2, seed=11))
    assert 0 < int(a.size.min()) and int(a.size.max()) < 20
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = _critic(batch_shape=(2,), capacity=20, td_mode=mode)
    b.load_state_dict(torch.load(buf, weights_only=True))
    for name in BUFFERS:
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    s = _stream(2, 5, 2, seed=12)
    _drive(a, s)
    _drive(b, s)
    x = torch.randn(2, 2, generator=_gen(13), dtype=F64)
    assert torch.equal(a(x), b(x))


@pytest.mark.parametrize(
    "other,match",
    [
        (dict(capacity=21), "capacity"),
        (dict(kernel=GaussianKernel(sigma=2.0)), "kernel"),
        (dict(kernel=GaussianKernel(sigma=1.0, scale=[1.0, 2.0])), "kernel"),
        (dict(kernel=LinearKernel()), "kernel"),
        (dict(batch_shape=(3,)), "batch_shape"),
        (dict(out_dim=1), "out_dim"),
        (dict(td_mode="lstd"), "td_mode"),
    ],
)
def test_load_mismatched_checkpoint_fails_clearly(other, match):
    a = _critic(batch_shape=(2,), capacity=20)
    cfg = dict(batch_shape=(2,), capacity=20)
    cfg.update(other)
    b = _critic(**cfg)
    with pytest.raises(ValueError, match=f"checkpoint does not match.*{match}"):
        b.load_state_dict(a.state_dict())


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(capacity=0), r"critic\.capacity must be an integer >= 1, got 0"),
        (dict(ald_threshold=0.0), r"critic\.ald_threshold must be a number > 0"),
        (dict(ald_threshold=-1.0), r"critic\.ald_threshold must be a number > 0"),
        (dict(p0=0.0), r"critic\.p0 must be a number > 0"),
        (dict(forgetting=0.0), r"critic\.forgetting must be a number in \(0, 1\]"),
        (dict(forgetting=1.5), r"critic\.forgetting must be a number in \(0, 1\]"),
        (dict(td_mode="gradient"), r"critic\.td_mode must be one of"),
        (dict(ridge=-1.0), r"critic\.ridge must be a number >= 0"),
        (dict(trace_decay=1.0), r"critic\.trace_decay must be a number in \[0, 1\), got 1\.0"),
        (dict(trace_decay=-0.1), r"critic\.trace_decay must be a number in \[0, 1\)"),
        (dict(bounded_forgetting=1), r"critic\.bounded_forgetting must be true or false, got 1 \(int\)"),
        (dict(bounded_trace="yes"), r"critic\.bounded_trace must be true or false"),
        (dict(growth="engel"), r"critic\.growth must be one of"),
        (dict(growth="krls", trace_decay=0.6), r"growth='krls' with trace_decay = 0\.6 needs td_mode='lstd'"),
        (dict(in_dim=0), r"critic\.in_dim must be an integer >= 1"),
        (dict(kernel=GaussianKernel(scale=[1.0, 1.0, 1.0])), r"kernel\.scale must have length in_dim = 2"),
    ],
)
def test_invalid_config(kw, match):
    wrong_type = "true or false" in match  # a value of the wrong type is a TypeError, one out of range a ValueError
    with pytest.raises(TypeError if wrong_type else ValueError, match=match):
        _critic(**kw)


def test_kernel_sigma_validation():
    with pytest.raises(ValueError, match=r"kernel\.sigma must be a number in \(0, 1e\+150\], got -1\.0"):
        _critic(kernel=GaussianKernel(sigma=-1.0))


def test_mismatched_shapes():
    c = _critic(batch_shape=(3,))
    x = torch.zeros(3, 2, dtype=F64)
    with pytest.raises(ValueError, match=r"x must have shape \(\*S, \*batch_shape, in_dim\) = \(\*S, \(3,\), 2\), got \(3, 5\)"):
        c.add_to_dictionary(torch.zeros(3, 5, dtype=F64))
    with pytest.raises(ValueError, match=r"mask must have shape \(7, 3\)"):  # a sample dim: the mask has it too
        c.add_to_dictionary(torch.zeros(7, 3, 2, dtype=F64), mask=torch.ones(3, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"x must have shape \(\*S, \*batch_shape, in_dim\) = \(\*S, \(3,\), 2\)"):
        c(torch.zeros(4, 2, dtype=F64))
    with pytest.raises(ValueError, match=r"target must have shape \(3, 2\)"):
        c.rls_update(x, torch.zeros(3, 1, dtype=F64))
    with pytest.raises(ValueError, match=r"D must have shape \(3, 2, 2\)"):
        c.td_update(x, x, x, D=torch.zeros(3, 2, dtype=F64))
    with pytest.raises(ValueError, match=r"x_next must have shape \(3, 2\)"):
        c.td_update(x, x[:2], x)
    with pytest.raises(ValueError, match=r"grad_cost must have shape \(3, 2\)"):
        c.td_update(x, x, x[..., :1])
    with pytest.raises(ValueError, match=r"mask must have shape \(3,\)"):
        c.add_to_dictionary(x, mask=torch.ones(2, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"samples must have shape \(3, 4, 2\)"):
        c.build_dictionary(torch.zeros(2, 4, 2, dtype=F64))


# ---------------------------------------------------------------- gradients
def test_forward_gradcheck_and_sample_dims():
    critic = _critic(batch_shape=(2,), capacity=15, kernel=GaussianKernel(sigma=0.8, scale=[1.0, 0.5]))
    _drive(critic, _stream(2, 10, 2, seed=14))
    x = torch.randn(4, 2, 2, generator=_gen(15), dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(critic, (x,))
    out = critic(x)
    assert out.shape == (4, 2, 2)
    torch.testing.assert_close(out[3], critic(x[3]))


# ------------------------------------------------- exact online growth (KRLS)
def _engel_krls(kernel, X, Y, nu):
    """Engel, Mannor & Meir (2004), "The kernel recursive least-squares algorithm", Table 1, from scratch
    (numpy, one output column at a time): returns the dictionary indices and the weights alpha (m, n)."""
    k = lambda a, b: kernel(torch.as_tensor(a)[None], torch.as_tensor(b)[None]).item()  # noqa: E731
    X, Y = X.numpy(), Y.numpy()
    dic = [0]
    Kinv = np.array([[1.0 / k(X[0], X[0])]])
    alpha = Y[0:1] / k(X[0], X[0])
    P = np.eye(1)
    for t in range(1, len(X)):
        kt = np.array([k(X[i], X[t]) for i in dic])
        a = Kinv @ kt
        delta = k(X[t], X[t]) - kt @ a
        err = Y[t] - kt @ alpha
        if delta > nu:
            Kinv = np.block([[delta * Kinv + np.outer(a, a), -a[:, None]], [-a[None], np.ones((1, 1))]]) / delta
            P = np.block([[P, np.zeros((len(dic), 1))], [np.zeros((1, len(dic))), np.ones((1, 1))]])
            alpha = np.vstack([alpha - np.outer(a, err) / delta, err[None] / delta])
            dic.append(t)
        else:
            q = P @ a / (1.0 + a @ P @ a)
            P = P - np.outer(q, a @ P)
            alpha = alpha + np.outer(Kinv @ q, err)
    return dic, alpha


@pytest.mark.parametrize("mode", MODES)
def test_krls_growth_is_engels_kernel_rls(mode):
    # a smooth 4-D regression with two outputs, 400 samples ("bootstrap": one P shared by the outputs;
    # "lstd": its (d n)^2 P, which regression alone keeps P kron I_n)
    kernel = GaussianKernel(sigma=1.0)
    X = torch.rand(400, 4, generator=_gen(11), dtype=F64) * 2 - 1
    Y = torch.stack([torch.sin(2 * X[:, 0]) * X[:, 1], torch.cos(X.sum(-1)) + X[:, 2] ** 2], -1)
    dic, alpha = _engel_krls(kernel, X, Y, nu=1e-2)
    critic = KernelCritic(kernel=kernel, in_dim=4, out_dim=2, capacity=400, ald_threshold=1e-2, ridge=0.0,
                          growth="krls", td_mode=mode)
    for x, y in zip(X, Y, strict=True):
        critic.add_to_dictionary(x)
        critic.rls_update(x, y)
    assert int(critic.size) == len(dic) and torch.equal(critic.dictionary, X[dic])
    # within 1e-8 of the weights' largest entry (the same recursion in other rounding: an absolute bound
    # relative to the scale, far above the last-bit differences of any BLAS kernel or thread count)
    scale = np.abs(alpha).max()
    assert np.abs(critic.alpha[: len(dic)].numpy() - alpha).max() / scale <= 1e-8
    # and it fits far better than zero growth with p0 = 1 (each new element at alpha = 0, a fresh prior)
    Xt = torch.rand(200, 4, generator=_gen(12), dtype=F64) * 2 - 1
    Yt = torch.stack([torch.sin(2 * Xt[:, 0]) * Xt[:, 1], torch.cos(Xt.sum(-1)) + Xt[:, 2] ** 2], -1)
    zero = KernelCritic(kernel=kernel, in_dim=4, out_dim=2, capacity=400, ald_threshold=1e-2, td_mode=mode)
    for x, y in zip(X, Y, strict=True):
        zero.add_to_dictionary(x)
        zero.rls_update(x, y)
    rmse = lambda c: float((c(Xt.unsqueeze(1)).squeeze(1) - Yt).pow(2).mean().sqrt())  # noqa: E731
    assert rmse(critic) < 0.5 * rmse(zero)


@pytest.mark.parametrize("mode,lam", [("bootstrap", 0.0), ("lstd", 0.0), ("lstd", 0.6)])
def test_krls_growth_batched_and_masked(mode, lam):
    # the same stream batched over learners equals each learner alone, and a masked learner is unchanged
    kernel = GaussianKernel(sigma=1.0)
    s = _stream(3, 60, 2, seed=13)
    make = lambda R: KernelCritic(kernel=kernel, in_dim=2, out_dim=2, capacity=30, ald_threshold=1e-2,  # noqa: E731
                                  growth="krls", td_mode=mode, trace_decay=lam, batch_shape=(R,) if R else ())
    batched = make(3)
    margins = []
    _drive(batched, s, margins=margins)
    # the premise of comparing the dictionaries: batched and alone, every ALD test decides the same way, since
    # each delta is farther from the threshold than the two computations' rounding (measured: at least 2.1e-5)
    assert min(margins) > 1e-6
    for r in range(3):
        alone = make(1)
        _drive(alone, s, sel=slice(r, r + 1))
        for name in BUFFERS:
            # points (copies of the inputs) and count (integers) are then exactly equal; Kinv, alpha and P differ
            # by the rounding of batched against one-learner kernels (the batch runs its K^-1 and P products on
            # the block kernels, a learner alone on MKL: other summation orders): measured at most 4.2e-11 of each
            # buffer's scale, at 1 and 2 threads, with MKL held to SSE4.2 (2.8e-11) or AVX2 and ATen to its default
            # or AVX2 kernels, and with the block kernels compiled for x86-64-v2, against the bound of 1e-9; since
            # P's RLS step is one block kernel (block_rls_) and K^-1's update another (block_add_pending_), at most
            # 5.4e-11 (ATen default, AVX2 and AVX-512 kernels, 1 and 2 threads); since a learner alone updates its
            # K^-1 on block_add_pending_ too (the same fma per entry; its products still on MKL), at most 4.2e-11
            # (the same six settings)
            ref = getattr(_whole(alone), name)
            torch.testing.assert_close(getattr(_whole(batched), name)[r : r + 1], ref, rtol=0,
                                       atol=1e-9 * float(ref.abs().max()))


def _krls_lstd_batch(kernel, X, Xn, Gc, D, done, gamma, lam, nu, mu):
    """From scratch (numpy): the dictionary by Engel's ALD test (no ridge), each sample's projection onto the
    dictionary of its step (the sample that entered is its own, e_new) and its successor's on the same one,
    zero-padded as the dictionary grows; then the LSTD(lambda) solution with forgetting mu and no prior:
    M theta = b with M = sum_t mu^(T-1-t) z_t V_t^T, b = sum_t mu^(T-1-t) z_t g_t, z_t = gamma lam z_{t-1}
    D_{t-1}^T + Phi_t^T, Phi_t = a_t^T kron I_n, V_t^T = Phi_t - gamma D_t^T (a'_t^T kron I_n). Returns the
    dictionary's indices, alpha = K^-1 theta (d, n) and M^-1."""
    k = lambda A, B: kernel(torch.as_tensor(A)[None], torch.as_tensor(B)[None])[0].numpy()  # noqa: E731
    X, Xn, Gc, D, done = X.numpy(), Xn.numpy(), Gc.numpy(), D.numpy(), done.numpy()
    n = X.shape[1]
    dic, Kinv, proj = [], np.zeros((0, 0)), []
    for t in range(len(X)):
        kt = k(X[t : t + 1], X[dic])[0] if dic else np.zeros(0)
        a = Kinv @ kt
        delta = k(X[t : t + 1], X[t : t + 1])[0, 0] - kt @ a
        if not dic or delta > nu:
            Kinv = np.block([[delta * Kinv + np.outer(a, a), -a[:, None]], [-a[None], np.ones((1, 1))]]) / delta
            dic.append(t)
            a = np.eye(len(dic))[-1]
        proj.append((a, Kinv @ k(Xn[t : t + 1], X[dic])[0]))
    d, eye = len(dic), np.eye(n)
    pad = lambda v: np.concatenate([v, np.zeros(d - len(v))])[None]  # noqa: E731
    M, b, z = np.zeros((d * n, d * n)), np.zeros(d * n), np.zeros((d * n, n))
    for t, (a, a_next) in enumerate(proj):
        Phi = np.kron(pad(a), eye)
        z = z + Phi.T
        M = mu * M + z @ (Phi - gamma * D[t].T @ np.kron(pad(a_next), eye))
        b = mu * b + z @ Gc[t]
        z = np.zeros_like(z) if done[t] else gamma * lam * z @ D[t].T
    return dic, Kinv @ np.linalg.solve(M, b).reshape(d, n), np.linalg.inv(M)


@pytest.mark.parametrize("lam,mu", [(0.0, 1.0), (0.6, 1.0), (0.6, 0.99)])
def test_krls_growth_in_lstd_mode_is_the_lstd_solution_over_the_projections(lam, mu):
    # online growth of the LSTD(lambda) critic (its P and weights extended at each new element, in closed
    # form) against the batch solution over the samples' projections, solved once at the end
    kernel, n, gamma = GaussianKernel(sigma=1.5), 2, 0.9
    s = _td_stream(300, n, seed=14)
    dic, alpha, Minv = _krls_lstd_batch(kernel, s["X"], s["Xn"], s["Gc"], s["D"], s["done"], gamma, lam, 0.05, mu)
    critic = KernelCritic(kernel=kernel, in_dim=n, out_dim=n, capacity=100, ald_threshold=0.05, ridge=0.0,
                          td_mode="lstd", growth="krls", trace_decay=lam, forgetting=mu)
    for t in range(300):
        critic.add_to_dictionary(s["X"][t])
        critic.td_update(s["X"][t], s["Xn"][t], s["Gc"][t], D=s["D"][t], gamma=gamma, done=s["done"][t])
    d = len(dic)
    assert d > 10 and torch.equal(critic.dictionary, s["X"][dic])  # the dictionary grew all along
    # within 1e-8 of each quantity's largest entry (a recursion against one solve: measured 2e-12 for alpha
    # and 3e-13 for P, at 1 and 2 threads)
    assert np.abs(critic.alpha[:d].numpy() - alpha).max() <= 1e-8 * np.abs(alpha).max()
    assert np.abs(critic.P[: d * n, : d * n].numpy() - Minv).max() <= 1e-8 * np.abs(Minv).max()


def _masked_td_batch(T, R, n, seed):
    """``T`` transitions of ``R`` runs in ``n`` dims: states, next states, cost gradients, ``D = 0.9 I``, a mask
    (90% learn) and trajectory ends (10%)."""
    g = _gen(seed)
    X = torch.randn(T, R, n, generator=g, dtype=F64)
    Xn = 0.9 * X + 0.1 * torch.randn(T, R, n, generator=g, dtype=F64)
    Gc, D = torch.randn(T, R, n, generator=g, dtype=F64), 0.9 * torch.eye(n, dtype=F64).expand(T, R, n, n)
    return X, Xn, Gc, D, torch.rand(T, R, generator=g) < 0.9, torch.rand(T, R, generator=g) < 0.1


@pytest.mark.parametrize("mode,lam", [("bootstrap", 0.0), ("lstd", 0.0), ("lstd", 0.6)])
def test_krls_growth_in_the_tensor_only_calls_equals_the_checked_ones(mode, lam):
    # ald_step and td_step over one slot past the fill (a compiled learning step's calls) against
    # add_to_dictionary and td_update, batched and masked, the trajectories' ends clearing the traces
    kernel, n, R = GaussianKernel(sigma=1.5), 2, 3
    X, Xn, Gc, D, mask, done = _masked_td_batch(120, R, n, seed=19)
    make = lambda: KernelCritic(kernel=kernel, in_dim=n, out_dim=n, capacity=40, ald_threshold=0.05,  # noqa: E731
                                td_mode=mode, growth="krls", trace_decay=lam, batch_shape=(R,))
    checked, tensor_only = make(), make()
    for t in range(120):
        checked.add_to_dictionary(X[t], mask=mask[t])
        checked.td_update(X[t], Xn[t], Gc[t], D=D[t], gamma=0.9, mask=mask[t], done=done[t])
        w = tensor_only.width(extra=1)
        tensor_only.ald_step(X[t], w, mask[t])
        tensor_only.td_step(X[t], Xn[t], Gc[t], D[t], 0.9, mask[t], w, done[t])
    assert int(checked.size.min()) > 5 and torch.equal(checked.count, tensor_only.count)
    for name in ("points", "Kinv", "alpha", "P"):
        # the same arithmetic over a wider block: measured at most 3.6e-14 of each buffer's scale (1 and 2 threads)
        ref = getattr(checked, name)
        torch.testing.assert_close(getattr(tensor_only, name), ref, rtol=0, atol=1e-10 * float(ref.abs().max()))


@pytest.mark.parametrize("mode,lam,R", [("bootstrap", 0.0, 4), ("bootstrap", 0.6, 4), ("lstd", 0.0, 4), ("bootstrap", 0.0, 1)])
def test_a_deferred_kinv_update_applied_after_the_td_step_equals_the_in_place_one(mode, lam, R, monkeypatch):
    # ald_step(defer=True), td_step, apply_deferred (OnlineLearner's fused step) against ald_step and td_step
    # with K^-1 updated in place: bitwise (the same rank-1 update on the runs that added, the TD step not reading
    # K^-1 with growth "zero"); the allocation grows on the way (from 8 slots); R = 1: a single learner, whose
    # pending update runs on the block kernel too
    monkeypatch.setattr(KernelCritic, "_FIRST_ALLOCATION", 8)
    kernel, n = GaussianKernel(sigma=1.5), 2
    X, Xn, Gc, D, mask, done = _masked_td_batch(150, R, n, seed=23)
    make = lambda: KernelCritic(kernel=kernel, in_dim=n, out_dim=n, capacity=60, ald_threshold=0.05,  # noqa: E731
                                td_mode=mode, trace_decay=lam, batch_shape=(R,))
    in_place, deferred = make(), make()
    some, none = 0, 0
    for t in range(150):
        w = in_place.width(extra=1)
        assert deferred.width(extra=1) == w
        in_place.ald_step(X[t], w, mask[t])
        in_place.td_step(X[t], Xn[t], Gc[t], D[t], 0.9, mask[t], w, done[t])
        before = deferred.Kinv.clone()
        added = deferred.ald_step(X[t], w, mask[t], defer=True)
        assert torch.equal(deferred.Kinv, before)  # left for apply_deferred
        deferred.td_step(X[t], Xn[t], Gc[t], D[t], 0.9, mask[t], w, done[t])
        deferred.apply_deferred()
        partly = added.any() and not added.all() if R > 1 else added.any()
        some, none = some + int(partly), none + int(not added.any())
        assert not deferred._pending_v.any()  # nothing left pending
        for name in ("points", "count", "Kinv", "alpha", "P", "trace"):
            assert torch.equal(getattr(deferred, name), getattr(in_place, name)), (t, name)
    assert some > 5 and none > 5  # steps where some runs added and others not (R = 1: added), and steps where none did
    assert int(in_place.size.min()) > 10 and in_place.allocated > 8


def test_a_deferred_kinv_update_needs_zero_growth():
    critic = KernelCritic(kernel=GaussianKernel(sigma=1.0), in_dim=2, out_dim=2, capacity=10, growth="krls")
    with pytest.raises(ValueError, match="defer=True.*growth='zero'"):
        critic.ald_step(torch.zeros(2, dtype=F64), critic.width(extra=1), defer=True)


# ------------------------------------------------------------- RLS-TD(lambda)
def _lstd_lambda_batch(kernel, dic, X, Xn, Gc, D, done, gamma, lam, p0):
    """Batch LSTD(lambda) of the vector TD equation with theta = vec(alpha^T) (slot-major), the prior
    p0 I: solves (I / p0 + sum_t E_t V_t^T) theta = sum_t E_t g_t with E_t = gamma lam E_{t-1} D_{t-1}^T +
    Phi_t^T, Phi(x) = k(x)^T kron I_n, V_t^T = Phi(x_t) - gamma D_t^T Phi(x_{t+1})."""
    n = X.shape[-1]
    feat = lambda x: kernel(x[None], dic)[0]  # noqa: E731
    Phi = lambda x: torch.kron(feat(x)[None], torch.eye(n, dtype=F64))  # (n, d n)  # noqa: E731
    N = dic.shape[0] * n
    A, b, E = torch.eye(N, dtype=F64) / p0, torch.zeros(N, dtype=F64), torch.zeros(N, n, dtype=F64)
    for t in range(len(X)):
        E = E + Phi(X[t]).T
        Vt = Phi(X[t]) - gamma * D[t].T @ Phi(Xn[t])
        A, b = A + E @ Vt, b + E @ Gc[t]
        E = torch.zeros_like(E) if done[t] else gamma * lam * E @ D[t].T
    return torch.linalg.solve(A, b).reshape(-1, n)


def _td_stream(T, n, seed):
    g = _gen(seed)
    A = 0.6 * torch.eye(n, dtype=F64) + 0.2 * torch.randn(n, n, generator=g, dtype=F64)
    X = torch.randn(T, n, generator=g, dtype=F64)
    return dict(X=X, Xn=X @ A.T + 0.1 * torch.randn(T, n, generator=g, dtype=F64),
                Gc=torch.randn(T, n, generator=g, dtype=F64), D=A.expand(T, n, n),
                done=torch.rand(T, generator=g) < 0.1)


@pytest.mark.parametrize("lam", [0.0, 0.6])
def test_lstd_lambda_equals_the_batch_solution(lam):
    kernel, n, gamma, p0 = GaussianKernel(sigma=1.5), 2, 0.9, 10.0
    s = _td_stream(80, n, seed=14)
    critic = KernelCritic(kernel=kernel, in_dim=n, out_dim=n, capacity=10, ald_threshold=0.05, p0=p0,
                          td_mode="lstd", trace_decay=lam)
    critic.build_dictionary(s["X"][:20])
    for t in range(80):
        critic.td_update(s["X"][t], s["Xn"][t], s["Gc"][t], D=s["D"][t], gamma=gamma, done=s["done"][t])
    w = int(critic.size)
    expected = _lstd_lambda_batch(kernel, critic.dictionary, s["X"], s["Xn"], s["Gc"], s["D"], s["done"],
                                  gamma, lam, p0)
    torch.testing.assert_close(critic.alpha[:w], expected, rtol=1e-8, atol=1e-10)


def test_bootstrap_lambda_applies_each_rls_correction_to_its_lambda_return():
    # from scratch: every past sample s keeps its RLS gain g_s and M_{s,t} = (gamma lam)^(t-s) D_s^T ...
    # D_{t-1}^T; the TD error of step t moves alpha by sum_s g_s (M_{s,t} delta_t)^T (the backward view of
    # regressing lambda(x_s) onto its lambda-return); a trajectory's end clears the past
    kernel, n, gamma, lam, p0 = GaussianKernel(sigma=1.5), 2, 0.9, 0.6, 2.0
    s = _td_stream(60, n, seed=15)
    critic = KernelCritic(kernel=kernel, in_dim=n, out_dim=n, capacity=10, ald_threshold=0.05, p0=p0,
                          trace_decay=lam)
    critic.build_dictionary(s["X"][:20])
    dic = critic.dictionary.clone()
    d = dic.shape[0]
    alpha, P, past = torch.zeros(d, n, dtype=F64), p0 * torch.eye(d, dtype=F64), []
    for t in range(60):
        critic.td_update(s["X"][t], s["Xn"][t], s["Gc"][t], D=s["D"][t], gamma=gamma, done=s["done"][t])
        phi, phin = kernel(s["X"][t][None], dic)[0], kernel(s["Xn"][t][None], dic)[0]
        delta = s["Gc"][t] + gamma * s["D"][t].T @ (alpha.T @ phin) - alpha.T @ phi
        g = P @ phi / (1.0 + phi @ P @ phi)
        past.append([g, torch.eye(n, dtype=F64)])
        alpha = alpha + sum(torch.outer(gs, M @ delta) for gs, M in past)
        P = P - torch.outer(P @ phi, P @ phi) / (1.0 + phi @ P @ phi)
        past = [] if s["done"][t] else [[gs, gamma * lam * M @ s["D"][t].T] for gs, M in past]
    torch.testing.assert_close(critic.alpha[:d], alpha, rtol=1e-10, atol=1e-12)
    if s["done"][59]:
        assert critic.trace.abs().max() == 0


def test_trace_is_cleared_at_a_trajectorys_end_and_masked_learners_keep_theirs():
    critic = _critic(trace_decay=0.5, batch_shape=(2,))
    x = torch.randn(2, 2, generator=_gen(16), dtype=F64)
    critic.add_to_dictionary(x)
    critic.td_update(x, 0.9 * x, x, gamma=0.9)
    assert (critic.trace.abs().sum((-3, -2, -1)) > 0).all()
    before = critic.trace[1].clone()
    critic.td_update(x, 0.9 * x, x, gamma=0.9, mask=torch.tensor([True, False]), done=torch.tensor([True, True]))
    assert critic.trace[0].abs().max() == 0 and torch.equal(critic.trace[1], before)


@pytest.mark.parametrize("mode", MODES)
def test_lambda_zero_is_rls_td_zero(mode):
    # trace_decay = 0 keeps no trace; a trace cleared after every step gives the same weights
    s = _td_stream(40, 2, seed=17)
    plain = _critic(td_mode=mode)
    traced = _critic(td_mode=mode, trace_decay=0.7)
    for c in (plain, traced):
        for t in range(40):
            c.add_to_dictionary(s["X"][t])
            c.td_update(s["X"][t], s["Xn"][t], s["Gc"][t], D=s["D"][t], gamma=0.9, done=torch.tensor(True))
    assert plain.trace.numel() == 0
    torch.testing.assert_close(traced.alpha, plain.alpha, rtol=1e-12, atol=1e-14)


# ------------------------------------------------------ forgetting without wind-up
@pytest.mark.parametrize("mode", MODES)
def test_forgetting_divides_the_filled_block_in_both_forms(mode):
    # P /= mu on the learning runs' filled slots, the unfilled diagonal kept at p0: the eager form (in place)
    # and the compiled one (out of place, one write), each dividing P's filled rows only, give these numbers
    # exactly (an unfilled row holds only its p0, so the row division is the block's)
    critic = _critic(td_mode=mode, forgetting=0.9, p0=3.0, batch_shape=(3,), capacity=8)
    g = _gen(31)
    for _ in range(4):
        critic.add_to_dictionary(torch.randn(3, 2, generator=g, dtype=F64), mask=torch.tensor([True, True, False]))
    w, r = int(critic.count.max()) + 1, critic.reps
    N = w * r
    S = torch.randn(3, N, N, generator=g, dtype=F64)
    filled = critic._fill[:, :w].repeat_interleave(r, dim=-1)
    both = filled.unsqueeze(-1) * filled.unsqueeze(-2)  # the coupled, filled block; the rest p0 I
    block = torch.where(both > 0, S @ S.mT, 3.0 * torch.eye(N, dtype=F64))
    critic.P[:, :N, :N] = block
    mask = torch.tensor([True, False, True])
    expected = torch.where(mask.view(3, 1, 1), block / 0.9, block)
    expected = torch.where(torch.eye(N, dtype=torch.bool) & (filled == 0).unsqueeze(-1), 3.0, expected)
    eager = copy.deepcopy(critic)
    eager._forget(mask, w)
    assert torch.equal(eager.P[:, :N, :N], expected)
    compiled = copy.deepcopy(critic)
    with unittest.mock.patch.object(torch.compiler, "is_compiling", return_value=True):
        compiled._forget(mask, w)  # the out-of-place form a compiled step traces
    assert torch.equal(compiled.P, eager.P)
    assert int(critic.count[2]) < int(critic.count[0])  # run 2 has unfilled slots inside the block


@pytest.mark.parametrize("mode,steps", [("bootstrap", 100_000), ("lstd", 20_000)])  # lstd's steps cost more
def test_bounded_forgetting_keeps_P_bounded_under_poor_excitation(mode, steps):
    # 10^5 RLS steps with forgetting 0.99 on one state, slightly perturbed: plain exponential forgetting
    # inflates P without bound in the feature directions it does not excite (0.99^-t); the bounded form
    # keeps P finite, symmetric, positive definite and its trace within p0 per filled slot (and output)
    g = _gen(18)
    dirs = torch.randn(3, 2, generator=g, dtype=F64)
    make = lambda b: _critic(td_mode=mode, forgetting=0.99, p0=1.0, bounded_forgetting=b, capacity=3)  # noqa: E731
    bounded, plain = make(True), make(False)
    for c in (bounded, plain):
        c.build_dictionary(dirs)
    xs = torch.tensor([0.3, -0.2], dtype=F64) + 1e-6 * torch.randn(steps, 2, generator=g, dtype=F64)
    for i, x in enumerate(xs):
        bounded.rls_update(x, x)
        if i < 3000:  # enough to show the wind-up
            plain.rls_update(x, x)
    N = bounded.P.shape[-1]
    P = bounded.P
    assert torch.isfinite(P).all()
    if mode == "bootstrap":
        # exactly symmetric by construction: each step is P_ij - v_i v_j (addcmul; products commute, with or
        # without FMA) and elementwise scalings, from the symmetric p0 I
        assert torch.equal(P, P.mT)
    else:
        # lstd's P -= G (V^T P) sums the mirrored entries in other orders: symmetric to rounding. Measured exactly
        # symmetric (asymmetry 0.0) at 1 and 2 threads and with MKL held to SSE4.2 or AVX2 and ATen to its default
        # or AVX2 kernels; the bound leaves 1e-12 of P's scale for another CPU's rounding
        torch.testing.assert_close(P, P.mT, rtol=0, atol=1e-12 * float(P.abs().max()))
    assert torch.linalg.eigvalsh(0.5 * (P + P.mT)).min() > 0
    assert float(P.diagonal().sum()) <= 1.0 * N * (1 + 1e-9)
    assert float(plain.P.diagonal().sum()) > 1e6 * N


def test_bounded_trace_turns_but_never_grows():
    # an expanding D (|gamma lambda D| = 2.7 > 1) inflates the plain trace geometrically; the bounded one
    # stays within |U| / (1 - gamma lambda) (|U| <= sqrt(n) p0 |k| here: P <= p0 I, one element, k <= 1);
    # a contracting D leaves the two equal
    x = torch.tensor([[0.3, -0.2]], dtype=F64)
    expanding = 3.0 * torch.tensor([[0.8, 0.6], [-0.6, 0.8]], dtype=F64)  # a rotation times 3
    norms = {}
    for bounded in (False, True):
        critic = _critic(trace_decay=0.9, bounded_trace=bounded)
        critic.build_dictionary(x)
        for _ in range(30):
            critic.td_update(x[0], 0.9 * x[0], x[0], D=expanding, gamma=1.0)
        norms[bounded] = float(critic.trace.norm())
    assert norms[False] > 1e10
    assert norms[True] <= 2**0.5 * 1.0 / (1 - 0.9)
    contracting = 0.5 * torch.eye(2, dtype=F64)
    runs = []
    for bounded in (False, True):
        critic = _critic(trace_decay=0.6, bounded_trace=bounded)
        critic.build_dictionary(x)
        for _ in range(10):
            critic.td_update(x[0], 0.9 * x[0], x[0], D=contracting, gamma=0.9)
        runs.append(critic.alpha.clone())
    assert torch.equal(*runs)


# ------------------------------------------------------ per-run block kernels
needs_blocks = pytest.mark.skipif(not blocks.available(), reason="the block kernels could not be built here (no C compiler)")


@needs_blocks
def test_block_kernels_equal_the_dense_products_on_each_runs_block_and_leave_the_rest():
    # M x and ((P - v v^T) / rows) shrink on each run's leading n x n block, against the dense formulas; the
    # padding (every entry outside a run's block) bitwise untouched; n = 0 leaves a run as it is
    R, a, w = 5, 12, 9
    g = _gen(40)
    n = torch.tensor([0, 3, 9, 5, 1])
    A = torch.randn(R, a, a, generator=g, dtype=F64)
    M = A + A.mT
    x = torch.randn(R, w, generator=g, dtype=F64)
    v = torch.randn(R, w, generator=g, dtype=F64)
    rows = 0.9 + 0.1 * torch.rand(R, w, generator=g, dtype=F64)
    shrink = 0.5 + torch.rand(R, generator=g, dtype=F64)
    y = blocks.block_symv(M, x, n)
    P = M.clone()
    blocks.block_rank1_scale_(P, v, rows, shrink, n)
    for r in range(R):
        k = int(n[r])
        want = torch.zeros(w, dtype=F64)
        want[:k] = M[r, :k, :k] @ x[r, :k]
        torch.testing.assert_close(y[r], want, rtol=1e-14, atol=1e-14 * float(M.abs().max() * x.abs().max()) * w)
        block = ((M[r, :k, :k] - torch.outer(v[r, :k], v[r, :k])) / rows[r, :k, None]) * shrink[r]
        torch.testing.assert_close(P[r, :k, :k], block, rtol=0, atol=0)  # the same operations, element by element
        outside = torch.ones(a, a, dtype=torch.bool)
        outside[:k, :k] = False
        assert torch.equal(P[r][outside], M[r][outside])
    clamped = M.clone()  # a size beyond the vectors' w entries is w
    blocks.block_rank1_scale_(clamped, v, rows, shrink, torch.tensor([0, 3, a, 5, 1]))
    assert torch.equal(clamped, P)
    assert torch.equal(blocks.block_symv(M, x, torch.tensor([0, 3, a, 5, 1])), y)
    with pytest.raises(TypeError, match="float64"):
        blocks.block_symv(M.float(), x.float(), n)


@needs_blocks
def test_the_pending_kinv_kernel_adds_v_v_t_where_one_is_pending_only():
    # K += v v^T on each run's leading n block where v is not zero there, then v = 0; runs with a zero v (or n = 0)
    # and every entry outside the blocks bitwise untouched; one rounding per entry (a fused multiply-add): within
    # one ulp of the exact sum, as measured against Fraction arithmetic below
    from fractions import Fraction

    R, a, w = 5, 10, 8
    g = _gen(44)
    K0 = torch.randn(R, a, a, generator=g, dtype=F64)
    v0 = torch.randn(R, w, generator=g, dtype=F64)
    n = torch.tensor([4, 8, 3, 0, 6])
    v0[torch.arange(w) >= n.unsqueeze(-1)] = 0.0  # zero beyond each run's n, as a pending v is
    v0[2] = 0.0  # nothing pending
    K, v = K0.clone(), v0.clone()
    blocks.block_add_pending_(K, v, n)
    assert not v.any()
    for r in range(R):
        k = int(n[r]) if v0[r].any() else 0
        outside = torch.ones(a, a, dtype=torch.bool)
        outside[:k, :k] = False
        assert torch.equal(K[r][outside], K0[r][outside])
        for i in range(k):
            for j in range(k):
                exact = float(Fraction(K0[r, i, j].item()) + Fraction(v0[r, i].item()) * Fraction(v0[r, j].item()))
                assert abs(K[r, i, j].item() - exact) <= math.ulp(exact)


@needs_blocks
@pytest.mark.parametrize("mu,bound", [(1.0, math.inf), (0.99, math.inf), (0.99, 0.5), (0.9, 100.0)])
def test_the_fused_rls_kernel_is_eqs_15_and_17_on_each_runs_block(mu, bound):
    # block_rls_ against the RLS step written out densely on each run's block: the gain P x / (mu + x^T P x), P's
    # update ((P - v v^T) / mu) scaled so its trace is at most bound * n; the padding bitwise untouched; n = 0 keeps
    # a run's P and gives it a zero gain. bound 0.5 scales every run's block here, bound 100 none; measured: 6.7e-16 at most
    R, a, w = 6, 12, 9
    g = _gen(43)
    n = torch.tensor([0, 3, 9, 5, 1, 12])
    A = torch.randn(R, a, a, generator=g, dtype=F64)
    P0 = A @ A.mT / a + torch.eye(a, dtype=F64)  # symmetric positive definite, as P is
    x = torch.randn(R, w, generator=g, dtype=F64)
    P = P0.clone()
    gain = blocks.block_rls_(P, x, n, mu, bound)
    scaled = 0
    for r in range(R):
        k = min(int(n[r]), w)
        block, xr = P0[r, :k, :k], x[r, :k]
        y = block @ xr
        d = mu + xr @ y
        want_gain = torch.zeros(w, dtype=F64)
        want_gain[:k] = y / d
        new = (block - torch.outer(y, y) / d) / mu
        if k and float(new.diagonal().sum()) > bound * k:
            new, scaled = new * (bound * k / new.diagonal().sum()), scaled + 1
        torch.testing.assert_close(gain[r], want_gain, rtol=0, atol=1e-14 * (1 + float(want_gain.abs().max())))
        torch.testing.assert_close(P[r, :k, :k], new, rtol=0, atol=1e-14 * (1 + float(P0[r].abs().max())))
        outside = torch.ones(a, a, dtype=torch.bool)
        outside[:k, :k] = False
        assert torch.equal(P[r][outside], P0[r][outside])
    assert scaled == (5 if bound == 0.5 else 0)
    with pytest.raises(ValueError, match="forgetting factor"):
        blocks.block_rls_(P, x, n, 0.0)


def _learn_stream(critic: KernelCritic, steps: int, seed: int) -> None:
    """ALD and RLS-TD steps of a batch of learners whose dictionaries grow at different rates (their states
    spread more or less widely), some learners masked out and some trajectories ending on each step."""
    g = _gen(seed)
    R = critic.batch_shape[0]
    spread = (0.1 + 0.15 * torch.arange(R, dtype=F64)).unsqueeze(-1)
    for _ in range(steps):
        x = spread * torch.randn(R, critic.in_dim, generator=g, dtype=F64)
        xn = x + 0.1 * torch.randn(R, critic.in_dim, generator=g, dtype=F64)
        D = torch.eye(critic.in_dim, dtype=F64) + 0.05 * torch.randn(R, critic.in_dim, critic.in_dim, generator=g, dtype=F64)
        mask, done = torch.rand(R, generator=g) > 0.2, torch.rand(R, generator=g) > 0.95
        critic.add_to_dictionary(x, mask=mask)
        critic.td_update(x, xn, torch.randn(R, critic.in_dim, generator=g, dtype=F64), D, gamma=0.95, mask=mask, done=done)


@needs_blocks
@pytest.mark.parametrize("settings", [{}, {"forgetting": 0.99}, {"forgetting": 0.99, "bounded_forgetting": True, "trace_decay": 0.8},
                                      {"trace_decay": 0.6, "p0": 100.0}, {"forgetting": 1.0, "bounded_forgetting": True}])
def test_a_batch_learns_on_its_runs_blocks_what_it_learns_on_the_batchs_widest(settings):
    # the block kernels (each run's own dictionary) against the dense code (the batch's widest block) on learners
    # whose dictionaries differ in size: the same dictionaries exactly, the weights, K^-1 and P to rounding
    made = []
    for native in (True, False):
        critic = _critic(in_dim=4, out_dim=4, capacity=80, batch_shape=(4,), **settings)
        critic._native = native
        _learn_stream(critic, 150, seed=41)
        made.append(critic)
    blocked, dense = made
    assert blocked._blocks() and not dense._blocks()
    sizes = blocked.count
    assert torch.equal(sizes, dense.count) and len(set(sizes.tolist())) == 4 and int(sizes.min()) < int(sizes.max()) // 2
    assert torch.equal(blocked.points, dense.points)
    # K^-1's update is a fused multiply-add per entry on the block kernel, as ATen's addcmul_ rounds it on a CPU with
    # FMA (identical here, measured 0.0); where ATen's kernels do not fuse it (ATEN_CPU_CAPABILITY=default) the two
    # round apart, 5.4e-11 of K^-1's scale after 150 steps (measured; its rank-1 updates cancel: entries up to 6e3)
    for name, bound in (("alpha", 1e-12), ("Kinv", 1e-9), ("P", 1e-12)):
        ours, ref = getattr(blocked, name), getattr(dense, name)
        err = float((ours - ref).abs().max() / ref.abs().max())
        assert err <= bound, f"{name}: relative difference {err:.2e}"


@pytest.mark.parametrize("how", ["no compiler", "switched off"])
def test_without_the_block_kernels_a_batch_runs_the_dense_code(tmp_path, how):
    # a machine without a C compiler (a warning says so) or TORCHRL_KDHP_NATIVE=0: the critic learns on its dense code
    code = (
        "import torch\n"
        "from torchrl_kdhp.critics import KernelCritic, blocks\n"
        "from torchrl_kdhp.kernels import GaussianKernel\n"
        "c = KernelCritic(kernel=GaussianKernel(sigma=1.0), in_dim=2, out_dim=2, capacity=12, batch_shape=(3,), forgetting=0.99)\n"
        "x = torch.randn(3, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)\n"
        "c.add_to_dictionary(x)\n"
        "c.td_update(x, 0.9 * x, x, gamma=0.9)\n"
        "assert not blocks.available() and not c._blocks() and bool(torch.isfinite(c.alpha).all())\n"
        "print('dense')\n"
    )
    env = {**os.environ, "TORCHRL_KDHP_CACHE_DIR": str(tmp_path / "cache")}
    env.update({"CC": str(tmp_path / "no-such-cc")} if how == "no compiler" else {"TORCHRL_KDHP_NATIVE": "0"})
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and run.stdout.strip() == "dense", run.stderr[-2000:]
    assert ("could not be built" in run.stderr) == (how == "no compiler")
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").glob("*.so"))


def test_an_unpickled_critic_decides_the_block_kernels_on_the_machine_that_loads_it():
    critic = _critic(batch_shape=(3,), forgetting=0.99)
    critic._native = not blocks.available()  # as if pickled on a machine that differs from this one
    loaded = torch.load(io.BytesIO(_pickled(critic)), weights_only=False)
    assert loaded._native == blocks.available()
    x = torch.randn(3, 2, generator=_gen(42), dtype=F64)
    loaded.add_to_dictionary(x)
    loaded.td_update(x, 0.9 * x, x, gamma=0.9)
    assert bool(torch.isfinite(loaded.alpha).all())


def _pickled(module: torch.nn.Module) -> bytes:
    buffer = io.BytesIO()
    torch.save(module, buffer)
    return buffer.getvalue()
