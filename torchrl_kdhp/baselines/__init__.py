"""TorchRL's own DDPG, TD3 and SAC on the same plants and protocol measures, for comparison with KDHP."""
from __future__ import annotations

from torchrl_kdhp.baselines.agents import BASELINES, Baseline, build_baseline
from torchrl_kdhp.baselines.runner import run_baselines, train_run, training_env
from torchrl_kdhp.training.evaluate import steps_balanced

__all__ = ["BASELINES", "Baseline", "build_baseline", "run_baselines", "steps_balanced", "train_run", "training_env"]
