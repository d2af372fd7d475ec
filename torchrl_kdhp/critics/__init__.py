"""Critics of the adaptive critic designs."""
from __future__ import annotations

from torchrl_kdhp.critics.kernel import KernelCritic
from torchrl_kdhp.critics.mlp import MLPCritic

__all__ = ["KernelCritic", "MLPCritic"]
