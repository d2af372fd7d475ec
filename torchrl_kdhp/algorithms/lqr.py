"""``algo.algorithm: lqr``: LQR on the plant's linearization, the reference controller (no learning)."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from omegaconf import DictConfig

from torchrl_kdhp.algorithms.base import NAME, OnlineAlgorithm, register
from torchrl_kdhp.control import LQRPolicy
from torchrl_kdhp.envs import ENV_PLANTS, PendulumEnv
from torchrl_kdhp.plants import make_plant
from torchrl_kdhp.training.agents import Agent
from torchrl_kdhp.training.config import check_lqr_weight
from torchrl_kdhp.validation import POSITIVE, one_of, setting


@dataclass
class LQRConfig:
    """``algo`` of LQR (conf/algo/lqr.yaml)."""

    name: str = setting(rule=NAME)
    algorithm: str = setting(rule=one_of(["lqr"]))
    R: float = setting(rule=POSITIVE)


class LQR(OnlineAlgorithm):
    """The discrete LQR gain of the plant's linearization, clipped to the action bound; it does not learn."""

    name = "lqr"
    config = LQRConfig
    learns = False

    def check(self, cfg: DictConfig) -> None:
        super().check(cfg)
        check_lqr_weight("algo.R", cfg.algo.R, make_plant(ENV_PLANTS[cfg.env.name]))

    def build(self, cfg: DictConfig, env: PendulumEnv, seeds: Sequence[int]) -> Agent:
        policy = LQRPolicy(env.plant, R=cfg.algo.R, action_bound=env.action_bound)
        return Agent(policy=policy, learner=None, actor=policy.module, critic=None)


register(LQR())
