"""The paper's protocol, evaluation and results, batched over independent runs."""
from __future__ import annotations

from torchrl_kdhp.training.evaluate import evaluate_policy, horizon_for, test_states
from torchrl_kdhp.training.experiment import run_experiment
from torchrl_kdhp.training.protocol import OnlineLearner, ProtocolState, run_protocol
from torchrl_kdhp.training.results import ResultsFile, summarize

__all__ = [
    "OnlineLearner",
    "ProtocolState",
    "ResultsFile",
    "evaluate_policy",
    "horizon_for",
    "run_experiment",
    "run_protocol",
    "summarize",
    "test_states",
]
