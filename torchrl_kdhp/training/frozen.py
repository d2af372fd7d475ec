"""An experiment's frozen-policy test (its test states, LQR's reference, scheme 1's deploy and disturbed envs)
and the queue that tests finished runs together."""
from __future__ import annotations

import time
from collections.abc import Callable

import torch
from omegaconf import DictConfig

from torchrl_kdhp.control import LQRPolicy
from torchrl_kdhp.envs import ENV_PLANTS, PendulumEnv
from torchrl_kdhp.training.agents import build_env
from torchrl_kdhp.training.evaluate import Policy, evaluate_policy, test_states


class FrozenTest:
    """The frozen test every finished run gets, the same for every algorithm of an experiment.

    ``eval.states`` test states drawn once (seed ``eval.seed``) from ``env``'s plant, and the same with the
    cart at rest (``J_theta``); LQR (``env.lqr_R``) tested on them as the reference. With ``eval.deploy``
    (scheme 1: learn in simulation, deploy frozen) a policy is also tested on that env, and on the nominal
    model hit by random impulses (``eval.validate_impulses``, a condition the designer can simulate): it is
    accepted only if it balances every test state in both.
    """

    def __init__(self, cfg: DictConfig, env: PendulumEnv) -> None:
        self.cfg, self.env = cfg, env
        self.states = test_states(env, cfg.eval.states, seed=cfg.eval.seed)
        self.states_theta = test_states(env, cfg.eval.states, seed=cfg.eval.seed, zero_cart=True)
        self.lqr = LQRPolicy(env.plant, R=cfg.env.lqr_R, action_bound=env.action_bound)
        self.lqr_result = self.evaluate(self.lqr.module, ())
        deploy = cfg.eval.deploy
        self.deploy = None if deploy is None else build_env(cfg, [cfg.eval.seed], name=deploy)
        self.lqr_deploy = None if self.deploy is None else self.evaluate(self.lqr.module, (), self.deploy)
        self.disturbed = None
        if self.deploy is not None:
            impulses = {"impulse_rate": cfg.eval.validate_impulses.rate, "impulse_std": cfg.eval.validate_impulses.std}
            self.disturbed = build_env(cfg, [cfg.eval.seed], name=f"{ENV_PLANTS[cfg.env.name]}_real", real=impulses)

    def evaluate(self, policy: Policy, batch_shape: tuple[int, ...], on: PendulumEnv | None = None) -> dict:
        """:func:`evaluate_policy` of ``policy`` (batched over ``batch_shape`` runs) on this test's states."""
        cfg = self.cfg
        return evaluate_policy(
            self.env if on is None else on, policy, batch_shape=batch_shape, gamma=cfg.gamma, states=self.states,
            states_theta=self.states_theta, balance_steps=cfg.eval.balance_steps, seed=cfg.eval.seed,
        )  # fmt: skip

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
