"""TorchRL's own DDPG, TD3 and SAC, wired for the balancing envs, for comparison with KDHP.

Their training loop is :mod:`torchrl_kdhp.training.offpolicy`; ``algo=ddpg|td3|sac`` runs them
(:mod:`torchrl_kdhp.algorithms.offpolicy`).
"""
from __future__ import annotations

from torchrl_kdhp.baselines.agents import Baseline, InputScale, build_ddpg, build_sac, build_td3

__all__ = ["Baseline", "InputScale", "build_ddpg", "build_sac", "build_td3"]
