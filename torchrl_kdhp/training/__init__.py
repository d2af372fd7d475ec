"""The loops (the paper's online protocol; TorchRL's off-policy collector loop), the frozen-policy test and
the run records, batched over independent runs. Nothing here knows an algorithm by name: the algorithms
(:mod:`torchrl_kdhp.algorithms`) build the agents these loops run."""
from __future__ import annotations

from torchrl_kdhp.training.agents import Agent, build_env
from torchrl_kdhp.training.evaluate import evaluate_policy, horizon_for, test_states
from torchrl_kdhp.training.frozen import FrozenTest, FrozenTestQueue
from torchrl_kdhp.training.protocol import OnlineLearner, ProtocolState, run_protocol
from torchrl_kdhp.training.results import ResultsFile, RunRecord, summarize

__all__ = [
    "Agent",
    "FrozenTest",
    "FrozenTestQueue",
    "OnlineLearner",
    "ProtocolState",
    "ResultsFile",
    "RunRecord",
    "build_env",
    "evaluate_policy",
    "horizon_for",
    "run_protocol",
    "summarize",
    "test_states",
]
