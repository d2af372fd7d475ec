"""Validation of an experiment's config before any work starts: each error names the key and the range."""
from __future__ import annotations

import math
from collections.abc import Callable

from omegaconf import DictConfig, OmegaConf

from torchrl_kdhp.envs import ENV_NAMES, ENV_PLANTS, PRESETS, Imperfections
from torchrl_kdhp.envs.real import make_true_plant
from torchrl_kdhp.plants import PLANTS, make_plant
from torchrl_kdhp.training.evaluate import horizon_for

BASELINE_ALGOS = ("ddpg", "td3", "sac")  # TorchRL's own, in torchrl_kdhp.baselines
ALGOS = ("kdhp", "kdhp_v0", "kdhp_paper", "dhp", "dhp_paper", "lqr", *BASELINE_ALGOS)
KERNELS = ("gaussian", "sigmoid", "linear", "polynomial", "linear_gaussian")
DTYPES = ("float64", "float32")


def _positive_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v > 0


def _positive(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 and math.isfinite(v)


def _real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _choice(options) -> tuple[Callable, str]:
    return (lambda v: v in options), f"one of {list(options)}"


POSITIVE_INT = (_positive_int, "an integer > 0")
POSITIVE = (_positive, "a number > 0")
BOOL = ((lambda v: isinstance(v, bool)), "true or false")

COMMON = {
    "runs": POSITIVE_INT,
    "seed": ((lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0), "an integer >= 0"),
    "max_trials": POSITIVE_INT,
    "max_total_steps": ((lambda v: v is None or _positive_int(v)), "null or an integer > 0"),
    "gamma": ((lambda v: _real(v) and 0 < v < 1), "a number in (0, 1) (the frozen test's cost is discounted)"),
    "dtype": _choice(DTYPES),
    "threads": ((lambda v: v is None or _positive_int(v)), "null or an integer > 0"),
    "resume": BOOL,
    "compile": BOOL,
    "log_every": POSITIVE_INT,
    "progress": BOOL,
    "checkpoint": BOOL,
    "eval.states": POSITIVE_INT,
    "eval.seed": ((lambda v: isinstance(v, int) and v >= 0), "an integer >= 0"),
    "eval.balance_steps": (_positive_int, "an integer > 0"),  # and >= the discount's horizon: validate()
    "eval.batch_runs": POSITIVE_INT,
    "eval.max_wait_s": ((lambda v: _real(v) and v >= 0), "a number of seconds >= 0"),
    "eval.validate_impulses.rate": ((lambda v: _real(v) and 0 <= v <= 50), "a number in [0, 50] (per s, at most 1/dt)"),
    "eval.validate_impulses.std": ((lambda v: _real(v) and v >= 0), "a number >= 0"),
    "env.name": _choice(ENV_NAMES),
    "env.action_bound": POSITIVE,
    "env.theta_limit_deg": ((lambda v: _positive(v) and v < 90), "a number in (0, 90)"),
    "env.x_limit": POSITIVE,
    "env.max_steps": POSITIVE_INT,
    "env.lqr_R": POSITIVE,
    "algo.name": _choice(ALGOS),
}
ACTOR = {
    "algo.actor_lr": POSITIVE,
    "algo.actor.hidden": POSITIVE_INT,
    "algo.actor.activation": _choice(("sigmoid", "tanh")),
    "algo.actor.init_range": POSITIVE,
    "algo.actor.odd": BOOL,
    "algo.actor.bound_mode": _choice(("straight_through", "clamp", "tanh")),
    "algo.actor.scale_inputs": BOOL,
}
KERNEL_CRITIC = {
    "algo.critic.capacity": POSITIVE_INT,
    "algo.critic.ald_threshold": POSITIVE,
    "algo.critic.forgetting": ((lambda v: _real(v) and 0 < v <= 1), "a number in (0, 1]"),
    "algo.critic.p0": POSITIVE,
    "algo.critic.td_mode": _choice(("bootstrap", "lstd")),
    "algo.critic.scale_inputs": BOOL,
    "algo.critic.odd": BOOL,
    "algo.critic.trace_decay": ((lambda v: _real(v) and 0 <= v < 1), "a number in [0, 1)"),
    "algo.critic.bounded_forgetting": BOOL,
    "algo.critic.growth": _choice(("zero", "krls")),
    "algo.critic.bounded_trace": BOOL,
    "algo.critic.dictionary": _choice(("online", "prebuilt")),
    "algo.critic.prebuilt_samples": POSITIVE_INT,
    "kernel.name": _choice(KERNELS),
}
MLP_CRITIC = {
    "algo.critic_lr": POSITIVE,
    "algo.critic.hidden": POSITIVE_INT,
    "algo.critic.activation": _choice(("sigmoid", "tanh")),
    "algo.critic.init_range": POSITIVE,
    "algo.critic.scale_inputs": BOOL,
}
KERNEL_PARAMS = {
    "gaussian": {"kernel.sigma": POSITIVE},
    "sigmoid": {"kernel.k": POSITIVE, "kernel.theta": (_real, "a finite number")},
    "linear": {},
    "polynomial": {"kernel.degree": POSITIVE_INT},
    "linear_gaussian": {"kernel.sigma": POSITIVE, "kernel.weight": POSITIVE},
}
LQR = {"algo.R": POSITIVE}
UNIT = ((lambda v: _real(v) and 0 < v <= 1), "a number in (0, 1]")
NON_NEGATIVE = ((lambda v: _real(v) and v >= 0), "a number >= 0")
NON_NEGATIVE_INT = ((lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0), "an integer >= 0")
BASELINE = {
    "algo.step_budget": POSITIVE_INT,
    "algo.eval_every": POSITIVE_INT,
    "algo.stop_on_success": BOOL,
    "algo.gamma": UNIT,
    "algo.alive_bonus": (_real, "a finite number"),
    "algo.reward_scale": POSITIVE,
    "algo.episode_steps": POSITIVE_INT,
    "algo.init_random_frames": NON_NEGATIVE_INT,
    "algo.frames_per_batch": POSITIVE_INT,
    "algo.updates_per_step": POSITIVE_INT,
    "algo.batch_size": POSITIVE_INT,
    "algo.buffer_size": POSITIVE_INT,
    "algo.hidden": POSITIVE_INT,
    "algo.layers": POSITIVE_INT,
    "algo.scale_inputs": BOOL,
    "algo.lr_actor": POSITIVE,
    "algo.lr_critic": POSITIVE,
    "algo.tau": UNIT,
}
BASELINE_EXTRA = {
    "ddpg": {"algo.exploration_noise": NON_NEGATIVE},
    "td3": {"algo.exploration_noise": NON_NEGATIVE, "algo.policy_noise": NON_NEGATIVE,
            "algo.noise_clip": NON_NEGATIVE, "algo.policy_delay": POSITIVE_INT},
    "sac": {"algo.lr_alpha": POSITIVE, "algo.alpha_init": POSITIVE},
}


def _check(cfg: DictConfig, rules: dict) -> None:
    for key, (ok, allowed) in rules.items():
        value = OmegaConf.select(cfg, key, default="<missing>")
        if isinstance(value, str) and value == "<missing>":
            raise ValueError(f"config key {key} is missing; it must be {allowed}")
        if not ok(value):
            raise ValueError(f"config key {key} must be {allowed}, got {value!r}")


def validate(cfg: DictConfig) -> None:
    """Raise ``ValueError`` naming the first key whose value is out of range; return silently otherwise."""
    _check(cfg, COMMON)
    T = horizon_for(cfg.gamma)  # the frozen test's J sums the discounted cost this far
    if cfg.eval.balance_steps < T:
        raise ValueError(f"config key eval.balance_steps must be an integer >= {T} (gamma^T < 1e-6 for "
                         f"gamma={cfg.gamma}), got {cfg.eval.balance_steps!r}")
    _check_real(cfg)
    deploy = OmegaConf.select(cfg, "eval.deploy")
    same_plant = [k for k, v in ENV_PLANTS.items() if v == ENV_PLANTS[cfg.env.name]]
    if deploy is not None and deploy not in same_plant:
        raise ValueError(f"config key eval.deploy must be null or one of {same_plant}, got {deploy!r}")
    algo = cfg.algo.name
    if algo == "lqr":
        _check(cfg, LQR)
        return
    if algo in BASELINE_ALGOS:
        _check(cfg, BASELINE)
        _check(cfg, BASELINE_EXTRA[algo])
        for key in ("algo.eval_every", "algo.init_random_frames"):
            if OmegaConf.select(cfg, key) % cfg.algo.frames_per_batch:
                raise ValueError(f"config key {key} must be a multiple of algo.frames_per_batch "
                                 f"({cfg.algo.frames_per_batch}), got {OmegaConf.select(cfg, key)!r}")
        _check_scale(cfg, ("env.actor_scale",))
        return
    _check(cfg, ACTOR)
    if algo.startswith("kdhp"):
        _check(cfg, KERNEL_CRITIC)
        _check(cfg, KERNEL_PARAMS[cfg.kernel.name])
    else:
        _check(cfg, MLP_CRITIC)
    _check_scale(cfg, ("env.actor_scale", "env.kernel_scale"))


def _check_scale(cfg: DictConfig, keys: tuple[str, ...]) -> None:
    n = PLANTS[ENV_PLANTS[cfg.env.name]].state_dim
    for key in keys:
        value = OmegaConf.select(cfg, key)
        if value is None or len(value) != n or not all(_positive(v) for v in value):
            raise ValueError(f"config key {key} must be a list of {n} numbers > 0, got {value!r}")


def _check_real(cfg: DictConfig) -> None:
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
        make_true_plant(make_plant(ENV_PLANTS[cfg.env.name]), imp)  # checks the mismatch's names and values
    except (ValueError, TypeError) as err:
        raise ValueError(f"config key env.real.{err}") from None
    n = PLANTS[ENV_PLANTS[cfg.env.name]].state_dim
    if imp.sensor_noise_std is not None and len(imp.sensor_noise_std) != n:
        raise ValueError(f"config key env.real.sensor_noise_std must be null or a list of {n} numbers >= 0, got {list(imp.sensor_noise_std)}")
