"""Mercer kernels of the paper, eqs. (30)-(33), over batched point sets.

Every kernel maps two batched point sets ``X (*, a, n)`` and ``Y (*, b, n)``
to their gram matrix ``(*, a, b)`` (leading dims broadcast) and has a cheap
``diag(X (*, a, n)) -> (*, a)`` for ``k(x, x)``. An optional per-dimension
``scale`` divides the inputs before the kernel is applied (the pendulum's state
components differ 10x-100x in magnitude). All kernels are differentiable in
their inputs.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
from torch import nn

from torchrl_kdhp.validation import POSITIVE, POSITIVE_INT, REAL, SCALE, check, check_config, one_of, positive, setting

__all__ = [
    "KERNELS", "make_kernel", "check_kernel_config", "Kernel", "LinearKernel", "PolynomialKernel", "GaussianKernel", "LinearGaussianKernel", "SigmoidKernel",
    "OddKernel",
]


class Kernel(nn.Module):
    """Base class: input scaling, shape handling and the config used in checkpoints.

    Subclasses implement the formula on scaled inputs in ``_gram(X, Y)`` and
    ``_diag(X)``; hyperparameters are plain floats, the ``scale`` is a buffer so
    it follows ``.to(dtype=..., device=...)``.

    Args:
        scale (sequence of float or torch.Tensor, optional): per-dimension input
            scale of length n, every entry > 0; inputs are divided by it. Stored
            as a float64 buffer (the library's default precision; ``.to()``
            converts it). Defaults to ``None`` (no scaling).
    """

    def __init__(self, *, scale: Sequence[float] | torch.Tensor | None = None) -> None:
        super().__init__()
        if scale is not None:
            scale = torch.as_tensor(scale, dtype=torch.float64).detach().clone()
            if scale.ndim != 1 or scale.numel() == 0:
                raise ValueError(
                    f"kernel.scale must be a 1-D sequence of length n, got shape {tuple(scale.shape)}"
                )
            if not bool(torch.all(scale > 0)) or not bool(torch.all(torch.isfinite(scale))):
                raise ValueError(f"kernel.scale must be > 0 in every entry, got {scale.tolist()}")
        self.register_buffer("scale", scale)

    def _scaled(self, X: torch.Tensor) -> torch.Tensor:
        if self.scale is None:
            return X
        if X.shape[-1] != self.scale.shape[0]:
            raise ValueError(
                f"kernel input last dim must equal len(kernel.scale) = {self.scale.shape[0]}, "
                f"got {X.shape[-1]}"
            )
        return X / self.scale

    def forward(self, X: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
        """Gram matrix ``k(X (*, a, n), Y (*, b, n)) -> (*, a, b)``."""
        return self._gram(self._scaled(X), self._scaled(Y))

    def diag(self, X: torch.Tensor) -> torch.Tensor:
        """``k(x, x)`` for every point: ``X (*, a, n) -> (*, a)``."""
        return self._diag(self._scaled(X))

    def _gram(self, X: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _diag(self, X: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _hparams(self) -> dict[str, float | int]:
        return {}

    def config(self) -> dict:
        """The kernel's identity (type, hyperparameters, scale) as plain Python values."""
        scale = None if self.scale is None else self.scale.tolist()
        return {"type": type(self).__name__, **self._hparams(), "scale": scale}

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self._hparams().items())


