"""What every algorithm's agent is made of, and the batched env of an experiment's runs."""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModuleBase
from torch import nn

from torchrl_kdhp.envs import PendulumEnv, make_env
from torchrl_kdhp.training.protocol import OnlineLearner

DTYPES = {"float64": torch.float64, "float32": torch.float32}


def config_block(cfg: DictConfig, key: str) -> dict | None:
    """The block at the dotted ``key`` of ``cfg`` as a plain mapping, its interpolations resolved (e.g. an
    estimator's ``actuator_tau: ${env.real.actuator_tau}``), or None where the key is absent or null."""
    block = OmegaConf.select(cfg, key)
    return None if block is None else OmegaConf.to_container(block, resolve=True)


@dataclass
class Agent:
    """What the protocol runs: the acting policy, its learner (None for LQR) and what to checkpoint: the actor,
    the critic, and the model the learner identified (``model=learned``; None with the nominal model)."""

    policy: TensorDictModuleBase
    learner: OnlineLearner | None
    actor: nn.Module
    critic: nn.Module | None
    model: nn.Module | None = None


def build_env(
    cfg: DictConfig, seeds: Sequence[int], *, name: str | None = None, real: dict | None = None, estimator: dict | None = None
) -> PendulumEnv:
    """The env of ``cfg.env`` with one batch element per run, element ``i`` seeded ``seeds[i]``.

    An emulated rig (``env=cartpole_real``, ...) takes its imperfections from the ``env.real`` block and the
    controller's state estimator from ``env.estimator``. ``name`` builds another env of the same plant with
    ``cfg.env``'s limits instead (a rig then takes its preset, or the imperfections ``real``, and the estimator
    ``estimator``, a mapping as an ``env.estimator`` block, or none), e.g. the rig a policy learned in
    simulation is deployed on.
    """
    if name is None:
        real, estimator = config_block(cfg, "env.real"), config_block(cfg, "env.estimator")
    env = make_env(
        cfg.env.name if name is None else name,
        batch_size=[len(seeds)],
        real=real,
        estimator=estimator,
        action_bound=cfg.env.action_bound,
        theta_limit=math.radians(cfg.env.theta_limit_deg),
        x_limit=cfg.env.x_limit,
        max_steps=cfg.env.max_steps,
        dtype=DTYPES[cfg.dtype],
    )
    env.seed_elements(list(seeds))
    return env


def run_generators(seeds: Sequence[int], stream: int) -> list[torch.Generator]:
    """One generator per run (seeded ``seeds[i]``) for the random draw ``stream`` (0: the actor's weights, 1: the
    critic's, 2: a prebuilt dictionary's states, 3: exploration noise, 4: a learned model's weights), so run ``i``'s draws depend only on its seed."""
    return [torch.Generator().manual_seed(int(s) * 1_000_003 + stream) for s in seeds]
