"""The off-policy experiment loop (TorchRL's DDPG / TD3 / SAC): one run per seed, steps to success measured.

The comparison measure: every ``algo.eval_every`` interaction steps the deterministic policy is run frozen
from the experiment's fixed test states (``eval.states`` of them, ``eval.seed``) for ``env.max_steps`` steps;
the first check at which it keeps every one of them within the limits is the run's success, and the
interaction steps (and wall time) up to it are its ``steps_to_success``. A run that does not succeed
within ``algo.step_budget`` steps is unsuccessful. The final policy (the successful one, or the last) is
then tested like every other algorithm's, by :func:`~torchrl_kdhp.training.evaluate.evaluate_policy`.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import torch
from omegaconf import DictConfig
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer, TensorSpec
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    ExplorationType,
    RewardScaling,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.utils import set_exploration_type
from torchrl.record.loggers import Logger

from torchrl_kdhp.envs import PendulumEnv
from torchrl_kdhp.training.agents import build_env
from torchrl_kdhp.training.checkpoints import save_checkpoint
from torchrl_kdhp.training.frozen import FrozenTest
from torchrl_kdhp.training.results import ResultsFile, RunRecord, attempt_logger


class OffPolicyAgent(Protocol):
    """What the loop needs of an agent (:class:`torchrl_kdhp.baselines.Baseline` is one): the exploring
    policy for the collector, the deterministic actor, one gradient step on a replay sample, and its loss
    (checkpointed)."""

    explore: TensorDictModule
    actor: TensorDictModule
    loss: torch.nn.Module

    def update(self, batch: TensorDictBase, step: int) -> dict[str, float]: ...


# builds the agent of ``cfg.algo`` for the training env's (float32, bounded) action spec and the state dim
AgentBuilder = Callable[[DictConfig, TensorSpec, int], OffPolicyAgent]


def training_env(cfg: DictConfig, env: PendulumEnv) -> TransformedEnv:
    """``env`` as the baselines see it in training: reward ``scale * (-c) + alive_bonus``, episodes cut.

    Reward and action are float32 (``DoubleToFloat``, like the networks); the observation stays float64,
    the plant's own state, and the networks cast it (:class:`~torchrl_kdhp.baselines.agents.InputScale`).

    ``algo.alive_bonus`` (default 1.0: reward ``1 - c``, as an untuned SAC prototype on this plant used) pays for every step
    alive, so failing early costs return; ``algo.episode_steps`` truncates training episodes (the env's own
    ``max_steps`` still ends a trial that long). Evaluation uses the bare env and its cost.
    """
    a = cfg.algo
    return TransformedEnv(env, Compose(
        StepCounter(max_steps=a.episode_steps, step_count_key="episode_step_count"),
        DoubleToFloat(in_keys=["reward"], in_keys_inv=["action"]),
        RewardScaling(loc=a.alive_bonus, scale=a.reward_scale),
    ))  # fmt: skip


def deterministic_policy(actor: torch.nn.Module, dtype: torch.dtype):
    """The actor's deterministic action as a plain function ``x (*S, n) -> u (*S, m)`` in the plant's dtype."""

    @torch.no_grad()
    def policy(x: torch.Tensor) -> torch.Tensor:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            td = actor(TensorDict(observation=x, batch_size=x.shape[:-1]))
        return td["action"].to(dtype)

    return policy


def train_run(
    cfg: DictConfig, seed: int, test: FrozenTest, build: AgentBuilder, logger: Logger | None = None
) -> tuple[dict, OffPolicyAgent, PendulumEnv]:
    """One independent run of ``cfg.algo`` (its agent made by ``build``) seeded ``seed``, checked by ``test``'s
    :meth:`~torchrl_kdhp.training.frozen.FrozenTest.steps_balanced`.

    Returns its learning fields of :class:`RunRecord` (no frozen test yet): ``success``,
    ``steps_to_success`` (also ``steps_to_frozen_success``, every algorithm's measure), ``steps``
    (interaction steps used), ``trials`` (training episodes ended), ``wall_s``, the learning curve
    ``curve`` (``[steps, mean steps balanced from the check states]`` per check); and the trained agent and
    its bare env.
    """
    a = cfg.algo
    torch.manual_seed(seed)
    env = build_env(cfg, [seed])
    train_env = training_env(cfg, env)
    agent = build(cfg, train_env.action_spec[0], env.plant.state_dim)
    policy = deterministic_policy(agent.actor, env.dtype)
    collector = Collector(
        train_env, agent.explore, frames_per_batch=a.frames_per_batch, total_frames=a.step_budget,
        init_random_frames=a.init_random_frames, auto_register_policy_transforms=False,
    )  # fmt: skip
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(a.buffer_size), batch_size=a.batch_size)
    start = time.perf_counter()
    frames, updates, episodes, next_check = 0, 0, 0, a.eval_every
    success, curve = False, []
    for data in collector:
        data = data.reshape(-1)
        buffer.extend(data)
        frames += data.numel()
        episodes += int(data["next", "done"].sum())
        if frames >= a.init_random_frames:
            for _ in range(a.frames_per_batch * a.updates_per_step):
                metrics = agent.update(buffer.sample(), updates)
                updates += 1
            if logger is not None:
                logger.log_metrics({f"seed{seed}/{k}": v for k, v in metrics.items()}, step=frames)
        if frames >= next_check:
            next_check += a.eval_every
            survived = test.steps_balanced(policy)
            curve.append([frames, float(survived.double().mean())])
            if bool((survived >= cfg.env.max_steps).all()):
                success = True
                if a.stop_on_success:
                    break
    wall_s = time.perf_counter() - start
    collector.shutdown()
    fields = {
        "success": success,
        "steps_to_success": curve[-1][0] if success else None,
        "frozen_check_every": a.eval_every,
        "steps_to_frozen_success": curve[-1][0] if success else None,
        "steps": frames,
        "trials": episodes,
        "wall_s": wall_s,
        "curve": curve,
    }
    return fields, agent, env


def run_offpolicy(cfg: DictConfig, out_dir: Path, results: ResultsFile, todo: list[int], build: AgentBuilder) -> None:
    """Run ``todo`` (run indices; run ``i`` seeded ``cfg.seed + i``) one after the other, appending a record each.

    Each :class:`RunRecord` has ``steps_to_success`` and the learning ``curve``; the final policy and critics
    are saved under ``checkpoints/run_<i>``.
    """
    test = FrozenTest(cfg, build_env(cfg, [cfg.seed]))
    logger = attempt_logger(out_dir, cfg.get("logger", "csv"))
    for i in todo:
        seed = cfg.seed + i
        fields, agent, env = train_run(cfg, seed, test, build, logger)
        measured = test.measure(deterministic_policy(agent.actor, env.dtype), (), 1, torch.tensor([fields["success"]]))
        results.append([RunRecord(run=i, seed=seed, **fields, **measured[0])])
        if cfg.checkpoint:
            save_checkpoint(out_dir / "checkpoints" / f"run_{i}", loss=agent.loss, seed=seed)
