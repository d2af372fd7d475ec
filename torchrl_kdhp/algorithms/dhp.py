"""``algo.algorithm: dhp``: MLP DHP, the paper's baseline: an MLP costate critic trained by gradient steps;
``algo.algorithm: hdp``: HDP, the same with an MLP value critic (the actor through its autograd ``dV/dx``);
``algo.algorithm: gdhp``: GDHP, HDP's value critic trained on DHP's costate error as well;
``algo.algorithm: adhdp``: action-dependent HDP, an MLP ``Q(x, u)`` critic and no model."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from omegaconf import DictConfig

from torchrl_kdhp.actors import exploring_policy
from torchrl_kdhp.algorithms.base import ActorCriticConfig, MLPConfig, OnlineAlgorithm, register
from torchrl_kdhp.algorithms.kdhp import build_actor, compile_env, learner_plant, model_acting_policy
from torchrl_kdhp.critics import MLPCritic
from torchrl_kdhp.envs import PendulumEnv
from torchrl_kdhp.objectives import ADHDPLoss, DHPLoss, GDHPLoss, HDPLoss
from torchrl_kdhp.training.agents import DTYPES, Agent, run_generators
from torchrl_kdhp.training.protocol import OnlineLearner
from torchrl_kdhp.validation import POSITIVE, nested, number, one_of, setting


@dataclass
class DHPConfig(ActorCriticConfig):
    """``algo`` of DHP (conf/algo/dhp.yaml, dhp_paper.yaml); ``algo.critic`` is :class:`~torchrl_kdhp.critics.MLPCritic`'s."""

    algorithm: str = setting(rule=one_of(["dhp"]))
    critic_lr: float = setting(rule=POSITIVE)
    critic: MLPConfig = nested(MLPConfig)


@dataclass
class HDPConfig(DHPConfig):
    """``algo`` of HDP (conf/algo/hdp.yaml): DHP's keys; ``algo.critic`` is the value critic's MLP."""

    algorithm: str = setting(rule=one_of(["hdp"]))


@dataclass
class GDHPConfig(DHPConfig):
    """``algo`` of GDHP (conf/algo/gdhp.yaml): HDP's keys and ``costate_weight``, the weight of DHP's costate error
    in the value critic's loss (:class:`~torchrl_kdhp.objectives.GDHPLoss`)."""

    algorithm: str = setting(rule=one_of(["gdhp"]))
    costate_weight: float = setting(rule=number(0, 1))


@dataclass
class ADHDPConfig(DHPConfig):
    """``algo`` of ADHDP (conf/algo/adhdp.yaml): DHP's keys, ``algo.critic`` the ``Q(x, u)`` critic's MLP, and
    ``exploration_std``, the Gaussian noise on the applied action while learning (m/s^2)."""

    algorithm: str = setting(rule=one_of(["adhdp"]))
    exploration_std: float = setting(rule=POSITIVE)


