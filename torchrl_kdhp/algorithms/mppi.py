"""``algo.algorithm: mppi``: TorchRL's MPPI planner on the nominal model, the model-based alternative (no learning)."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from omegaconf import DictConfig

from torchrl_kdhp.algorithms.base import NAME, OnlineAlgorithm, register
from torchrl_kdhp.control.mppi import TERMINAL_VALUES, MPPIPolicy
from torchrl_kdhp.envs import ENV_PLANTS, PendulumEnv
from torchrl_kdhp.plants import make_plant
from torchrl_kdhp.training.agents import Agent
from torchrl_kdhp.training.config import check_lqr_weight
from torchrl_kdhp.validation import POSITIVE, POSITIVE_INT, one_of, setting


@dataclass
class MPPIConfig:
    """``algo`` of MPPI (conf/algo/mppi.yaml)."""

    name: str = setting(rule=NAME)
    algorithm: str = setting(rule=one_of(["mppi"]))
    horizon: int = setting(rule=POSITIVE_INT)
    candidates: int = setting(rule=POSITIVE_INT)
    top_k: int = setting(rule=POSITIVE_INT)
    optim_steps: int = setting(rule=POSITIVE_INT)
    temperature: float = setting(rule=POSITIVE)
    terminal_value: str = setting(rule=one_of(TERMINAL_VALUES))
    R: float = setting(rule=POSITIVE)


class MPPI(OnlineAlgorithm):
    """:class:`~torchrl_kdhp.control.mppi.MPPIController` planning on the env's nominal model at every control
    step, scored with the experiment's ``gamma``; it does not learn. One controller acts for every run (its
    noise stream seeded with the first run's seed)."""

    name = "mppi"
    config = MPPIConfig
    learns = False

    def check(self, cfg: DictConfig) -> None:
        super().check(cfg)
        a = cfg.algo
        if a.top_k > a.candidates:
            raise ValueError(f"config key algo.top_k={a.top_k!r} must be at most algo.candidates={a.candidates!r}")
        if a.terminal_value == "lqr":
            check_lqr_weight("algo.R", a.R, make_plant(ENV_PLANTS[cfg.env.name]))

    def settings(self, cfg: DictConfig) -> dict:
        a = cfg.algo
        return {"horizon": a.horizon, "candidates": a.candidates, "terminal_value": a.terminal_value}

    def build(self, cfg: DictConfig, env: PendulumEnv, seeds: Sequence[int]) -> Agent:
        a = cfg.algo
        policy = MPPIPolicy(
            env.plant, action_bound=env.action_bound, gamma=cfg.gamma, horizon=a.horizon, candidates=a.candidates,
            top_k=a.top_k, optim_steps=a.optim_steps, temperature=a.temperature, terminal_value=a.terminal_value,
            R=a.R, seed=int(seeds[0]),
        )  # fmt: skip
        return Agent(policy=policy, learner=None, actor=policy.module, critic=None)


register(MPPI())
