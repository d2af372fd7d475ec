"""The online experiment loop: the paper's protocol over a batch of runs, each run's record written as it ends."""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from omegaconf import DictConfig
from tqdm.auto import tqdm

from torchrl_kdhp.control import costate_accuracy
from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.envs import PendulumEnv
from torchrl_kdhp.training.agents import Agent, build_env
from torchrl_kdhp.training.checkpoints import save_checkpoint
from torchrl_kdhp.training.frozen import FrozenCheck, FrozenTest, FrozenTestQueue
from torchrl_kdhp.training.protocol import ProtocolState, run_protocol
from torchrl_kdhp.training.results import ResultsFile, RunRecord, attempt_logger

AgentBuilder = Callable[[DictConfig, PendulumEnv, Sequence[int]], Agent]


class OnlineExperiment:
    """Runs ``todo`` (run indices; run ``i`` seeded ``cfg.seed + i``) as one batch under :func:`run_protocol`.

    ``build(cfg, env, seeds)`` makes the agent for the batched env. Every finished run waits in a
    :class:`FrozenTestQueue`, is tested by the experiment's :class:`FrozenTest` and appended to ``results``
    as a :class:`RunRecord`; the logger (``cfg.logger``) gets the learner's metrics every ``cfg.log_every`` steps (and the
    costate's accuracy where the agent has a critic), and the finished runs' actors and critics are saved as a
    TorchRL checkpoint under ``out_dir/checkpoints`` when their records are written. With ``eval.check_every``
    the runs are also checked on the baselines' success criterion while they learn (:class:`FrozenCheck`),
    and each record says its ``steps_to_frozen_success``.
    """

    def __init__(self, cfg: DictConfig, out_dir: Path, results: ResultsFile, todo: list[int], build: AgentBuilder) -> None:
        self.cfg, self.out_dir, self.results, self.todo = cfg, out_dir, results, todo
        self.seeds = [cfg.seed + i for i in todo]
        self.env = build_env(cfg, self.seeds)
        self.agent = build(cfg, self.env, self.seeds)
        self.test = FrozenTest(cfg, self.env)
        self.queue = FrozenTestQueue(self.record_finished, batch_runs=cfg.eval.batch_runs, max_wait_s=cfg.eval.max_wait_s)
        self.logger = attempt_logger(out_dir, cfg.get("logger", "csv"))
        every = cfg.eval.get("check_every")
        self.check = None if every is None else FrozenCheck(self.test, every=every, runs=len(self.seeds))
        self.bar = None
        self.state: ProtocolState | None = None  # the protocol's, once it runs: where each run sits in the batch

    def positions(self, idx: torch.Tensor) -> torch.Tensor:
        """Where the runs ``idx`` sit in the agent's batch (``idx`` itself until finished runs leave it)."""
        return idx if self.state is None else self.state.positions(idx)

    def policy_of(self, idx: torch.Tensor) -> tuple[torch.nn.Module, tuple[int, ...]]:
        """The current policy of the runs ``idx`` (a copy) and its batch shape (``()``: a fixed controller's,
        one policy for every run)."""
        if self.agent.learner is None:
            return self.agent.actor, ()
        return self.agent.actor.select_runs(self.positions(idx)), (len(idx),)

    def check_frozen(self, idx: torch.Tensor, steps: torch.Tensor) -> None:
        """The baselines' check of those of the runs ``idx`` (after ``steps`` interaction steps each) that
        have not met it yet."""
        todo = self.check.pending(idx)
        if len(todo):
            self.check.check(*self.policy_of(todo), todo, steps[todo])

    def costate(self) -> dict | None:
        """The learned costate against the exact one of each run's linearized closed loop, on the test states
        (None without a critic, or with one test state: a slope needs two), for the runs in the agent's batch
        (index by :meth:`positions`)."""
        if self.agent.critic is None or len(self.test.states) < 2:
            return None
        loss = getattr(self.agent.learner, "loss", None)
        costate = getattr(loss, "costate", self.agent.critic)  # a value critic's costate is its gradient
        return costate_accuracy(costate, self.agent.actor, self.env.plant, self.test.states,
                                gamma=self.cfg.gamma, batch_shape=tuple(self.agent.actor.batch_shape))  # fmt: skip

    def model_error(self, idx: torch.Tensor) -> tuple[list, list] | None:
        """With a learned model: each of the runs ``idx``' relative errors of ``F`` and ``G`` at the origin against the
        plant the env simulates (a rig's true plant), or None; a non-finite error is None."""
        model = self.agent.model
        if model is None:
            return None
        truth = getattr(self.env, "true_plant", self.env.plant)
        A, B = (T.double() for T in truth.linearize())
        zeros = torch.zeros(*model.batch_shape, truth.state_dim + truth.action_dim, dtype=model.input_scale.dtype)
        F, G = model.jacobians(zeros[:, : truth.state_dim], zeros[:, truth.state_dim :])
        pos = self.positions(idx)
        errors = [((L.double() - T).flatten(1).norm(dim=-1) / T.norm())[pos] for L, T in ((F, A), (G, B))]
        return tuple([v if math.isfinite(v) else None for v in e.tolist()] for e in errors)

    def record_finished(self, idx: torch.Tensor, state: ProtocolState) -> None:
        """Test the finished runs ``idx`` frozen and append their records."""
        agent, self.state = self.agent, state
        pos = self.positions(idx)
        frozen, shape = self.policy_of(idx)  # a fixed controller: every run's frozen policy is the same
        measured = self.test.measure(frozen, shape, len(idx), state.success[idx])
        if self.check is not None:  # the final policy, at the run's last step (unless it met the check before)
            self.check_frozen(idx, state.steps)
        sizes = agent.critic.size[pos] if isinstance(agent.critic, KernelCritic) else None
        acc = self.costate()
        nonfinite = {} if agent.learner is None else {  # over the runs in the agent's batch now
            name: ~finite_runs(m, agent.actor.batch_shape.numel())
            for name, m in (("actor", agent.actor), ("critic", agent.critic), ("model", agent.model)) if m is not None
        }  # fmt: skip
        model_error = self.model_error(idx)
        records = []
        for j, i in enumerate(idx.tolist()):
            records.append(RunRecord(
                run=self.todo[i],
                seed=self.seeds[i],
                success=bool(state.success[i]),
                # the protocol's measure: the first success's trials and steps (a run may learn on past it)
                trials=int(state.trials[i] if state.success_trials[i] < 0 else state.success_trials[i]),
                steps=int(state.steps[i] if state.success_steps[i] < 0 else state.success_steps[i]),
                learned_trials=int(state.trials[i]),
                learned_steps=int(state.steps[i]),
                wall_s=float(state.wall_s[i]),
                act_ms=1e3 * float(state.act_s[i]) / max(int(state.steps[i]), 1),
                dict_size=None if sizes is None else int(sizes[j]),
                trial_lengths=state.trial_lengths[i],
                costate_slope=None if acc is None else _finite_or_none(acc["slope"][pos[j]]),
                costate_corr=None if acc is None else _finite_or_none(acc["corr"][pos[j]]),
                # a learner whose weights are inf or NaN now (nonfinite), and which part diverged first, when
                nonfinite=[name for name, bad in nonfinite.items() if bool(bad[pos[j]])],
                diverged=state.divergence(i),
                frozen_check_every=None if self.check is None else self.check.every,
                steps_to_frozen_success=None if self.check is None else self.check.steps_to_success(i),
                **({} if model_error is None else {"model_error_F": model_error[0][j], "model_error_G": model_error[1][j]}),
                **measured[j],
            ))  # fmt: skip
        if self.cfg.checkpoint:  # first: a run whose record is written has its checkpoint
            self.save(idx)
        self.results.append(records)
        self.progress(state)

    def progress(self, state: ProtocolState) -> None:
        """The bar counts trials over all runs: a running run's ended trials, a finished run's whole budget
        (``max_trials``), so it reaches its total when every run has finished and its rate gives an ETA."""
        done = int(torch.where(state.finished, self.cfg.max_trials, state.trials).sum())
        self.bar.update(done - self.bar.n)
        self.bar.set_postfix(runs_finished=f"{int(state.finished.sum())}/{len(self.todo)}", step=int(state.steps.max()))

    def save(self, idx: torch.Tensor) -> None:
        """A TorchRL checkpoint of the finished runs ``idx``' actors and critics, written before their records,
        so that a run whose record is written has its checkpoint, whatever stops the experiment. (A run whose
        checkpoint was written but not its record runs again on resume; the newer checkpoint is the one
        :func:`~torchrl_kdhp.load_agent` reads.)"""
        agent, pos = self.agent, self.positions(idx)
        runs = [self.todo[i] for i in idx.tolist()]
        components = {"runs": runs, "seeds": [self.seeds[i] for i in idx.tolist()]}
        if agent.learner is None:  # a fixed controller: one policy for every run
            components["actor"] = agent.actor
        else:
            components["actor"] = agent.actor.select_runs(pos)
            if agent.critic is not None:
                components["critic"] = agent.critic.select_runs(pos)
            if agent.model is not None:  # model=learned: the model the run identified
                components["model"] = agent.model.select_runs(pos)
        directory = self.out_dir / "checkpoints"
        count = sum(1 for _ in directory.iterdir()) if directory.is_dir() else 0
        save_checkpoint(directory / f"group_{count:03d}_runs_{min(runs)}-{max(runs)}", **components)

    def log(self, t: int, metrics: dict, state: ProtocolState) -> None:
        """Test the waiting runs if it is time; check the learning runs every ``eval.check_every`` steps; every
        ``cfg.log_every`` steps, one row of the CSV log."""
        self.state = state
        self.queue.poll()
        if self.check is not None and (t + 1) % self.check.every == 0:  # the learning runs have t + 1 steps each
            self.check_frozen((~state.finished).nonzero().flatten(), state.steps)
        if t % self.cfg.log_every:
            return
        self.progress(state)
        if self.logger is None:
            return
        row = {k: float(v) for k, v in metrics.items()}
        row.update(runs_finished=float(state.finished.sum()), trials_mean=float(state.trials.double().mean()))
        if self.check is not None:
            row.update(frozen_success=float((self.check.met_at >= 0).double().mean()), frozen_check_s=self.check.seconds)
        acc = self.costate()
        if acc is not None:  # means over the learning runs whose closed loop has a costate
            learning = ~state.finished if state.rows is None else ~state.finished[state.rows]  # the batch's runs
            row["costate_available"] = float(acc["available"][learning].double().mean())
            for key in ("slope", "corr"):
                values = acc[key][learning & acc["available"]].mean(0)  # (n,); NaN where no run has one
                row.update({f"costate_{key}_{j}": float(v) for j, v in enumerate(values)})
        self.logger.log_metrics(row, step=t)

    def run(self) -> None:
        cfg, agent = self.cfg, self.agent
        self.bar = tqdm(total=len(self.todo) * cfg.max_trials, desc=f"{cfg.algo.name} {cfg.env.name}", unit="trial",
                        disable=not cfg.progress)  # fmt: skip
        if self.check is not None:  # the policies before any learning (step 0)
            runs = torch.arange(len(self.seeds))
            self.check_frozen(runs, torch.zeros_like(runs))
        try:
            run_protocol(
                self.env, agent.policy, agent.learner, max_trials=cfg.max_trials, max_total_steps=cfg.max_total_steps,
                success_trials=cfg.get("success_trials", 1),
                on_finished=self.queue.add, on_step=self.log, shrink=cfg.get("shrink"),
                on_shrink=lambda state: self.queue.flush(),  # their tests need their policies, still in the batch
            )  # fmt: skip
        finally:  # also when the protocol stopped early: the runs that finished keep their records and checkpoints
            self.queue.flush()
            self.bar.close()


def _finite_or_none(values: torch.Tensor) -> list[float] | None:
    """A run's per-component values as a list, or None where the costate is not available (NaN)."""
    return values.tolist() if bool(torch.isfinite(values).all()) else None


def finite_runs(module: torch.nn.Module, runs: int) -> torch.Tensor:
    """Whether each of ``runs`` runs' parameters and own buffers (leading dim ``runs``) are all finite: ``(runs,)``."""
    ok = torch.ones(runs, dtype=torch.bool)
    for t in [*module.parameters(), *module.buffers(recurse=False)]:
        if t.is_floating_point() and t.ndim >= 1 and t.shape[0] == runs:
            ok &= torch.isfinite(t.detach().reshape(runs, -1)).all(-1).cpu()
    return ok
