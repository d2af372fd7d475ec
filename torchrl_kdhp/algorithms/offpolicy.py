"""``algo.algorithm: ddpg | td3 | sac``: TorchRL's own off-policy agents, one loop for the three
(:func:`~torchrl_kdhp.training.offpolicy.run_offpolicy`), each its own schema and agent builder."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig

from torchrl_kdhp.algorithms.base import NAME, Algorithm, register
from torchrl_kdhp.baselines import build_ddpg, build_sac, build_td3
from torchrl_kdhp.training.offpolicy import AgentBuilder, run_offpolicy
from torchrl_kdhp.training.results import ResultsFile
from torchrl_kdhp.validation import (
    BOOL,
    NON_NEGATIVE_INT,
    POSITIVE_INT,
    Rule,
    check,
    number,
    one_of,
    setting,
)

UNIT = number(0, 1, low_open=True)
# values that enter TorchRL's float32 networks, optimizers and noise: within float32's range (about 3.4e38)
F32_MAX = 3e38
REAL_F32 = number(-F32_MAX, F32_MAX)
POSITIVE_F32 = number(0, F32_MAX, low_open=True)
NON_NEGATIVE_F32 = number(0, F32_MAX)


@dataclass
class OffPolicyConfig:
    """What DDPG, TD3 and SAC share (conf/algo/offpolicy/common.yaml says each)."""

    name: str = setting(rule=NAME)
    algorithm: str = setting(rule=one_of(["ddpg", "td3", "sac"]))
    step_budget: int = setting(rule=POSITIVE_INT)
    eval_every: int = setting(rule=POSITIVE_INT)  # a multiple of frames_per_batch: OffPolicy.check
    stop_on_success: bool = setting(rule=BOOL)
    gamma: float = setting(rule=UNIT)
    alive_bonus: float = setting(rule=REAL_F32)
    reward_scale: float = setting(rule=POSITIVE_F32)
    episode_steps: int = setting(rule=POSITIVE_INT)
    init_random_frames: int = setting(rule=NON_NEGATIVE_INT)  # a multiple of frames_per_batch
    frames_per_batch: int = setting(rule=POSITIVE_INT)
    updates_per_step: int = setting(rule=POSITIVE_INT)
    batch_size: int = setting(rule=POSITIVE_INT)
    buffer_size: int = setting(rule=POSITIVE_INT)
    hidden: int = setting(rule=POSITIVE_INT)
    layers: int = setting(rule=POSITIVE_INT)
    scale_inputs: bool = setting(rule=BOOL)
    lr_actor: float = setting(rule=POSITIVE_F32)
    lr_critic: float = setting(rule=POSITIVE_F32)
    tau: float = setting(rule=UNIT)


@dataclass
class DDPGConfig(OffPolicyConfig):
    exploration_noise: float = setting(rule=NON_NEGATIVE_F32)


@dataclass
class TD3Config(DDPGConfig):
    policy_noise: float = setting(rule=NON_NEGATIVE_F32)
    noise_clip: float = setting(rule=NON_NEGATIVE_F32)
    policy_delay: int = setting(rule=POSITIVE_INT)


@dataclass
class SACConfig(OffPolicyConfig):
    lr_alpha: float = setting(rule=POSITIVE_F32)
    alpha_init: float = setting(rule=POSITIVE_F32)


class OffPolicy(Algorithm):
    """A TorchRL agent trained from a collector and a replay buffer, one run after another."""

    def __init__(self, name: str, config: type, build_agent: AgentBuilder) -> None:
        self.name, self.config, self.build_agent = name, config, build_agent

    def __repr__(self) -> str:
        return f"OffPolicy({self.name!r})"

    def check(self, cfg: DictConfig) -> None:
        super().check(cfg)
        a = cfg.algo
        multiple = Rule(f"a multiple of algo.frames_per_batch ({a.frames_per_batch})", lambda v: True,
                        lambda v: v % a.frames_per_batch == 0)  # fmt: skip
        for key in ("eval_every", "init_random_frames"):
            check(f"config key algo.{key}", a[key], multiple)
        every = cfg.eval.get("check_every")
        if every is not None and every != a.eval_every:  # a baseline's check is its success: one interval
            raise ValueError(f"config key eval.check_every must be null or algo.eval_every ({a.eval_every}) for "
                             f"algo={a.name}, whose success is that check; got {every}")  # fmt: skip
        if cfg.get("success_trials", 1) != 1:  # no trials: a baseline stops at its first successful check
            raise ValueError(f"config key success_trials must be 1 for algo={a.name}, which learns in episodes "
                             f"until its first successful frozen check, not in the protocol's trials; got "
                             f"{cfg.success_trials}")  # fmt: skip

    def settings(self, cfg: DictConfig) -> dict:
        return {"step_budget": cfg.algo.step_budget}

    def run(self, cfg: DictConfig, out_dir: Path, results: ResultsFile, todo: list[int]) -> None:
        run_offpolicy(cfg, out_dir, results, todo, self.build_agent)


DDPG = register(OffPolicy("ddpg", DDPGConfig, build_ddpg))
TD3 = register(OffPolicy("td3", TD3Config, build_td3))
SAC = register(OffPolicy("sac", SACConfig, build_sac))
