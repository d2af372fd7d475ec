"""``algo.algorithm: kdhp``: Kernel DHP (Xu et al., 2014, Sec. III), a kernel critic learned in closed form;
``algo.algorithm: khdp``: kernel HDP, the same critic in its scalar value mode (the actor through its dV/dx)."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_kdhp.actors import MLPActor, exploring_policy, make_actor_policy
from torchrl_kdhp.algorithms.base import ActorCriticConfig, OnlineAlgorithm, model_name, register
from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.critics.kernel import GROWTHS, TD_MODES
from torchrl_kdhp.envs import PendulumEnv
from torchrl_kdhp.kernels import OddKernel, make_kernel
from torchrl_kdhp.objectives import KDHPLoss, KHDPLoss
from torchrl_kdhp.plants import PlantModel
from torchrl_kdhp.models import MLPModel, RLSModel
from torchrl_kdhp.training.agents import DTYPES, Agent, run_generators
from torchrl_kdhp.training.protocol import OnlineLearner
from torchrl_kdhp.validation import BOOL, NON_NEGATIVE, NON_NEGATIVE_INT, POSITIVE, POSITIVE_INT, nested, number, one_of, setting


@dataclass
class KernelCriticConfig:
    """``algo.critic`` of KDHP: :class:`~torchrl_kdhp.critics.KernelCritic`'s arguments (conf/algo/kdhp.yaml says each)."""

    capacity: int = setting(rule=POSITIVE_INT)
    ald_threshold: float = setting(rule=POSITIVE)
    forgetting: float = setting(rule=number(0, 1, low_open=True))
    bounded_forgetting: bool = setting(rule=BOOL)
    trace_decay: float = setting(rule=number(0, 1, high_open=True))
    growth: str = setting(rule=one_of(GROWTHS))
    bounded_trace: bool = setting(rule=BOOL)
    p0: float = setting(rule=POSITIVE)
    td_mode: str = setting(rule=one_of(TD_MODES))
    odd: bool = setting(rule=BOOL)
    scale_inputs: bool = setting(rule=BOOL)
    dictionary: str = setting(rule=one_of(("online", "prebuilt")))
    prebuilt_samples: int = setting(rule=POSITIVE_INT)
    actor_after: int = setting(0, rule=NON_NEGATIVE_INT)  # dictionary elements before a run's actor learns
    actor_on_dictionary: float = setting(0.0, rule=NON_NEGATIVE)  # weight of the actor's model-based step at the dictionary's states
    target_horizon: int = setting(1, rule=POSITIVE_INT)  # model steps in the critic's target (1: the paper's eq. 13)
    dictionary_sweep: float = setting(0.0, rule=NON_NEGATIVE)  # step size of the critic's model-based sweep over its dictionary (0: off)


@dataclass
class KDHPConfig(ActorCriticConfig):
    """``algo`` of KDHP (conf/algo/kdhp.yaml, kdhp_v0.yaml, kdhp_paper.yaml)."""

    algorithm: str = setting(rule=one_of(["kdhp"]))
    critic: KernelCriticConfig = nested(KernelCriticConfig)


def build_actor(cfg: DictConfig, env: PendulumEnv, seeds: Sequence[int]) -> MLPActor:
    """The batched MLP actor of ``cfg.algo.actor`` (KDHP's and DHP's), run ``i``'s weights drawn from ``seeds[i]``."""
    a, plant = cfg.algo, env.plant
    return MLPActor(
        in_dim=plant.state_dim,
        out_dim=plant.action_dim,
        hidden=a.actor.hidden,
        batch_shape=(len(seeds),),
        activation=a.actor.activation,
        init_range=a.actor.init_range,
        input_scale=list(cfg.env.actor_scale) if a.actor.scale_inputs else None,
        action_bound=env.action_bound,
        odd=a.actor.odd,
        bound_mode=a.actor.bound_mode,
        jacobian_at_bound=a.actor.get("jacobian_at_bound", "straight_through"),
        dtype=DTYPES[cfg.dtype],
        generator=run_generators(seeds, 0),
    )


def learner_plant(cfg: DictConfig, env: PendulumEnv, seeds: Sequence[int]) -> PlantModel:
    """The model the learner's loss differentiates: ``env.plant`` (``model=nominal``), or with ``model=learned`` a
    :class:`~torchrl_kdhp.models.LearnedModel` per run (inputs scaled by ``env.kernel_scale`` and the
    action bound; an MLP model's weights drawn from each run's seed, stream 4), which the
    :class:`~torchrl_kdhp.training.protocol.OnlineLearner` updates on every transition."""
    if model_name(cfg) == "nominal":
        return env.plant
    m, plant = cfg.model, env.plant
    common = dict(input_scale=[*cfg.env.kernel_scale, *[cfg.env.action_bound] * plant.action_dim], batch_shape=(len(seeds),),
                  dtype=DTYPES[cfg.dtype])  # fmt: skip
    if m.network == "linear":
        return RLSModel(plant, degree=m.degree, p0=m.p0, forgetting=m.forgetting, bounded_forgetting=m.bounded_forgetting, **common)
    return MLPModel(plant, hidden=m.hidden, activation=m.activation, init_range=m.init_range, lr=m.lr,
                    generator=run_generators(seeds, 4), **common)  # fmt: skip


