"""TorchRL losses for the adaptive critic designs."""
from __future__ import annotations

from torchrl_kdhp.objectives.common import DualHeuristicLoss, TransitionTerms
from torchrl_kdhp.objectives.adhdp import ADHDPLoss
from torchrl_kdhp.objectives.dhp import DHPLoss
from torchrl_kdhp.objectives.hdp import GDHPLoss, HDPLoss, KHDPLoss
from torchrl_kdhp.objectives.kdhp import KDHPLoss
from torchrl_kdhp.objectives.value import KernelValueLoss

__all__ = ["ADHDPLoss", "DHPLoss", "DualHeuristicLoss", "GDHPLoss", "HDPLoss", "KDHPLoss", "KHDPLoss", "KernelValueLoss", "TransitionTerms"]
