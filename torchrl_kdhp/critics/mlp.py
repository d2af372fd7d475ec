"""The DHP critic network: lambda(x) = dV/dx approximated by a 3-layer MLP (Sec. III)."""
from __future__ import annotations

from collections.abc import Sequence

import torch

from torchrl_kdhp.nets import BatchedMLP, WrapsBatchedMLP

__all__ = ["MLPCritic"]


class MLPCritic(WrapsBatchedMLP):
    """The paper's DHP critic network ``lambda(x) ~ dV/dx``: ``in_dim -> hidden sigmoid -> out_dim linear``.

    For the pendulums it is 4-5-4 (single link) and 6-5-6 (double link): the output is the
    costate, one component per state. One independent net per element of ``batch_shape``
    (see :class:`~torchrl_kdhp.nets.BatchedMLP`, which also explains why a plain optimizer on
    the summed loss trains every run independently). It is trained by gradient steps towards
    the DHP target of eq. (13); the loss lives in ``torchrl_kdhp.objectives``.

    Args:
        in_dim (int): state size n.
        out_dim (int, optional): output size. Defaults to ``in_dim``.
        hidden (int): hidden units. Defaults to 5 (the paper).
        batch_shape (sequence of int): run dimensions ``B``. Defaults to ``()``.
        activation (str): ``"sigmoid"`` (the paper) or ``"tanh"``.
        init_range (float): uniform init range. Defaults to 0.5 (the paper).
        output_bias (bool): defaults to True.
        input_scale (sequence of float, optional): states are divided by it (length ``in_dim``).
        dtype, device, generator: as in :class:`~torchrl_kdhp.nets.BatchedMLP`.

    Shapes: ``forward(x (*S, *B, in_dim)) -> lambda (*S, *B, out_dim)``.

    Examples:
        >>> import torch
        >>> from torchrl_kdhp.critics.mlp import MLPCritic
        >>> critic = MLPCritic(in_dim=4, batch_shape=(8,), generator=torch.Generator().manual_seed(0))
        >>> x = torch.randn(8, 4, dtype=torch.float64)
        >>> critic(x).shape
        torch.Size([8, 4])
        >>> target = torch.zeros(8, 4, dtype=torch.float64)  # eq. (13)'s target, per run
        >>> opt = torch.optim.SGD(critic.parameters(), lr=0.3)
        >>> (0.5 * (critic(x) - target).square().sum()).backward()
        >>> opt.step()
    """

    def __init__(
        self,
        *,
        in_dim: int,
        out_dim: int | None = None,
        hidden: int = 5,
        batch_shape: Sequence[int] = (),
        activation: str = "sigmoid",
        init_range: float = 0.5,
        output_bias: bool = True,
        input_scale: Sequence[float] | torch.Tensor | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.net = BatchedMLP(
            in_dim=in_dim,
            out_dim=in_dim if out_dim is None else out_dim,
            hidden=hidden,
            batch_shape=batch_shape,
            activation=activation,
            init_range=init_range,
            output_bias=output_bias,
            input_scale=input_scale,
            dtype=dtype,
            device=device,
            generator=generator,
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``lambda(x)``: ``x (*S, *B, in_dim) -> (*S, *B, out_dim)``."""
        return self.net(x)
