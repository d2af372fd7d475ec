"""torchrl-kdhp: Kernel Dual Heuristic Programming and adaptive critic designs for TorchRL.

Implements Xu, Lian, Zuo & He, "Kernel-Based Approximate Dynamic Programming for Real-Time
Online Learning Control: An Experimental Study", IEEE TCST 22(1), 2014.
"""
from __future__ import annotations

from torchrl_kdhp.envs import PendulumEnv, make_env
from torchrl_kdhp.experiment import load_agent, load_policy, run_experiment, validate
from torchrl_kdhp.plants import PlantModel, make_plant

__version__ = "0.1.0"

__all__ = ["PendulumEnv", "PlantModel", "load_agent", "load_policy", "make_env", "make_plant", "run_experiment", "validate"]
