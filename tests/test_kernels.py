from __future__ import annotations

import math

import pytest
import torch

from torchrl_kdhp.kernels import (
    GaussianKernel,
    LinearGaussianKernel,
    LinearKernel,
    OddKernel,
    PolynomialKernel,
    SigmoidKernel,
)

KERNELS = [
    LinearKernel(),
    PolynomialKernel(degree=3),
    GaussianKernel(sigma=0.7),
    SigmoidKernel(k=0.5, theta=0.3),
    LinearGaussianKernel(sigma=0.7, weight=0.4),
    OddKernel(GaussianKernel(sigma=0.7)),
    OddKernel(LinearGaussianKernel(sigma=1.1, weight=2.0, scale=[0.5, 1.0, 2.0, 0.25])),
]


def _pointwise(kernel, x, y):
    """The paper's formula evaluated on one pair of 1-D points, eqs. (30)-(33); the sums and odd parts."""
    if isinstance(kernel, OddKernel):
        return _pointwise(kernel.base, x, y) - _pointwise(kernel.base, x, -y)
    if kernel.scale is not None:
        x, y = x / kernel.scale, y / kernel.scale
    dot = float(x @ y)
    if isinstance(kernel, LinearGaussianKernel):
        return kernel.weight * dot + math.exp(-float(((x - y) ** 2).sum()) / (2 * kernel.sigma**2))
    if isinstance(kernel, LinearKernel):
        return dot
    if isinstance(kernel, PolynomialKernel):
        return (1.0 + dot) ** kernel.degree
    if isinstance(kernel, GaussianKernel):
        return math.exp(-float(((x - y) ** 2).sum()) / (2 * kernel.sigma**2))
    return math.tanh(kernel.k * dot + kernel.theta)