class DHP(OnlineAlgorithm):
    """DHP: an MLP critic n-h-n and an MLP actor, one SGD optimizer with a parameter group for each."""

    name = "dhp"
    config = DHPConfig
    loss_class = DHPLoss
    critic_outputs = None  # the critic's outputs: None, one per state component (the costate)
    learns_model = True

    def build(self, cfg: DictConfig, env: PendulumEnv, seeds: Sequence[int]) -> Agent:
        a = cfg.algo
        compiled = compile_env(cfg, env)
        actor = build_actor(cfg, env, seeds)
        in_dim, scale = self.critic_inputs(cfg, env)
        critic = MLPCritic(
            in_dim=in_dim, out_dim=self.critic_outputs, hidden=a.critic.hidden, batch_shape=(len(seeds),),
            activation=a.critic.activation, init_range=a.critic.init_range,
            input_scale=scale if a.critic.scale_inputs else None, dtype=DTYPES[cfg.dtype], generator=run_generators(seeds, 1),
        )  # fmt: skip
        plant = learner_plant(cfg, env, seeds)
        loss = self.loss_class(actor, critic, plant, gamma=cfg.gamma, **self.loss_options(a))
        optimizer = torch.optim.SGD(
            [{"params": actor.parameters(), "lr": a.actor_lr}, {"params": critic.parameters(), "lr": a.critic_lr}]
        )
        learner = OnlineLearner(loss, optimizer, compile=compiled, actor_max_grad_norm=a.actor.get("max_grad_norm"),
                                actor_lr_warmup=a.actor.get("lr_warmup", 0))
        return Agent(policy=self.acting_policy(cfg, actor, seeds, compiled), learner=learner, actor=actor, critic=critic,
                     model=plant if plant is not env.plant else None)  # fmt: skip

    def critic_inputs(self, cfg: DictConfig, env: PendulumEnv) -> tuple[int, list[float]]:
        """The critic's input size and the scale its inputs are divided by: the state (``env.kernel_scale``)."""
        return env.plant.state_dim, list(cfg.env.kernel_scale)

    def acting_policy(self, cfg: DictConfig, actor, seeds: Sequence[int], compiled: bool):
        """The policy that acts while learning: the actor, with the noise of :func:`model_acting_policy` if any."""
        return model_acting_policy(cfg, actor, seeds, compiled)

    def loss_options(self, algo: DictConfig) -> dict:
        """The loss's own keyword arguments from ``algo`` (none for DHP and HDP)."""
        return {}


class HDP(DHP):
    """HDP: an MLP value critic n-h-1 (``V(x)``, semi-gradient TD(0)) and DHP's actor, trained through the model
    with the critic's ``dV/dx`` (:class:`~torchrl_kdhp.objectives.HDPLoss`)."""

    name = "hdp"
    config = HDPConfig
    loss_class = HDPLoss
    critic_outputs = 1


class GDHP(HDP):
    """GDHP: HDP's value critic n-h-1 trained on its TD error and on DHP's costate error of its gradient,
    ``costate_weight`` weighing the two, and HDP's actor (:class:`~torchrl_kdhp.objectives.GDHPLoss`)."""

    name = "gdhp"
    config = GDHPConfig
    loss_class = GDHPLoss

    def loss_options(self, algo: DictConfig) -> dict:
        return {"costate_weight": float(algo.costate_weight)}


class ADHDP(HDP):
    """ADHDP: an MLP critic ``Q(x, u)`` (n + m)-h-1 learned from the observed costs, the actor descending its
    ``dQ/du``, no plant model (:class:`~torchrl_kdhp.objectives.ADHDPLoss`); the applied action carries
    Gaussian exploration noise (``exploration_std``, a generator per run) while learning."""

    name = "adhdp"
    config = ADHDPConfig
    loss_class = ADHDPLoss
    learns_model = False  # model-free: its critic learns Q(x, u) from the observed costs

    def critic_inputs(self, cfg: DictConfig, env: PendulumEnv) -> tuple[int, list[float]]:
        """``[x, u]``: the state scaled as the kernel's, the action by its bound."""
        return env.plant.state_dim + env.plant.action_dim, [*cfg.env.kernel_scale, *[cfg.env.action_bound] * env.plant.action_dim]

    def check(self, cfg: DictConfig) -> None:
        super().check(cfg)
        if cfg.algo.actor.get("exploration_std") is not None:
            raise ValueError(f"config key algo.actor.exploration_std must be null for adhdp, got {cfg.algo.actor.exploration_std!r}: "
                             "its exploration is algo.exploration_std")  # fmt: skip

    def acting_policy(self, cfg: DictConfig, actor, seeds: Sequence[int], compiled: bool):
        """The actor with Gaussian noise of ``algo.exploration_std`` (a generator per run: its own seed's stream 3)."""
        return exploring_policy(actor, cfg.algo.exploration_std, run_generators(seeds, 3), compile=compiled)


register(DHP())
register(HDP())
register(GDHP())
register(ADHDP())
