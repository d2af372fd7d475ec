"""An experiment's frozen-policy test (its test states, LQR's reference, scheme 1's deploy and disturbed envs)
and the queue that tests finished runs together."""
from __future__ import annotations

import time
from collections.abc import Callable

import torch
from omegaconf import DictConfig

from torchrl_kdhp.control import LQRPolicy
from torchrl_kdhp.envs import ENV_PLANTS, PendulumEnv
from torchrl_kdhp.training.agents import build_env, config_block
from torchrl_kdhp.training.evaluate import (CompiledFrozenStep, Policy, balances_all, evaluate_policy, per_run, steps_balanced,
                                            test_states)


class FrozenTest:
    """The frozen test every finished run gets, the same for every algorithm of an experiment.

    ``eval.states`` test states drawn once (seed ``eval.seed``) from ``env``'s plant, and the same with the
    cart at rest (``J_theta``); LQR (``env.lqr_R``) tested on them as the reference. With ``eval.deploy``
    (scheme 1: learn in simulation, deploy frozen) a policy is also tested on that env, and on the nominal
    model hit by random impulses (``eval.validate_impulses``, a condition the designer can simulate): it is
    accepted only if it balances every test state in both. With ``compile=true`` a batch of runs' policies is tested
    (and checked on the baselines' criterion) through a :class:`~torchrl_kdhp.training.evaluate.CompiledFrozenStep` on
    a nominal env (LQR, a fixed controller and the rigs eagerly).
    """

    def __init__(self, cfg: DictConfig, env: PendulumEnv) -> None:
        self.cfg, self.env = cfg, env
        self.step = CompiledFrozenStep(env) if cfg.get("compile", False) and not hasattr(env, "true_plant") else None
        self.states = test_states(env, cfg.eval.states, seed=cfg.eval.seed)
        self.states_theta = test_states(env, cfg.eval.states, seed=cfg.eval.seed, zero_cart=True)
        self.lqr = LQRPolicy(env.plant, R=cfg.env.lqr_R, action_bound=env.action_bound)
        self.lqr_result = self.evaluate(self.lqr.module, ())
        deploy = cfg.eval.deploy
        estimator = config_block(cfg, "eval.deploy_estimator")  # the controller's estimator on that rig, if any
        self.deploy = None if deploy is None else build_env(cfg, [cfg.eval.seed], name=deploy, estimator=estimator)
        self.lqr_deploy = None if self.deploy is None else self.evaluate(self.lqr.module, (), self.deploy)
        self.disturbed = None
        if self.deploy is not None:
            impulses = {"impulse_rate": cfg.eval.validate_impulses.rate, "impulse_std": cfg.eval.validate_impulses.std}
            self.disturbed = build_env(cfg, [cfg.eval.seed], name=f"{ENV_PLANTS[cfg.env.name]}_real", real=impulses)

    def evaluate(self, policy: Policy, batch_shape: tuple[int, ...], on: PendulumEnv | None = None) -> dict:
        """:func:`evaluate_policy` of ``policy`` (batched over ``batch_shape`` runs) on this test's states (on ``env``,
        or ``on``); runs' policies on ``env`` through :attr:`step` where it is set."""
        cfg = self.cfg
        return evaluate_policy(
            self.env if on is None else on, policy, batch_shape=batch_shape, gamma=cfg.gamma, states=self.states,
            states_theta=self.states_theta, balance_steps=cfg.eval.balance_steps, seed=cfg.eval.seed,
            step=self._step_for(batch_shape, on),
        )  # fmt: skip

    def _step_for(self, batch_shape: tuple[int, ...], on: PendulumEnv | None = None) -> CompiledFrozenStep | None:
        """:attr:`step` for a batch of runs' policies on this test's own env (the step is the env's); else None."""
        return self.step if on is None and len(batch_shape) else None

    def steps_balanced(self, policy: Policy, batch_shape: tuple[int, ...] = ()) -> torch.Tensor:
        """The off-policy baselines' success check (:mod:`~torchrl_kdhp.training.offpolicy`): the steps each
        test state stays within the limits under ``policy`` frozen, at most ``env.max_steps``,
        ``(S, *batch_shape)``; a run meets the criterion where every state reaches ``env.max_steps``. On a rig,
        test state ``s`` meets the noise stream seeded ``eval.seed + s`` (the same for every run and every
        check)."""
        return steps_balanced(self.env, policy, per_run(self.states, batch_shape), self.cfg.env.max_steps,
                              seed=self.cfg.eval.seed, step=self._step_for(batch_shape))  # fmt: skip

    def meets_criterion(self, policy: Policy, batch_shape: tuple[int, ...] = ()) -> torch.Tensor:
        """Whether ``policy`` meets that criterion, bool ``batch_shape``: :meth:`steps_balanced` reaching
        ``env.max_steps`` from every test state (:func:`~torchrl_kdhp.training.evaluate.balances_all`: the same
        rollout, stopped once every run has lost a state)."""
        return balances_all(self.env, policy, per_run(self.states, batch_shape), self.cfg.env.max_steps,
                            seed=self.cfg.eval.seed, step=self._step_for(batch_shape))  # fmt: skip

    def measure(self, policy: Policy, batch_shape: tuple[int, ...], runs: int, learned: torch.Tensor) -> list[dict]:
        """The test's fields of :class:`~torchrl_kdhp.training.results.RunRecord` for each of ``runs`` runs.

        ``policy`` acts for ``batch_shape`` runs (``()``: one policy for all, e.g. a fixed controller);
        ``learned``, bool ``(runs,)``, says which runs learned to balance (their acceptance under scheme 1).
        """
        ev = {k: v.expand(runs) for k, v in self.evaluate(policy, batch_shape).items()}
        dep = val = None
        if self.deploy is not None:
            dep = {k: v.expand(runs) for k, v in self.evaluate(policy, batch_shape, self.deploy).items()}
            val = self.evaluate(policy, batch_shape, self.disturbed)["balanced"].expand(runs)
        lqr = self.lqr_result
        fields = []
        for j in range(runs):
            f = {
                "J": float(ev["J"][j]), "J_lqr": float(lqr["J"]), "J_theta": float(ev["J_theta"][j]),
                "J_theta_lqr": float(lqr["J_theta"]), "balanced": float(ev["balanced"][j]), "drift": float(ev["drift"][j]),
            }  # fmt: skip
            if dep is not None:
                f.update(
                    deploy_env=self.cfg.eval.deploy,
                    balanced_disturbed=float(val[j]),
                    accepted=bool(learned[j]) and f["balanced"] == 1.0 and float(val[j]) == 1.0,
                    J_deploy=float(dep["J"][j]),
                    J_lqr_deploy=float(self.lqr_deploy["J"]),
                    balanced_deploy=float(dep["balanced"][j]),
                    balanced_lqr_deploy=float(self.lqr_deploy["balanced"]),
                )
            fields.append(f)
        return fields


