from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from scipy.linalg import solve_discrete_are, solve_discrete_lyapunov

from torchrl_kdhp.critics import KernelCritic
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


def _naive_ald(kernel, samples, threshold, capacity):
    """ALD Steps 1-4 with a fresh solve each step (eqs. 10-12), indices of accepted samples."""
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
    # the same greedy choice as a from-scratch ALD
    torch.testing.assert_close(Dm, samples[_naive_ald(kernel, samples, threshold, 300)], rtol=0, atol=0)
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
    scale = Kinv_direct.abs().max()
    torch.testing.assert_close(critic.Kinv[:size, :size] / scale, Kinv_direct / scale, rtol=0, atol=tol)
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
def test_rls_equals_closed_form_ridge_solution(mode):
    g = _gen(3)
    p0 = 10.0
    critic = _critic(in_dim=3, out_dim=2, capacity=40, ald_threshold=1e-2, p0=p0, td_mode=mode)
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


def _drive(critic, s, sel=slice(None)):
    for t in range(s["x"].shape[0]):
        mask = s["mask"][t][sel]
        x = s["x"][t][sel]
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
            torch.testing.assert_close(getattr(batched, name)[r], getattr(single, name), rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("mode", MODES)
def test_padding_stays_p0_identity_and_zero_alpha(mode):
    critic = _critic(batch_shape=(2,), capacity=30, forgetting=0.95, p0=2.0, td_mode=mode)
    _drive(critic, _stream(2, 15, 2, seed=8))
    n = critic.out_dim
    for r in range(2):
        s = int(critic.size[r])
        assert s < 30
        assert torch.count_nonzero(critic.alpha[r, s:]) == 0
        # unfilled theta indices: slots >= s (for every output in "lstd", slot-major: i n + j)
        idx = torch.arange(critic.P.shape[-1]) // (critic.P.shape[-1] // 30) >= s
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
        (dict(capacity=0), r"critic\.capacity must be a positive int"),
        (dict(ald_threshold=0.0), r"critic\.ald_threshold must be > 0"),
        (dict(ald_threshold=-1.0), r"critic\.ald_threshold must be > 0"),
        (dict(p0=0.0), r"critic\.p0 must be > 0"),
        (dict(forgetting=0.0), r"critic\.forgetting must be in \(0, 1\]"),
        (dict(forgetting=1.5), r"critic\.forgetting must be in \(0, 1\]"),
        (dict(td_mode="gradient"), r"critic\.td_mode must be one of"),
        (dict(ridge=-1.0), r"critic\.ridge must be >= 0"),
        (dict(in_dim=0), r"critic\.in_dim must be a positive int"),
        (dict(kernel=GaussianKernel(scale=[1.0, 1.0, 1.0])), r"kernel\.scale must have length in_dim = 2"),
    ],
)
def test_invalid_config(kw, match):
    with pytest.raises(ValueError, match=match):
        _critic(**kw)


def test_kernel_sigma_validation():
    with pytest.raises(ValueError, match=r"kernel\.sigma must be > 0, got -1\.0"):
        _critic(kernel=GaussianKernel(sigma=-1.0))


def test_mismatched_shapes():
    c = _critic(batch_shape=(3,))
    x = torch.zeros(3, 2, dtype=F64)
    with pytest.raises(ValueError, match=r"x must have shape \(3, 2\)"):
        c.add_to_dictionary(torch.zeros(3, 5, dtype=F64))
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
