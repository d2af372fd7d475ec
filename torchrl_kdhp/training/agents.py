"""Build an experiment's learner from its config: actor, critic, loss and optimizer, batched over runs."""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModuleBase
from torch import nn

from torchrl_kdhp.actors import MLPActor, make_actor_policy
from torchrl_kdhp.control import LQRPolicy
from torchrl_kdhp.critics import KernelCritic, MLPCritic
from torchrl_kdhp.envs import PendulumEnv, make_env
from torchrl_kdhp.kernels import (
    GaussianKernel, LinearGaussianKernel, LinearKernel, OddKernel, PolynomialKernel, SigmoidKernel,
)
from torchrl_kdhp.objectives import DHPLoss, KDHPLoss
from torchrl_kdhp.training.protocol import OnlineLearner

DTYPES = {"float64": torch.float64, "float32": torch.float32}


@dataclass
class Agent:
    """What the protocol runs: the acting policy, its learner (None for LQR) and what to checkpoint."""

    policy: TensorDictModuleBase
    learner: OnlineLearner | None
    actor: nn.Module
    critic: nn.Module | None


def build_env(cfg: DictConfig, seeds: Sequence[int], *, name: str | None = None, real: dict | None = None) -> PendulumEnv:
    """The env of ``cfg.env`` with one batch element per run, element ``i`` seeded ``seeds[i]``.

    An emulated rig (``env=cartpole_real``, ...) takes its imperfections from the ``env.real`` block.
    ``name`` builds another env of the same plant with ``cfg.env``'s limits instead (a rig then takes
    its preset, or the imperfections ``real``), e.g. the rig a policy learned in simulation is deployed on.
    """
    if name is None:
        block = OmegaConf.select(cfg, "env.real")
        real = None if block is None else OmegaConf.to_container(block)
    env = make_env(
        cfg.env.name if name is None else name,
        batch_size=[len(seeds)],
        real=real,
        action_bound=cfg.env.action_bound,
        theta_limit=math.radians(cfg.env.theta_limit_deg),
        x_limit=cfg.env.x_limit,
        max_steps=cfg.env.max_steps,
        dtype=DTYPES[cfg.dtype],
    )
    env.seed_elements(list(seeds))
    return env


def build_kernel(cfg: DictConfig, scale: Sequence[float] | None) -> nn.Module:
    k = cfg.kernel
    if k.name == "gaussian":
        return GaussianKernel(sigma=k.sigma, scale=scale)
    if k.name == "sigmoid":
        return SigmoidKernel(k=k.k, theta=k.theta, scale=scale)
    if k.name == "polynomial":
        return PolynomialKernel(degree=k.degree, scale=scale)
    if k.name == "linear_gaussian":
        return LinearGaussianKernel(sigma=k.sigma, weight=k.weight, scale=scale)
    return LinearKernel(scale=scale)


def _generators(seeds: Sequence[int], stream: int) -> list[torch.Generator]:
    # one generator per run and per network, so run i's weights depend only on its seed
    return [torch.Generator().manual_seed(int(s) * 1_000_003 + stream) for s in seeds]


def build_agent(cfg: DictConfig, env: PendulumEnv, seeds: Sequence[int]) -> Agent:
    """The policy and learner of ``cfg.algo`` for the runs of ``env`` (seeded by ``seeds``)."""
    a = cfg.algo
    plant = env.plant
    dtype = DTYPES[cfg.dtype]
    if a.name == "lqr":
        policy = LQRPolicy(plant, R=a.R, action_bound=env.action_bound)
        return Agent(policy=policy, learner=None, actor=policy.module, critic=None)
    compiled = bool(OmegaConf.select(cfg, "compile", default=False))
    if compiled:  # the fused step calls the plant itself; these serve the two-call path it falls back to
        plant.compile_derivatives()
        if type(env) is PendulumEnv:  # an emulated rig steps its own way
            env.compile_dynamics()
    R, n = len(seeds), plant.state_dim
    actor = MLPActor(
        in_dim=n,
        out_dim=plant.action_dim,
        hidden=a.actor.hidden,
        batch_shape=(R,),
        activation=a.actor.activation,
        init_range=a.actor.init_range,
        input_scale=list(cfg.env.actor_scale) if a.actor.scale_inputs else None,
        action_bound=env.action_bound,
        odd=a.actor.odd,
        bound_mode=a.actor.bound_mode,
        dtype=dtype,
        generator=_generators(seeds, 0),
    )
    critic_scale = list(cfg.env.kernel_scale) if a.critic.scale_inputs else None
    if a.name.startswith("kdhp"):
        kernel = build_kernel(cfg, critic_scale)
        critic = KernelCritic(
            kernel=OddKernel(kernel) if a.critic.odd else kernel,
            in_dim=n,
            out_dim=n,
            capacity=a.critic.capacity,
            ald_threshold=a.critic.ald_threshold,
            forgetting=a.critic.forgetting,
            p0=a.critic.p0,
            trace_decay=a.critic.trace_decay,
            bounded_forgetting=a.critic.bounded_forgetting,
            growth=a.critic.growth,
            bounded_trace=a.critic.bounded_trace,
            batch_shape=(R,),
            td_mode=a.critic.td_mode,
            dtype=dtype,
        )
        prebuilt = a.critic.dictionary == "prebuilt"
        if prebuilt:  # the paper's Step 1: ALD over states sampled before learning, uniform in +-kernel_scale
            half = torch.tensor(list(cfg.env.kernel_scale), dtype=dtype)
            draws = [torch.rand(a.critic.prebuilt_samples, n, generator=g, dtype=dtype) for g in _generators(seeds, 2)]
            critic.build_dictionary((2 * torch.stack(draws) - 1) * half)
        loss = KDHPLoss(actor, critic, plant, gamma=cfg.gamma, grow_dictionary=not prebuilt)
        optimizer = torch.optim.SGD(actor.parameters(), lr=a.actor_lr)
    else:
        critic = MLPCritic(
            in_dim=n,
            hidden=a.critic.hidden,
            batch_shape=(R,),
            activation=a.critic.activation,
            init_range=a.critic.init_range,
            input_scale=critic_scale,
            dtype=dtype,
            generator=_generators(seeds, 1),
        )
        loss = DHPLoss(actor, critic, plant, gamma=cfg.gamma)
        optimizer = torch.optim.SGD(
            [{"params": actor.parameters(), "lr": a.actor_lr}, {"params": critic.parameters(), "lr": a.critic_lr}]
        )
    learner = OnlineLearner(loss, optimizer, compile=compiled)
    return Agent(policy=make_actor_policy(actor, compile=compiled), learner=learner, actor=actor, critic=critic)