class FrozenTestQueue:
    """Finished runs waiting for their frozen test, tested together.

    A frozen test costs about ``eval.balance_steps`` batched steps whatever the number of runs it tests, and a
    finished run's weights, counters and dictionary no longer change: so finished runs wait, and are tested
    together once ``batch_runs`` of them wait, ``max_wait_s`` after the first began to wait, or at the end
    (:meth:`flush`). ``test(idx, state)`` tests the runs ``idx`` (a LongTensor) given the protocol's state.
    """

    def __init__(self, test: Callable[[torch.Tensor, object], None], *, batch_runs: int, max_wait_s: float) -> None:
        self.test = test
        self.batch_runs, self.max_wait_s = batch_runs, max_wait_s
        self.pending: list[torch.Tensor] = []
        self.since = 0.0  # when the first waiting run finished
        self.state = None  # the protocol's state at the latest finish

    def waiting(self) -> int:
        return sum(len(i) for i in self.pending)

    def add(self, idx: torch.Tensor, state) -> None:
        """Runs ``idx`` finished (``state``: the protocol's state); test the waiting runs if it is time."""
        if not self.pending:
            self.since = time.perf_counter()
        self.pending.append(idx)
        self.state = state
        if self.waiting() >= self.batch_runs:
            self.flush()
        else:
            self.poll()

    def poll(self) -> None:
        """Test the waiting runs if the first has waited ``max_wait_s``."""
        if self.pending and time.perf_counter() - self.since >= self.max_wait_s:
            self.flush()

    def flush(self) -> None:
        """Test every waiting run now."""
        if self.pending:
            idx = torch.cat(self.pending)
            self.pending.clear()
            self.test(idx, self.state)


class FrozenCheck:
    """The baselines' success criterion (:meth:`FrozenTest.meets_criterion`: every test state balanced for
    ``env.max_steps`` frozen steps) checked on learning runs, so that every algorithm is measured on it.

    :meth:`check` tests the given runs' current policies, batched, and records for each run the interaction
    steps at which its policy first met the criterion (``met_at``, ``-1``: not yet). The online experiment
    checks every run before it learns (step 0), then every ``every`` steps while it learns, and once more at
    its last step (its final policy, frozen from then on). Checking changes nothing in learning: the
    policies are copies, run on a rig copy of their own (:func:`~torchrl_kdhp.training.evaluate.frozen_steps`).
    ``seconds`` says what the checks cost.
    """

    def __init__(self, test: FrozenTest, *, every: int, runs: int) -> None:
        self.test, self.every = test, every
        self.met_at = torch.full((runs,), -1, dtype=torch.int64)
        self.seconds = 0.0

    def pending(self, idx: torch.Tensor) -> torch.Tensor:
        """Those of the runs ``idx`` whose policy has not met the criterion yet."""
        return idx[self.met_at[idx] < 0]

    def check(self, policy: Policy, batch_shape: tuple[int, ...], idx: torch.Tensor, steps: torch.Tensor) -> None:
        """Check ``policy`` (acting for ``batch_shape``: ``(len(idx),)``, or ``()`` for one policy of all the
        runs) on the runs ``idx``, which have learned for ``steps`` (``(len(idx),)``) interaction steps."""
        if len(idx) == 0:
            return
        start = time.perf_counter()
        met = self.test.meets_criterion(policy, batch_shape).expand(len(idx))
        self.met_at[idx[met]] = steps[met]
        self.seconds += time.perf_counter() - start

    def steps_to_success(self, run: int) -> int | None:
        """Run ``run``'s interaction steps to its first check that met the criterion, or None."""
        steps = int(self.met_at[run])
        return None if steps < 0 else steps
