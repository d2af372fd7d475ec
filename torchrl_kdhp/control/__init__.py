"""Model-based reference controllers: LQR, MPPI on the nominal model, J_opt by trajectory optimization."""
from __future__ import annotations

from torchrl_kdhp.control.costate import closed_loop_costate, costate_accuracy
from torchrl_kdhp.control.lqr import LQRPolicy, cost_weights, lqr_gain
from torchrl_kdhp.control.mppi import MPPIController, MPPIPolicy
from torchrl_kdhp.control.trajopt import OptimalControl, discounted_cost, optimal_cost, refine_optimal_control

__all__ = [
    "LQRPolicy", "MPPIController", "MPPIPolicy", "OptimalControl", "closed_loop_costate", "cost_weights",
    "costate_accuracy", "discounted_cost", "lqr_gain", "optimal_cost", "refine_optimal_control",
]
