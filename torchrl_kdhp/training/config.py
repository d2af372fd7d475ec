"""The experiment's config schema (everything but the ``algo`` block): dataclasses whose fields carry their checks.

:func:`check_experiment` checks a composed config's top level, ``env`` and ``eval`` against these
schemas before any work starts, including the limits derived from the values themselves (the frozen
test's horizon from ``gamma``, the impulse rate from the plant's control period, the scale lists'
length from its state dimension). The ``algo`` block is checked by its algorithm
(:mod:`torchrl_kdhp.algorithms`), the ``kernel`` block by :func:`torchrl_kdhp.kernels.check_kernel_config`.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from torchrl_kdhp.control import LQRPolicy
from torchrl_kdhp.envs import ENV_NAMES, ENV_PLANTS, PRESETS, Estimator, Imperfections
from torchrl_kdhp.envs.real import make_true_plant
from torchrl_kdhp.nets import ACTIVATIONS
from torchrl_kdhp.plants import make_plant
from torchrl_kdhp.models import MODEL_NETWORKS
from torchrl_kdhp.training.agents import config_block
from torchrl_kdhp.training.evaluate import horizon_for
from torchrl_kdhp.training.results import LOGGERS, missing_logger_package
from torchrl_kdhp.validation import (
    ANY,
    BOOL,
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    NULL,
    POSITIVE,
    POSITIVE_INT,
    Rule,
    check,
    check_config,
    integer,
    nested,
    number,
    one_of,
    sequence,
    setting,
)

DTYPES = ("float64", "float32")
# settings that do not change a run's results (how many runs, how fast, what is logged or measured besides):
# a run directory's runs may be resumed with other values of these, and reproduce_paper.py's directories
# ignore them; a dotted key is a nested one (eval.check_every: the frozen check while learning, whose
# records say their own interval)
NEUTRAL_KEYS = ("runs", "threads", "progress", "resume", "log_every", "logger", "checkpoint", "experiment", "compile",
                "eval.check_every", "shrink")  # fmt: skip


# settings added after runs were recorded, with the default that does what the code did before them: left out of
# a run's settings at that default (dotted keys are nested ones)
LATER_DEFAULTS = {"model": {"name": "nominal"}, "algo.actor.max_grad_norm": None, "algo.actor.exploration_std": None,
                  "algo.actor.jacobian_at_bound": "straight_through", "algo.critic.actor_after": 0, "algo.critic.actor_on_dictionary": 0.0, "algo.critic.target_horizon": 1,
                  "algo.critic.dictionary_sweep": 0.0,
                  "algo.actor.lr_warmup": 0, "eval.deploy_estimator": None, "env.estimator.actuator_tau": None,
                  "success_trials": 1}


def result_settings(cfg: DictConfig) -> dict:
    """The resolved config as a dict, without Hydra's block and without ``NEUTRAL_KEYS``: the settings that
    decide a run's results. The settings added later are left out at their defaults (``LATER_DEFAULTS``): runs
    made before they existed ran as those defaults do, so their directories keep matching; so is a rig's
    ``env.estimator`` block whose ``kind`` is null (no estimator: its other keys decide nothing)."""
    tree = OmegaConf.to_container(cfg, resolve=True)
    tree.pop("hydra", None)
    for key, default in LATER_DEFAULTS.items():
        *parents, leaf = key.split(".")
        node = tree
        for k in parents:
            node = node.get(k) if isinstance(node, dict) else None
        if isinstance(node, dict) and leaf in node and node[leaf] == default:
            node.pop(leaf)
    env = tree.get("env")
    if isinstance(env, dict) and isinstance(env.get("estimator"), dict) and env["estimator"].get("kind") is None:
        env.pop("estimator")  # no estimator (the rig's measurement, as before it existed): its other keys decide nothing
    for key in NEUTRAL_KEYS:
        *parents, leaf = key.split(".")
        node = tree
        for k in parents:
            node = node.get(k) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(leaf, None)
    return tree


@dataclass
class EnvConfig:
    """``env``: the plant, its failure limits and the scales the learners divide states by (conf/env/*.yaml)."""

    name: str = setting(rule=one_of(ENV_NAMES))
    action_bound: float = setting(rule=POSITIVE)
    theta_limit_deg: float = setting(rule=number(0, 90, low_open=True, high_open=True))
    x_limit: float = setting(rule=POSITIVE)
    max_steps: int = setting(rule=POSITIVE_INT)
    actor_scale: Any = setting(rule=sequence(POSITIVE))  # its length, the plant's state dim: check_experiment
    kernel_scale: Any = setting(rule=sequence(POSITIVE))
    lqr_R: float = setting(rule=POSITIVE)
    real: Any = setting(None, rule=NULL | Rule("a mapping of Imperfections' fields", lambda v: isinstance(v, dict)))
    estimator: Any = setting(None, rule=NULL | Rule("a mapping of kind (null or kalman) and Estimator's fields", lambda v: isinstance(v, dict)))


@dataclass
class ImpulsesConfig:
    """``eval.validate_impulses``: the disturbed simulation a scheme-1 policy must also balance."""

    rate: float = setting(rule=NON_NEGATIVE)  # and at most 1/dt: check_experiment
    std: float = setting(rule=NON_NEGATIVE)


@dataclass
class EvalConfig:
    """``eval``: the frozen-policy test of every finished run (:mod:`torchrl_kdhp.training.evaluate`)."""

    states: int = setting(rule=POSITIVE_INT)
    seed: int = setting(rule=NON_NEGATIVE_INT)
    balance_steps: int = setting(rule=POSITIVE_INT)  # and at least the discount's horizon: check_experiment
    batch_runs: int = setting(rule=POSITIVE_INT)
    max_wait_s: float = setting(rule=NON_NEGATIVE)
    deploy: Any = setting(None, rule=NULL | one_of(ENV_NAMES))  # and of the same plant: check_experiment
    deploy_estimator: Any = setting(None, rule=NULL | Rule("a mapping of kind (null or kalman) and Estimator's fields", lambda v: isinstance(v, dict)))
    check_every: Any = setting(None, rule=NULL | POSITIVE_INT)  # an off-policy baseline: its algo.eval_every
    validate_impulses: ImpulsesConfig = nested(ImpulsesConfig)


@dataclass
class ModelConfig:
    """``model``: the learner's plant model (conf/model/*.yaml): the plant's equations, or one learned online
    (:mod:`torchrl_kdhp.models`; the other keys are its settings, absent for ``nominal``)."""

    name: str = setting(rule=one_of(("nominal", "learned")))
    network: str = setting("linear", rule=one_of(MODEL_NETWORKS))
    degree: int = setting(1, rule=integer(1, 3))
    p0: float = setting(1e4, rule=POSITIVE)
    forgetting: float = setting(1.0, rule=number(0, 1, low_open=True))
    bounded_forgetting: bool = setting(False, rule=BOOL)
    hidden: int = setting(20, rule=POSITIVE_INT)
    activation: str = setting("tanh", rule=one_of(ACTIVATIONS))
    init_range: float = setting(0.1, rule=POSITIVE)
    lr: float = setting(1e-2, rule=POSITIVE)
    excitation_std: float = setting(0.2, rule=NON_NEGATIVE)  # conf/model/learned.yaml's


@dataclass
class ExperimentConfig:
    """The top level of ``kdhp-train``'s config (conf/config.yaml); ``algo`` and ``kernel`` have their own schemas."""

    runs: int = setting(rule=POSITIVE_INT)
    seed: int = setting(rule=NON_NEGATIVE_INT)
    max_trials: int = setting(rule=POSITIVE_INT)
    success_trials: int = setting(1, rule=POSITIVE_INT)  # absent in run directories from before it: 1
    max_total_steps: Any = setting(None, rule=NULL | POSITIVE_INT)
    shrink: Any = setting(None, rule=NULL | number(0, 1, low_open=True, high_open=True))
    # the frozen test's cost is discounted: 1 is excluded (its sum has no horizon)
    gamma: float = setting(rule=number(0, 1, low_open=True, high_open=True))
    dtype: str = setting(rule=one_of(DTYPES))
    threads: Any = setting(None, rule=NULL | POSITIVE_INT)
    compile: bool = setting(rule=BOOL)
    resume: bool = setting(rule=BOOL)
    log_every: int = setting(rule=POSITIVE_INT)
    logger: str = setting("csv", rule=one_of(tuple(LOGGERS)))
    progress: bool = setting(rule=BOOL)
    checkpoint: bool = setting(rule=BOOL)
    env: EnvConfig = nested(EnvConfig)
    eval: EvalConfig = nested(EvalConfig)
    model: ModelConfig = nested(ModelConfig, required=False)  # absent in run directories from before it: nominal
    algo: Any = setting(rule=ANY)
    kernel: Any = setting(rule=ANY)
    experiment: Any = setting(None, rule=ANY)  # a paper experiment's description (conf/experiment/*.yaml)


def check_experiment(cfg: DictConfig) -> None:
    """Raise ``TypeError`` / ``ValueError`` naming the first top-level, ``env`` or ``eval`` key out of range."""
    top = {k: cfg[k] for k in cfg if k != "hydra"}
    check_config(ExperimentConfig, top, "", label="the experiment")
    missing = missing_logger_package(cfg.get("logger", "csv"))
    if missing is not None:
        raise ValueError(f"config key logger={cfg.logger!r} needs the {missing} package, which is not installed: "
                         f"pip install 'torchrl-kdhp[{cfg.logger}]' (or logger=csv, the default)")  # fmt: skip
    success_trials = cfg.get("success_trials", 1)
    check("config key success_trials", success_trials,
          replace(integer(1, cfg.max_trials), allowed=f"an integer in [1, max_trials={cfg.max_trials}]"))
    T = horizon_for(cfg.gamma)  # the frozen test's J sums the discounted cost this far
    check("config key eval.balance_steps", cfg.eval.balance_steps,
          replace(integer(T), allowed=f"an integer >= {T} (gamma^T < 1e-6 for gamma={cfg.gamma})"))
    plant = make_plant(ENV_PLANTS[cfg.env.name])
    check_lqr_weight("env.lqr_R", cfg.env.lqr_R, plant)
    per_second = 1.0 / plant.dt
    check("config key eval.validate_impulses.rate", cfg.eval.validate_impulses.rate,
          replace(number(0, per_second), allowed=f"a number in [0, {per_second:g}] (per s, at most 1/dt)"))
    n = plant.state_dim
    for key in ("env.actor_scale", "env.kernel_scale"):
        check(f"config key {key}", list(OmegaConf.select(cfg, key)), sequence(POSITIVE, n))
    same_plant = [k for k, v in ENV_PLANTS.items() if v == ENV_PLANTS[cfg.env.name]]
    check("config key eval.deploy", OmegaConf.select(cfg, "eval.deploy"), NULL | one_of(same_plant))
    _check_real(cfg, plant)
    _check_estimator(cfg, plant)


def check_lqr_weight(key: str, R: float, plant) -> None:
    """A ``ValueError`` naming config key ``key`` when LQR on ``plant``'s linearization has no finite solution for
    the control weight ``R`` (already checked > 0): the gain is solved once here, before any work."""
    try:
        LQRPolicy(plant, R=R, action_bound=None)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise ValueError(f"config key {key}={R!r}: LQR's Riccati equation has no finite solution for it ({err})") from None


def _check_real(cfg: DictConfig, plant) -> None:
    """An emulated rig's ``env.real`` block must build its :class:`Imperfections` (each error names the field)."""
    real = OmegaConf.select(cfg, "env.real")
    if cfg.env.name not in PRESETS:
        if real is not None:
            raise ValueError(f"config key env.real applies only to env.name in {sorted(PRESETS)}, got {cfg.env.name!r}")
        return
    if real is None:
        return
    try:
        imp = Imperfections.from_dict(OmegaConf.to_container(real))
        make_true_plant(plant, imp)  # checks the mismatch's names and values
    except (ValueError, TypeError) as err:
        raise type(err)(f"config key env.real.{err}") from None
    if imp.sensor_noise_std is not None:
        check("config key env.real.sensor_noise_std", list(imp.sensor_noise_std), sequence(NON_NEGATIVE, plant.state_dim))


def _check_estimator(cfg: DictConfig, plant) -> None:
    """``env.estimator`` and ``eval.deploy_estimator`` (a rig's only: ``env.name``'s, ``eval.deploy``'s) must build
    an :class:`Estimator`, with one ``measurement_std`` per measured position when given (each error names the key)."""
    for key, rig in (("env.estimator", cfg.env.name), ("eval.deploy_estimator", OmegaConf.select(cfg, "eval.deploy"))):
        block = config_block(cfg, key)
        if block is None:
            continue
        if rig not in PRESETS:
            raise ValueError(f"config key {key} applies only to a rig ({sorted(PRESETS)}), got {rig!r}")
        try:
            est = Estimator.from_dict(block)
        except (ValueError, TypeError) as err:
            raise type(err)(f"config key {key}.{err}") from None
        if est is not None and est.measurement_std is not None:
            p = 1 + len(plant.angle_indices)
            check(f"config key {key}.measurement_std", list(est.measurement_std), sequence(POSITIVE, p))