def model_acting_policy(cfg: DictConfig, actor: MLPActor, seeds: Sequence[int], compiled: bool):
    """The policy that acts while a model-based design learns: the actor, plus Gaussian noise (a generator per
    run, its seed's stream 3) of ``algo.actor.exploration_std`` when set, else with ``model=learned`` of
    ``model.excitation_std``, the probing signal that keeps the action from being a function of the state alone,
    so that ``G`` can be told from ``F``."""
    std = OmegaConf.select(cfg, "algo.actor.exploration_std", default=None)
    if std is None:
        std = OmegaConf.select(cfg, "model.excitation_std", default=0.0) if model_name(cfg) == "learned" else 0.0
    std = float(std)
    if std > 0:
        return exploring_policy(actor, std, run_generators(seeds, 3), compile=compiled)
    return make_actor_policy(actor, compile=compiled)


def compile_env(cfg: DictConfig, env: PendulumEnv) -> bool:
    """With ``cfg.compile``: compile the plant's derivatives (the fused step's fallback) and the env's dynamics."""
    if not cfg.compile:
        return False
    env.plant.compile_derivatives()  # a learned model's derivatives run in the fused step (or eager)
    env.compile_dynamics()
    return True


@dataclass
class KHDPConfig(KDHPConfig):
    """``algo`` of kernel HDP (conf/algo/khdp.yaml): KDHP's keys."""

    algorithm: str = setting(rule=one_of(["khdp"]))


class KDHP(OnlineAlgorithm):
    """KDHP: an ALD-sparsified kernel critic learned by kernel RLS-TD, an MLP actor by eq. (19), SGD."""

    name = "kdhp"
    config = KDHPConfig
    uses_kernel = True
    compile_exact = True
    learns_model = True
    loss_class = KDHPLoss
    value_critic = False  # the critic learns the costate (n outputs), not the value (1)

    def check(self, cfg: DictConfig) -> None:
        super().check(cfg)
        c = cfg.algo.critic
        # options whose target is a costate's, through the model, on the bootstrap RLS-TD step: (key, off, why not LSTD)
        for key, off, lstd in (("target_horizon", 1, "LSTD's step needs the features of x_next"),
                               ("dictionary_sweep", 0.0, "LSTD's weights are its statistics' solution")):
            value = c.get(key, off)
            if value != off and self.value_critic:
                raise ValueError(f"config key algo.critic.{key} must be {off} for {self.name} (a value critic's target), "
                                 f"got {value}")  # fmt: skip
            if value != off and c.td_mode != "bootstrap":
                raise ValueError(f"config key algo.critic.{key} = {value} needs algo.critic.td_mode=bootstrap ({lstd}), "
                                 f"got {c.td_mode}")  # fmt: skip

    def settings(self, cfg: DictConfig) -> dict:
        return {"kernel": OmegaConf.to_container(cfg.kernel)}

    def build(self, cfg: DictConfig, env: PendulumEnv, seeds: Sequence[int]) -> Agent:
        a, n, dtype = cfg.algo, env.plant.state_dim, DTYPES[cfg.dtype]
        compiled = compile_env(cfg, env)
        actor = build_actor(cfg, env, seeds)
        kernel = make_kernel(OmegaConf.to_container(cfg.kernel), list(cfg.env.kernel_scale) if a.critic.scale_inputs else None)
        c = a.critic
        critic = KernelCritic(
            kernel=OddKernel(kernel) if c.odd else kernel, in_dim=n, out_dim=1 if self.value_critic else n, capacity=c.capacity,
            ald_threshold=c.ald_threshold, forgetting=c.forgetting, p0=c.p0, trace_decay=c.trace_decay,
            bounded_forgetting=c.bounded_forgetting, growth=c.growth, bounded_trace=c.bounded_trace,
            batch_shape=(len(seeds),), td_mode=c.td_mode, dtype=dtype,
        )  # fmt: skip
        prebuilt = c.dictionary == "prebuilt"
        if prebuilt:  # the paper's Step 1: ALD over states sampled before learning, uniform in +-kernel_scale
            half = torch.tensor(list(cfg.env.kernel_scale), dtype=dtype)
            draws = [torch.rand(c.prebuilt_samples, n, generator=g, dtype=dtype) for g in run_generators(seeds, 2)]
            critic.build_dictionary((2 * torch.stack(draws) - 1) * half)
        plant = learner_plant(cfg, env, seeds)
        loss = self.loss_class(actor, critic, plant, gamma=cfg.gamma, grow_dictionary=not prebuilt,
                               actor_after=c.get("actor_after", 0), actor_on_dictionary=c.get("actor_on_dictionary", 0.0),
                               target_horizon=c.get("target_horizon", 1), dictionary_sweep=c.get("dictionary_sweep", 0.0))  # fmt: skip
        learner = OnlineLearner(loss, torch.optim.SGD(actor.parameters(), lr=a.actor_lr), compile=compiled,
                                actor_max_grad_norm=a.actor.get("max_grad_norm"), actor_lr_warmup=a.actor.get("lr_warmup", 0))  # fmt: skip
        return Agent(policy=model_acting_policy(cfg, actor, seeds, compiled), learner=learner, actor=actor, critic=critic,
                     model=plant if plant is not env.plant else None)  # fmt: skip


class KHDP(KDHP):
    """Kernel HDP: KDHP's critic in its scalar value mode, ``V(x)``, learned by kernel RLS-TD on the cost, and the
    actor through the model with its ``dV/dx`` (:class:`~torchrl_kdhp.objectives.KHDPLoss`)."""

    name = "khdp"
    config = KHDPConfig
    loss_class = KHDPLoss
    value_critic = True

    def check(self, cfg: DictConfig) -> None:
        super().check(cfg)
        if cfg.algo.critic.odd:
            raise ValueError("config key algo.critic.odd must be false for khdp: an odd kernel makes V(-x) = -V(x), "
                             "where the value of this symmetric problem is even")  # fmt: skip


register(KDHP())
register(KHDP())
