"""Model-based reference controllers."""
from __future__ import annotations

from torchrl_kdhp.control.lqr import LQRPolicy, cost_weights, lqr_gain
from torchrl_kdhp.control.trajopt import OptimalControl, discounted_cost, optimal_cost

__all__ = ["LQRPolicy", "OptimalControl", "cost_weights", "discounted_cost", "lqr_gain", "optimal_cost"]