@pytest.mark.parametrize("kernel", KERNELS, ids=lambda k: type(k).__name__)
def test_gram_matches_pointwise_formula(kernel):
    g = torch.Generator().manual_seed(0)
    X = torch.randn(3, 5, 4, generator=g, dtype=torch.float64)
    Y = torch.randn(3, 6, 4, generator=g, dtype=torch.float64)
    K = kernel(X, Y)
    assert K.shape == (3, 5, 6)
    for b in range(3):
        for i in range(5):
            for j in range(6):
                assert K[b, i, j].item() == pytest.approx(_pointwise(kernel, X[b, i], Y[b, j]), rel=1e-12, abs=1e-12)
    diag = kernel.diag(X)
    assert diag.shape == (3, 5)
    torch.testing.assert_close(diag, torch.diagonal(kernel(X, X), dim1=-2, dim2=-1), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kernel", KERNELS, ids=lambda k: type(k).__name__)
def test_broadcast_leading_dims(kernel):
    g = torch.Generator().manual_seed(1)
    X = torch.randn(2, 1, 3, 4, generator=g, dtype=torch.float64)
    Y = torch.randn(5, 7, 4, generator=g, dtype=torch.float64)
    K = kernel(X, Y)
    assert K.shape == (2, 5, 3, 7)
    torch.testing.assert_close(K[1, 4], kernel(X[1, 0], Y[4]))


@pytest.mark.parametrize("cls,kw", [(LinearKernel, {}), (PolynomialKernel, {"degree": 2}),
                                    (GaussianKernel, {"sigma": 1.8}), (SigmoidKernel, {"k": 1.0, "theta": 1.0}),
                                    (LinearGaussianKernel, {"sigma": 1.8, "weight": 0.5})])
def test_scale_divides_inputs(cls, kw):
    scale = [0.2, 0.2, 0.1, 0.5]
    g = torch.Generator().manual_seed(2)
    X = torch.randn(4, 4, generator=g, dtype=torch.float64)
    Y = torch.randn(6, 4, generator=g, dtype=torch.float64)
    s = torch.tensor(scale, dtype=torch.float64)
    scaled, plain = cls(scale=scale, **kw), cls(**kw)
    torch.testing.assert_close(scaled(X, Y), plain(X / s, Y / s), rtol=1e-13, atol=1e-13)
    torch.testing.assert_close(scaled.diag(X), plain.diag(X / s), rtol=1e-13, atol=1e-13)


def test_scale_is_a_buffer_that_moves_with_dtype():
    k = GaussianKernel(sigma=1.0, scale=[1.0, 2.0])
    assert "scale" in dict(k.named_buffers())
    assert k.to(torch.float32).scale.dtype == torch.float32


@pytest.mark.parametrize("kernel", KERNELS, ids=lambda k: type(k).__name__)
def test_gradcheck_in_inputs(kernel):
    g = torch.Generator().manual_seed(3)
    X = torch.randn(2, 3, 4, generator=g, dtype=torch.float64, requires_grad=True)
    Y = torch.randn(2, 5, 4, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(kernel, (X, Y))
    assert torch.autograd.gradcheck(kernel.diag, (X,))


@pytest.mark.parametrize(
    "make,error,match",
    [
        (lambda: GaussianKernel(sigma=-1.0), ValueError, r"kernel\.sigma must be a number in \(0, 1e\+150\], got -1\.0"),
        (lambda: GaussianKernel(sigma=0.0), ValueError, r"kernel\.sigma must be a number in \(0, 1e\+150\]"),
        (lambda: GaussianKernel(sigma="wide"), TypeError, r"kernel\.sigma must be a number in \(0, 1e\+150\], got 'wide' \(str\)"),
        (lambda: PolynomialKernel(degree=0), ValueError, r"kernel\.degree must be an integer >= 1"),
        (lambda: PolynomialKernel(degree=2.5), TypeError, r"kernel\.degree must be an integer >= 1"),
        (lambda: SigmoidKernel(k=0.0), ValueError, r"kernel\.k must be a number > 0"),
        (lambda: SigmoidKernel(theta=float("nan")), ValueError, r"kernel\.theta must be a finite number"),
        (lambda: LinearKernel(scale=[1.0, 0.0]), ValueError, r"kernel\.scale must be > 0"),
        (lambda: LinearKernel(scale=[[1.0]]), ValueError, r"kernel\.scale must be a 1-D"),
        (lambda: LinearGaussianKernel(weight=0.0), ValueError, r"kernel\.weight must be a number > 0, got 0\.0"),
    ],
)
def test_invalid_hyperparameters(make, error, match):
    with pytest.raises(error, match=match):
        make()


def test_scale_length_mismatch():
    with pytest.raises(ValueError, match=r"len\(kernel\.scale\) = 2"):
        LinearKernel(scale=[1.0, 2.0])(torch.zeros(1, 3), torch.zeros(1, 3))


@pytest.mark.parametrize("base", [GaussianKernel(sigma=0.9), LinearGaussianKernel(sigma=1.8, weight=0.3),
                                  PolynomialKernel(degree=2)], ids=lambda k: type(k).__name__)
def test_odd_kernel_is_a_mercer_kernel_of_odd_functions(base):
    kernel = OddKernel(base)
    g = torch.Generator().manual_seed(4)
    X = torch.randn(40, 4, generator=g, dtype=torch.float64)
    # positive semi-definite gram (the kernel of the features (phi(x) - phi(-x)) / sqrt(2))
    eig = torch.linalg.eigvalsh(kernel(X, X))
    assert eig.min() > -1e-10 * eig.max()
    # every sum_i alpha_i k(x, x_i) is odd and vanishes at 0
    alpha = torch.randn(40, 3, generator=g, dtype=torch.float64)
    f = lambda x: kernel(x, X) @ alpha  # noqa: E731
    Z = torch.randn(7, 4, generator=g, dtype=torch.float64)
    torch.testing.assert_close(f(-Z), -f(Z), rtol=1e-12, atol=1e-12)
    assert f(torch.zeros(1, 4, dtype=torch.float64)).abs().max() == 0.0
    assert kernel.config() == {"type": "OddKernel", "base": base.config()}


def test_odd_kernel_refuses_an_odd_kernel():
    with pytest.raises(ValueError, match="OddKernel's base"):
        OddKernel(OddKernel(GaussianKernel()))


def test_config_identifies_kernel():
    assert GaussianKernel(sigma=0.9, scale=[1.0]).config() == {"type": "GaussianKernel", "sigma": 0.9, "scale": [1.0]}
    assert PolynomialKernel(degree=2).config() != PolynomialKernel(degree=3).config()
