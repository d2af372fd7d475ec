"""The shape of every algorithm: its config schema, its checks, and the loop that runs it.

An :class:`Algorithm` is registered under the name a config's ``algo.algorithm`` gives (:func:`register`);
:func:`get_algorithm` finds it. The experiment, the protocol and the scripts ask it what they need
(``learns``, ``uses_kernel``, ``compile_exact``, :meth:`Algorithm.settings`) instead of testing its name.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from omegaconf import DictConfig, OmegaConf

from torchrl_kdhp.actors import BOUND_MODES, JACOBIANS_AT_BOUND
from torchrl_kdhp.envs import PendulumEnv
from torchrl_kdhp.nets import ACTIVATIONS
from torchrl_kdhp.training.agents import Agent
from torchrl_kdhp.training.online import OnlineExperiment
from torchrl_kdhp.training.results import ResultsFile
from torchrl_kdhp.validation import BOOL, NON_NEGATIVE, NON_NEGATIVE_INT, NULL, POSITIVE, POSITIVE_INT, SCALE, Rule, check_config, nested, one_of, setting

ALGORITHMS: dict[str, Algorithm] = {}

NAME = Rule("a string", lambda v: isinstance(v, str), lambda v: bool(v))  # algo.name: the label of runs and tables


class Algorithm(ABC):
    """An algorithm an experiment can run (``algo.algorithm``): its schema, its checks and its loop.

    Class attributes:
        name: the registry key, ``algo.algorithm`` in the configs.
        config: the ``algo`` block's schema, a dataclass whose fields carry their rules
            (:func:`torchrl_kdhp.validation.setting`).
        learns: False for a fixed controller (no learning curve, one policy for every run).
        uses_kernel: whether the ``kernel`` block configures it.
        compile_exact: whether ``compile=true`` (a compiled learning step) gives its eager results to rounding
            (KDHP); DHP's gradient critic amplifies rounding differences over thousands of steps.
        learns_model: whether it learns through a plant model that ``model=learned`` may replace by one identified
            online (the model-based adaptive critics); the others refuse that setting.
    """

    name: ClassVar[str]
    config: ClassVar[type]
    learns: ClassVar[bool] = True
    uses_kernel: ClassVar[bool] = False
    compile_exact: ClassVar[bool] = False
    learns_model: ClassVar[bool] = False

    def check(self, cfg: DictConfig) -> None:
        """Raise ``TypeError`` / ``ValueError`` naming the first ``algo`` key of ``cfg`` that its schema does not allow
        (or ``model=learned`` for an algorithm that learns through no model)."""
        check_config(self.config, cfg.algo, "algo.", label=f"algo={cfg.algo.name} ({self.name})")
        if model_name(cfg) != "nominal" and not self.learns_model:
            raise ValueError(f"config key model={model_name(cfg)!r} is for the algorithms that learn through a plant model "
                             f"(model=nominal otherwise): algo={cfg.algo.name} ({self.name}) uses none it could learn")  # fmt: skip

    def settings(self, cfg: DictConfig) -> dict:
        """What the summary's settings line adds for this algorithm (beside algo, env, runs, seed)."""
        return {}

    @abstractmethod
    def run(self, cfg: DictConfig, out_dir: Path, results: ResultsFile, todo: list[int]) -> None:
        """Run the runs ``todo`` of the experiment ``cfg`` (run ``i`` seeded ``cfg.seed + i``), appending each
        run's record to ``results`` as it ends."""


class OnlineAlgorithm(Algorithm):
    """An algorithm run by the paper's online protocol, every run an element of one batch
    (:class:`~torchrl_kdhp.training.online.OnlineExperiment`): it only builds the agent."""

    @abstractmethod
    def build(self, cfg: DictConfig, env: PendulumEnv, seeds: Sequence[int]) -> Agent:
        """The policy and learner for the runs of ``env`` (element ``i`` seeded ``seeds[i]``)."""

    def run(self, cfg: DictConfig, out_dir: Path, results: ResultsFile, todo: list[int]) -> None:
        OnlineExperiment(cfg, out_dir, results, todo, self.build).run()


@dataclass
class MLPConfig:
    """A one-hidden-layer network batched over runs (:class:`~torchrl_kdhp.nets.BatchedMLP`): DHP's critic."""

    hidden: int = setting(rule=POSITIVE_INT)
    activation: str = setting(rule=one_of(ACTIVATIONS))
    init_range: float = setting(rule=SCALE)
    scale_inputs: bool = setting(rule=BOOL)


@dataclass
class ActorConfig(MLPConfig):
    """``algo.actor``: the MLP actor of the adaptive critic designs (:class:`~torchrl_kdhp.actors.MLPActor`)."""

    odd: bool = setting(rule=BOOL)
    bound_mode: str = setting(rule=one_of(BOUND_MODES))
    jacobian_at_bound: str = setting("straight_through", rule=one_of(JACOBIANS_AT_BOUND))  # du/dx in D where the straight-through bound is active
    max_grad_norm: Any = setting(None, rule=NULL | POSITIVE)  # each run's actor step bounded (OnlineLearner); null: off
    exploration_std: Any = setting(None, rule=NULL | NON_NEGATIVE)  # Gaussian noise on the applied action while learning
    lr_warmup: int = setting(0, rule=NON_NEGATIVE_INT)  # learning steps over which the actor's rate grows to actor_lr; 0: off


@dataclass
class ActorCriticConfig:
    """What the ``algo`` blocks of the adaptive critic designs share; each adds its ``critic`` block."""

    name: str = setting(rule=NAME)
    algorithm: str = setting()  # each design's own name: its subclass's rule
    actor_lr: float = setting(rule=POSITIVE)
    actor: ActorConfig = nested(ActorConfig)


def model_name(cfg: DictConfig) -> str:
    """``cfg.model.name``: ``"nominal"`` (also where a config from before the ``model`` block has none) or ``"learned"``."""
    return OmegaConf.select(cfg, "model.name", default="nominal")


def register(algorithm: Algorithm) -> Algorithm:
    """Add ``algorithm`` to :data:`ALGORITHMS` under its ``name`` (a name registers once)."""
    if algorithm.name in ALGORITHMS:
        raise ValueError(f"an algorithm named {algorithm.name!r} is already registered: {ALGORITHMS[algorithm.name]!r}")
    ALGORITHMS[algorithm.name] = algorithm
    return algorithm


def get_algorithm(cfg: DictConfig) -> Algorithm:
    """The registered algorithm that ``cfg.algo.algorithm`` names (``ValueError`` naming the choices otherwise)."""
    algo = OmegaConf.select(cfg, "algo")
    name = algo.get("algorithm") if isinstance(algo, (DictConfig, Mapping)) else None
    if name not in ALGORITHMS:
        raise ValueError(f"config key algo.algorithm must be one of {sorted(ALGORITHMS)}, got {name!r}")
    return ALGORITHMS[name]
