"""Model-based reference controllers."""
from __future__ import annotations

from torchrl_kdhp.control.lqr import LQRPolicy, cost_weights, lqr_gain

__all__ = ["LQRPolicy", "cost_weights", "lqr_gain"]
