"""PlantModel: a plant as a differentiable ``nn.Module`` with autograd Jacobians."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from torchrl_kdhp._compile import call_compiled
from torchrl_kdhp.validation import positive


class PlantModel(nn.Module):
    """A discrete-time plant ``x' = f(x, u)`` with a quadratic stage cost ``c(x, u)``.

    Subclasses implement :meth:`step` for any batch shape; this base class gives the shape checks,
    the Jacobians (``torch.func``, never hand-written), the cost and the metadata the environments
    and learners read.

    Attributes:
        dt (float): control period in seconds.
        state_dim (int): ``n``; action_dim (int): ``m``.
        angle_indices (tuple[int, ...]): state components that are pole angles (rad, 0 = upright).
        position_index (int): state component that is the cart position (m); velocity_index: its velocity.
        init_low, init_high (Tensor): bounds of the paper's uniform initial-state distribution, ``(n,)``.
        Q (Tensor): ``(n, n)`` and R (Tensor) ``(m, m)``: ``c(x, u) = x^T Q x + u^T R u``.
    """

    state_dim: int
    action_dim: int
    angle_indices: tuple[int, ...]
    position_index: int
    velocity_index: int

    def __init__(
        self,
        *,
        dt: float,
        state_cost: Sequence[float],
        action_cost: Sequence[float],
        init_low: Sequence[float],
        init_high: Sequence[float],
    ) -> None:
        super().__init__()
        self.dt = positive("dt", dt)
        self.state_dim = len(state_cost)
        self.action_dim = len(action_cost)
        dtype = torch.float64
        self.register_buffer("Q", torch.diag(torch.tensor(state_cost, dtype=dtype)))
        self.register_buffer("R", torch.diag(torch.tensor(action_cost, dtype=dtype)))
        self.register_buffer("init_low", torch.tensor(init_low, dtype=dtype))
        self.register_buffer("init_high", torch.tensor(init_high, dtype=dtype))
        self._compiled_derivatives = None

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The dynamics ``x' = f(x, u)`` for ``x (*batch, n)``, ``u (*batch, m)``; no shape checks."""
        raise NotImplementedError

    def check_inputs(self, x: torch.Tensor, u: torch.Tensor | None = None) -> None:
        """Raise ``ValueError`` unless ``x`` is ``(*batch, n)`` and ``u`` is ``(*batch, m)``."""
        if x.ndim < 1 or x.shape[-1] != self.state_dim:
            raise ValueError(f"state must have shape (*batch, {self.state_dim}), got {tuple(x.shape)}")
        if u is not None and (u.ndim < 1 or u.shape[-1] != self.action_dim or u.shape[:-1] != x.shape[:-1]):
            raise ValueError(
                f"action must have shape (*batch, {self.action_dim}) with the state's batch "
                f"{tuple(x.shape[:-1])}, got {tuple(u.shape)}"
            )

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``x' = f(x, u)``: ``x (*batch, n)``, ``u (*batch, m)`` -> ``(*batch, n)``; differentiable."""
        self.check_inputs(x, u)
        return self.step(x, u)

    def jacobians(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``F = dx'/dx (*batch, n, n)`` and ``G = dx'/du (*batch, n, m)`` by ``torch.func`` (see :meth:`derivatives`)."""
        F, G, _, _ = self.derivatives(x, u)
        return F, G

    def derivatives(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``F (*batch, n, n)``, ``G (*batch, n, m)``, ``dc/dx (*batch, n)`` and ``dc/du (*batch, m)`` at ``(x, u)``.

        One reverse pass of ``torch.func.vjp`` for the whole batch and every output: the inputs are
        replicated ``n + 1`` times along a new leading dim, replica ``i`` is pulled back along output ``i``
        of ``[f(x, u), c(x, u)]``. Batch elements (and replicas) never mix in :meth:`step`, so replica
        ``i`` of the input gradient is exactly row ``i`` of the Jacobian: the same numbers as
        ``vmap(jacrev(f))`` at a fraction of its per-sample dispatch cost. Detached results; the
        outer grad mode does not matter. After :meth:`compile_derivatives`, a compiled copy runs instead.
        """
        self.check_inputs(x, u)
        x, u = x.detach(), u.detach()
        with torch.no_grad():  # torch.func.vjp ignores it; one grad mode means one compiled graph
            return call_compiled(self, "_compiled_derivatives", self.derivatives_eager, x, u)

    def derivatives_eager(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """:meth:`derivatives` without its input checks and never the compiled copy: for code that is itself
        compiled as a whole (a fused learning step), where a nested compiled call would break the graph."""
        n, m, batch = self.state_dim, self.action_dim, x.shape[:-1]
        k = n + 1  # the n next-state components and the cost

        def outputs(xr: torch.Tensor, ur: torch.Tensor) -> torch.Tensor:
            return torch.cat((self.step(xr, ur), self.cost(xr, ur).unsqueeze(-1)), dim=-1)

        _, pullback = torch.func.vjp(outputs, x.expand(k, *batch, n), u.expand(k, *batch, m))
        eye = torch.eye(k, dtype=x.dtype, device=x.device)
        gx, gu = pullback(eye.view(k, *(1,) * len(batch), k).expand(k, *batch, k))  # (k, *batch, n), (k, *batch, m)
        return gx[:n].movedim(0, -2), gu[:n].movedim(0, -2), gx[n], gu[n]

    def compile_derivatives(self, **compile_kwargs) -> PlantModel:
        """Run :meth:`derivatives` through ``torch.compile`` (one compilation per input shape and dtype).

        Worth it for long runs: on the 2-core CPU the Jacobians of the RK4 step drop from about 0.5 ms
        to tens of microseconds (docs/benchmarks.md); the first call pays seconds of compilation. If
        compilation fails, :meth:`derivatives` warns and falls back to eager. Returns ``self``.
        """
        compile_kwargs.setdefault("dynamic", False)
        self._compiled_derivatives = torch.compile(self.derivatives_eager, **compile_kwargs)
        return self

    def cost(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Stage cost ``c(x, u) = x^T Q x + u^T R u`` (targets at the origin): ``(*batch,)``."""
        self.check_inputs(x, u)
        Q, R = self.Q.to(x.dtype), self.R.to(u.dtype)
        return ((x @ Q) * x).sum(-1) + ((u @ R) * u).sum(-1)

    def linearize(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Discrete-time ``(A, B)`` at the origin, ``(n, n)`` and ``(n, m)``, from :meth:`jacobians`."""
        x = torch.zeros(self.state_dim, dtype=self.Q.dtype, device=self.Q.device)
        u = torch.zeros(self.action_dim, dtype=self.Q.dtype, device=self.Q.device)
        return self.jacobians(x, u)

    def sample_initial_state(self, shape: Sequence[int], generator: torch.Generator | None = None) -> torch.Tensor:
        """States drawn uniformly in ``[init_low, init_high]``: ``(*shape, n)``."""
        low, high = self.init_low, self.init_high
        r = torch.rand(*shape, self.state_dim, generator=generator, dtype=low.dtype, device=low.device)
        return low + (high - low) * r