class LinearKernel(Kernel):
    """Linear kernel ``k(x, y) = x . y``, eq. (30).

    Examples:
        >>> import torch
        >>> k = LinearKernel(scale=[1.0, 2.0]).to(torch.float32)
        >>> k(torch.tensor([[1.0, 2.0]]), torch.tensor([[3.0, 4.0], [0.0, 1.0]]))
        tensor([[5.0000, 0.5000]])
        >>> k.diag(torch.tensor([[1.0, 2.0]]))
        tensor([2.])
    """

    def _gram(self, X: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
        return X @ Y.mT  # eq. (30)

    def _diag(self, X: torch.Tensor) -> torch.Tensor:
        return (X * X).sum(-1)


class PolynomialKernel(Kernel):
    """Polynomial kernel ``k(x, y) = (1 + x . y)^d``, eq. (31).

    Args:
        degree (int): the degree d, a positive integer. Defaults to 2.
        scale: see :class:`Kernel`.

    Examples:
        >>> import torch
        >>> k = PolynomialKernel(degree=2)
        >>> k(torch.tensor([[1.0, 2.0]]), torch.tensor([[3.0, 4.0]]))
        tensor([[144.]])
    """

    def __init__(self, *, degree: int = 2, scale: Sequence[float] | torch.Tensor | None = None) -> None:
        check("kernel.degree", degree, POSITIVE_INT)
        super().__init__(scale=scale)
        self.degree = degree

    def _gram(self, X: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
        return (1.0 + X @ Y.mT).pow(self.degree)  # eq. (31)

    def _diag(self, X: torch.Tensor) -> torch.Tensor:
        return (1.0 + (X * X).sum(-1)).pow(self.degree)

    def _hparams(self) -> dict[str, float | int]:
        return {"degree": self.degree}


class GaussianKernel(Kernel):
    """Gaussian kernel ``k(x, y) = exp(-||x - y||^2 / (2 sigma^2))``, eq. (32).

    Args:
        sigma (float): the width, > 0. The paper's best is 1.8 (Table I).
            Defaults to 1.8.
        scale: see :class:`Kernel`.

    Examples:
        >>> import torch
        >>> k = GaussianKernel(sigma=1.0)
        >>> X = torch.zeros(1, 2)
        >>> k(X, torch.tensor([[0.0, 0.0], [1.0, 1.0]]))
        tensor([[1.0000, 0.3679]])
        >>> k.diag(torch.randn(3, 2))
        tensor([1., 1., 1.])
    """

    def __init__(self, *, sigma: float = 1.8, scale: Sequence[float] | torch.Tensor | None = None) -> None:
        sigma = check("kernel.sigma", sigma, SCALE)  # 2 sigma^2 must stay finite
        super().__init__(scale=scale)
        self.sigma = sigma

    def _gram(self, X: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
        # direct differences (*, a, b, n): exact at coincident points and the fewest ops for the
        # small a (one or two query points) of the critic's hot path
        diff = X.unsqueeze(-2) - Y.unsqueeze(-3)
        sq = (diff * diff).sum(-1)
        return torch.exp(sq * (-0.5 / self.sigma**2))  # eq. (32)

    def _diag(self, X: torch.Tensor) -> torch.Tensor:
        return torch.ones(X.shape[:-1], dtype=X.dtype, device=X.device)

    def _hparams(self) -> dict[str, float | int]:
        return {"sigma": self.sigma}


class LinearGaussianKernel(GaussianKernel):
    """A linear part beside the Gaussian: ``k(x, y) = w x . y + exp(-||x - y||^2 / (2 sigma^2))``.

    The sum of two Mercer kernels is one; its feature space holds every linear function of the (scaled)
    state as well as the Gaussian's local bumps, so a costate that is linear near the origin (``2 P x`` for
    the linearized plant) is representable exactly, however few dictionary points lie there.

    Args:
        sigma (float): the Gaussian's width, > 0. Defaults to 1.8.
        weight (float): ``w``, the linear part's weight, > 0. Defaults to 1.0.
        scale: see :class:`Kernel`.

    Examples:
        >>> import torch
        >>> k = LinearGaussianKernel(sigma=1.0, weight=0.5)
        >>> k(torch.tensor([[1.0, 0.0]]), torch.tensor([[1.0, 0.0], [0.0, 2.0]]))
        tensor([[1.5000, 0.0821]])
    """

    def __init__(
        self, *, sigma: float = 1.8, weight: float = 1.0, scale: Sequence[float] | torch.Tensor | None = None
    ) -> None:
        weight = positive("kernel.weight", weight)
        super().__init__(sigma=sigma, scale=scale)
        self.weight = weight

    def _gram(self, X: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
        return self.weight * (X @ Y.mT) + super()._gram(X, Y)

    def _diag(self, X: torch.Tensor) -> torch.Tensor:
        return self.weight * (X * X).sum(-1) + 1.0

    def _hparams(self) -> dict[str, float | int]:
        return {"sigma": self.sigma, "weight": self.weight}


class OddKernel(Kernel):
    """The odd part of a kernel: ``k_odd(x, y) = k(x, y) - k(x, -y)``.

    For a base kernel with ``k(-x, -y) = k(x, y)`` (Gaussian, linear, polynomial, linear + Gaussian) this is
    the kernel of the features ``(phi(x) - phi(-x)) / sqrt(2)``, so it is a Mercer kernel, and every function
    ``sum_i alpha_i k_odd(x, x_i)`` is odd: ``f(-x) = -f(x)`` and ``f(0) = 0`` by construction, as the
    costate of a plant and cost symmetric under ``x -> -x`` is (and as the odd actor is).

    Args:
        base (Kernel): the kernel to antisymmetrize (its ``scale`` applies); not an :class:`OddKernel`.

    Examples:
        >>> import torch
        >>> k = OddKernel(GaussianKernel(sigma=1.0))
        >>> x, y = torch.tensor([[0.3, -0.1]]), torch.tensor([[0.2, 0.4], [1.0, 0.0]])
        >>> bool(torch.allclose(k(-x, y), -k(x, y))), k(torch.zeros(1, 2), y).abs().max().item()
        (True, 0.0)
    """

    def __init__(self, base: Kernel) -> None:
        if not isinstance(base, Kernel):
            raise TypeError(f"OddKernel's base must be a Kernel, got {type(base).__name__}")
        if isinstance(base, OddKernel):  # k(x, y) - k(x, -y) of an odd kernel is twice itself, not a new kernel
            raise ValueError(f"OddKernel's base must be a Kernel symmetric under (x, y) -> (-x, -y), got {base!r}")
        nn.Module.__init__(self)  # no scale of its own: the base's applies
        self.base = base

    @property
    def scale(self) -> torch.Tensor | None:
        return self.base.scale

    def forward(self, X: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
        return self.base(X, Y) - self.base(X, -Y)

    def diag(self, X: torch.Tensor) -> torch.Tensor:
        return self.base.diag(X) - self.base(X.unsqueeze(-2), -X.unsqueeze(-2)).squeeze(-1).squeeze(-1)

    def config(self) -> dict:
        return {"type": "OddKernel", "base": self.base.config()}

    def extra_repr(self) -> str:
        return ""


class SigmoidKernel(Kernel):
    """Sigmoid kernel ``k(x, y) = tanh(k x . y + theta)``, eq. (33).

    Not positive definite for every (k, theta); the paper's Table II tries
    k in {0.5, 1, 2}, theta in {0.5, 1, 1.5, 2}.

    Args:
        k (float): the slope, > 0. Defaults to 2.0.
        theta (float): the offset, any finite value. Defaults to 0.5.
        scale: see :class:`Kernel`.

    Examples:
        >>> import torch
        >>> kern = SigmoidKernel(k=1.0, theta=0.0)
        >>> kern(torch.tensor([[1.0, 0.0]]), torch.tensor([[0.5, 3.0]]))
        tensor([[0.4621]])
    """

    def __init__(
        self, *, k: float = 2.0, theta: float = 0.5, scale: Sequence[float] | torch.Tensor | None = None
    ) -> None:
        k = positive("kernel.k", k)
        theta = float(check("kernel.theta", theta, REAL))
        super().__init__(scale=scale)
        self.k = k
        self.theta = theta

    def _gram(self, X: torch.Tensor, Y: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.k * (X @ Y.mT) + self.theta)  # eq. (33)

    def _diag(self, X: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.k * (X * X).sum(-1) + self.theta)

    def _hparams(self) -> dict[str, float | int]:
        return {"k": self.k, "theta": self.theta}


# each kernel's parameters in a ``kernel`` config block (beside its ``name``), with their rules
@dataclass
class GaussianKernelConfig:
    sigma: float = setting(rule=SCALE)  # eq. (32)


@dataclass
class SigmoidKernelConfig:
    k: float = setting(rule=POSITIVE)  # eq. (33)
    theta: float = setting(rule=REAL)


@dataclass
class LinearKernelConfig:
    pass  # eq. (30): no parameter


@dataclass
class PolynomialKernelConfig:
    degree: int = setting(rule=POSITIVE_INT)  # eq. (31)


@dataclass
class LinearGaussianKernelConfig(GaussianKernelConfig):
    weight: float = setting(rule=POSITIVE)  # the linear part's


# every kernel a config can name (conf/kernel/<name>.yaml): its class and its config's schema; a new
# kernel is a class above, a schema, an entry here and a config file
KERNELS: dict[str, tuple[type[Kernel], type]] = {
    "gaussian": (GaussianKernel, GaussianKernelConfig),
    "sigmoid": (SigmoidKernel, SigmoidKernelConfig),
    "linear": (LinearKernel, LinearKernelConfig),
    "polynomial": (PolynomialKernel, PolynomialKernelConfig),
    "linear_gaussian": (LinearGaussianKernel, LinearGaussianKernelConfig),
}


def check_kernel_config(block: Mapping) -> None:
    """Check a ``kernel`` config block (``name`` and that kernel's parameters); errors name ``kernel.<key>``."""
    name = block.get("name") if isinstance(block, Mapping) else None
    check("config key kernel.name", name, one_of(KERNELS))
    params = {k: v for k, v in block.items() if k != "name"}
    check_config(KERNELS[name][1], params, "kernel.", label=f"kernel={name}")


def make_kernel(block: Mapping, scale: Sequence[float] | torch.Tensor | None = None) -> Kernel:
    """The kernel of a ``kernel`` config block, e.g. ``{"name": "gaussian", "sigma": 1.8}``, on inputs divided by ``scale``.

    Examples:
        >>> make_kernel({"name": "sigmoid", "k": 2.0, "theta": 0.5})
        SigmoidKernel(k=2.0, theta=0.5)
    """
    check_kernel_config(block)
    return KERNELS[block["name"]][0](**{k: v for k, v in block.items() if k != "name"}, scale=scale)
