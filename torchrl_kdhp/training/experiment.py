"""One experiment: the protocol over ``cfg.runs`` runs, each run's record written as it ends, then the summary."""
from __future__ import annotations

import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.checkpoint import Checkpoint
from torchrl.record.loggers.csv import CSVLogger
from tqdm.auto import tqdm

from torchrl_kdhp.control import LQRPolicy, costate_accuracy
from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.envs import ENV_PLANTS
from torchrl_kdhp.training.agents import build_agent, build_env
from torchrl_kdhp.training.config import BASELINE_ALGOS, validate
from torchrl_kdhp.training.evaluate import evaluate_policy, test_states
from torchrl_kdhp.training.protocol import ProtocolState, run_protocol
from torchrl_kdhp.training.results import ResultsFile, summarize, summary_markdown


def run_experiment(cfg: DictConfig, out_dir: str | Path) -> dict:
    """Run (or resume) the experiment of ``cfg`` in ``out_dir`` and return its summary.

    Writes ``results.jsonl`` (one record per run, appended when the run ends, so an interrupted experiment
    keeps every finished run), ``summary.md``, TorchRL CSV logs under ``csv/`` and a TorchRL checkpoint of the
    final actor and critic of every run under ``checkpoints/``. With ``cfg.resume`` the runs already in
    ``results.jsonl`` are skipped; without it the file starts afresh.
    """
    validate(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = ResultsFile(out_dir / "results.jsonl")
    if not cfg.resume and results.path.exists():
        results.path.unlink()
    done = results.done_runs()
    todo = [i for i in range(cfg.runs) if i not in done]
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    if todo and cfg.algo.name in BASELINE_ALGOS:
        from torchrl_kdhp.baselines import run_baselines  # here: baselines import training (evaluate, results)

        run_baselines(cfg, out_dir, results, todo)
    elif todo:
        _run(cfg, out_dir, results, todo)
    records = sorted((r for r in results.read() if r["run"] < cfg.runs), key=lambda r: r["run"])
    summary = summarize(records)
    settings = {"algo": cfg.algo.name, "env": cfg.env.name, "runs": cfg.runs, "seed": cfg.seed}
    if cfg.algo.name.startswith("kdhp"):
        settings["kernel"] = OmegaConf.to_container(cfg.kernel)
    if cfg.algo.name in BASELINE_ALGOS:
        settings["step_budget"] = cfg.algo.step_budget
    text = summary_markdown(summary, title=f"{cfg.algo.name} on {cfg.env.name}", settings=settings)
    (out_dir / "summary.md").write_text(text)
    print(text)
    return summary


def _run(cfg: DictConfig, out_dir: Path, results: ResultsFile, todo: list[int]) -> None:
    seeds = [cfg.seed + i for i in todo]
    env = build_env(cfg, seeds)
    agent = build_agent(cfg, env, seeds)
    states = test_states(env, cfg.eval.states, seed=cfg.eval.seed)
    states_theta = test_states(env, cfg.eval.states, seed=cfg.eval.seed, zero_cart=True)
    evaluate = lambda policy, batch_shape, on=env: evaluate_policy(
        on, policy, batch_shape=batch_shape, gamma=cfg.gamma, states=states,
        states_theta=states_theta, balance_steps=cfg.eval.balance_steps, seed=cfg.eval.seed,
    )  # fmt: skip
    lqr = LQRPolicy(env.plant, R=cfg.env.lqr_R, action_bound=env.action_bound)
    lqr_eval = evaluate(lqr.module, ())
    # scheme 1 (learn in simulation, deploy frozen): the same frozen test on another env, e.g. the rig
    deploy = None if cfg.eval.deploy is None else build_env(cfg, [cfg.eval.seed], name=cfg.eval.deploy)
    lqr_deploy = None if deploy is None else evaluate(lqr.module, (), deploy)
    # ... accepted only if it also balances every test state in a disturbed simulation: the nominal model
    # (no mismatch, ideal sensors) hit by random impulses, a condition the designer can simulate
    disturbed = None
    if deploy is not None:
        impulses = {"impulse_rate": cfg.eval.validate_impulses.rate, "impulse_std": cfg.eval.validate_impulses.std}
        disturbed = build_env(cfg, [cfg.eval.seed], name=f"{ENV_PLANTS[cfg.env.name]}_real", real=impulses)
    # the learned costate against the exact one of each run's linearized closed loop, on the test states
    # (a slope needs two of them: with eval.states=1 the records hold None)
    costate = None if agent.critic is None or len(states) < 2 else lambda: costate_accuracy(
        agent.critic, agent.actor, env.plant, states, gamma=cfg.gamma, batch_shape=(len(seeds),),
    )  # fmt: skip
    logger = CSVLogger(exp_name="csv", log_dir=str(out_dir))
    bar = tqdm(total=len(todo), desc=f"{cfg.algo.name} {cfg.env.name}", unit="run", disable=not cfg.progress)

    pending: list[torch.Tensor] = []  # finished runs not evaluated yet, when the first of them finished, the state
    first_pending, protocol_state = [0.0], []

    def on_finished(idx: torch.Tensor, state: ProtocolState) -> None:
        # a frozen test costs ~2,300 steps whatever the number of runs it tests: finished runs wait (their
        # weights, counters and dictionaries no longer change) and are tested together, at most
        # eval.batch_runs of them or eval.max_wait_s after the first, and at the end
        if not pending:
            first_pending[0] = time.perf_counter()
        pending.append(idx)
        protocol_state[:] = [state]
        waiting = sum(len(i) for i in pending)
        if waiting >= cfg.eval.batch_runs or time.perf_counter() - first_pending[0] >= cfg.eval.max_wait_s:
            flush(state)

    def flush(state: ProtocolState) -> None:
        if pending:
            idx = torch.cat(pending)
            pending.clear()
            evaluate_finished(idx, state)

    def evaluate_finished(idx: torch.Tensor, state: ProtocolState) -> None:
        if agent.learner is None:  # a fixed controller: every run's frozen policy is the same
            frozen, shape = agent.actor, ()
        else:
            frozen, shape = agent.actor.select_runs(idx), (len(idx),)
        ev = {k: v.expand(len(idx)) for k, v in evaluate(frozen, shape).items()}
        dep = None if deploy is None else {k: v.expand(len(idx)) for k, v in evaluate(frozen, shape, deploy).items()}
        val = None if disturbed is None else evaluate(frozen, shape, disturbed)["balanced"].expand(len(idx))
        sizes = agent.critic.size[idx] if isinstance(agent.critic, KernelCritic) else None
        acc = None if costate is None else costate()
        nonfinite = {name: ~_finite_runs(m, len(seeds)) for name, m in (("actor", agent.actor), ("critic", agent.critic))
                     if m is not None and agent.learner is not None}
        records = []
        for j, i in enumerate(idx.tolist()):
            records.append({
                "run": todo[i],
                "seed": seeds[i],
                "success": bool(state.success[i]),
                "trials": int(state.trials[i]),
                "steps": int(state.steps[i]),
                "J": float(ev["J"][j]),
                "J_lqr": float(lqr_eval["J"]),
                "J_theta": float(ev["J_theta"][j]),
                "J_theta_lqr": float(lqr_eval["J_theta"]),
                "balanced": float(ev["balanced"][j]),
                "drift": float(ev["drift"][j]),
                "dict_size": None if sizes is None else int(sizes[j]),
                "wall_s": float(state.wall_s[i]),
                "trial_lengths": state.trial_lengths[i],
                "costate_slope": None if acc is None else _finite_or_none(acc["slope"][i]),
                "costate_corr": None if acc is None else _finite_or_none(acc["corr"][i]),
                # a learner whose weights became inf or NaN: which, and when (the run stopped there)
                "nonfinite": [name for name, bad in nonfinite.items() if bool(bad[i])],
                "diverged": state.divergence(i),
            })  # fmt: skip
            if dep is not None:
                records[-1].update(
                    deploy_env=cfg.eval.deploy,
                    balanced_disturbed=float(val[j]),
                    accepted=bool(state.success[i]) and float(ev["balanced"][j]) == 1.0 and float(val[j]) == 1.0,
                    J_deploy=float(dep["J"][j]),
                    J_lqr_deploy=float(lqr_deploy["J"]),
                    balanced_deploy=float(dep["balanced"][j]),
                    balanced_lqr_deploy=float(lqr_deploy["balanced"]),
                )
        results.append(records)
        bar.update(len(idx))

    def on_step(t: int, metrics: dict, state: ProtocolState) -> None:
        if pending and time.perf_counter() - first_pending[0] >= cfg.eval.max_wait_s:
            flush(state)
        if t % cfg.log_every == 0:
            row = {k: float(v) for k, v in metrics.items()}
            row.update(runs_finished=float(state.finished.sum()), trials_mean=float(state.trials.double().mean()))
            if costate is not None:  # means over the learning runs whose closed loop has a costate
                acc, learning = costate(), ~state.finished
                row["costate_available"] = float(acc["available"][learning].double().mean())
                for key in ("slope", "corr"):
                    values = acc[key][learning & acc["available"]].mean(0)  # (n,); NaN where no run has one
                    row.update({f"costate_{key}_{j}": float(v) for j, v in enumerate(values)})
            logger.log_metrics(row, step=t)
            bar.set_postfix(step=t, trials=f"{row['trials_mean']:.1f}")

    try:
        run_protocol(
            env, agent.policy, agent.learner, max_trials=cfg.max_trials,
            max_total_steps=cfg.max_total_steps, on_finished=on_finished, on_step=on_step,
        )  # fmt: skip
    finally:  # also when the protocol stopped early: the runs that finished keep their records
        if protocol_state:
            flush(protocol_state[0])
        bar.close()
        if cfg.checkpoint:
            components = {"actor": agent.actor, "runs": todo, "seeds": seeds}
            if agent.critic is not None:
                components["critic"] = agent.critic
            Checkpoint(**components).save(out_dir / "checkpoints" / f"runs_{todo[0]}-{todo[-1]}")


def _finite_or_none(values: torch.Tensor) -> list[float] | None:
    """A run's per-component values as a list, or None where the costate is not available (NaN)."""
    return values.tolist() if bool(torch.isfinite(values).all()) else None


def _finite_runs(module: torch.nn.Module, runs: int) -> torch.Tensor:
    """Whether each of ``runs`` runs' parameters and own buffers (leading dim ``runs``) are all finite: ``(runs,)``."""
    ok = torch.ones(runs, dtype=torch.bool)
    for t in [*module.parameters(), *module.buffers(recurse=False)]:
        if t.is_floating_point() and t.ndim >= 1 and t.shape[0] == runs:
            ok &= torch.isfinite(t.detach().reshape(runs, -1)).all(-1).cpu()
    return ok
