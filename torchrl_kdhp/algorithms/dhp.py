"""``algo.algorithm: dhp``: MLP DHP, the paper's baseline: an MLP costate critic trained by gradient steps."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from omegaconf import DictConfig

from torchrl_kdhp.actors import make_actor_policy
from torchrl_kdhp.algorithms.base import ActorCriticConfig, MLPConfig, OnlineAlgorithm, register
from torchrl_kdhp.algorithms.kdhp import build_actor, compile_env
from torchrl_kdhp.critics import MLPCritic
from torchrl_kdhp.envs import PendulumEnv
from torchrl_kdhp.objectives import DHPLoss
from torchrl_kdhp.training.agents import DTYPES, Agent, run_generators
from torchrl_kdhp.training.protocol import OnlineLearner
from torchrl_kdhp.validation import POSITIVE, nested, one_of, setting


@dataclass
class DHPConfig(ActorCriticConfig):
    """``algo`` of DHP (conf/algo/dhp.yaml, dhp_paper.yaml); ``algo.critic`` is :class:`~torchrl_kdhp.critics.MLPCritic`'s."""

    algorithm: str = setting(rule=one_of(["dhp"]))
    critic_lr: float = setting(rule=POSITIVE)
    critic: MLPConfig = nested(MLPConfig)


class DHP(OnlineAlgorithm):
    """DHP: an MLP critic n-h-n and an MLP actor, one SGD optimizer with a parameter group for each."""

    name = "dhp"
    config = DHPConfig

    def build(self, cfg: DictConfig, env: PendulumEnv, seeds: Sequence[int]) -> Agent:
        a = cfg.algo
        compiled = compile_env(cfg, env)
        actor = build_actor(cfg, env, seeds)
        critic = MLPCritic(
            in_dim=env.plant.state_dim, hidden=a.critic.hidden, batch_shape=(len(seeds),), activation=a.critic.activation,
            init_range=a.critic.init_range, input_scale=list(cfg.env.kernel_scale) if a.critic.scale_inputs else None,
            dtype=DTYPES[cfg.dtype], generator=run_generators(seeds, 1),
        )  # fmt: skip
        loss = DHPLoss(actor, critic, env.plant, gamma=cfg.gamma)
        optimizer = torch.optim.SGD(
            [{"params": actor.parameters(), "lr": a.actor_lr}, {"params": critic.parameters(), "lr": a.critic_lr}]
        )
        learner = OnlineLearner(loss, optimizer, compile=compiled)
        return Agent(policy=make_actor_policy(actor, compile=compiled), learner=learner, actor=actor, critic=critic)


register(DHP())
