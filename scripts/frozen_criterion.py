"""The baselines' success criterion applied to KDHP's and DHP's final policies (from their checkpoints) and LQR.

    python scripts/frozen_criterion.py outputs/baselines/single/kdhp [more run directories ...]

A KDHP or DHP run succeeds by the paper's protocol (one 10,000-step training trial, learning on, from a
random state); a baseline run by its frozen deterministic policy keeping all ``eval.states`` test states
within the limits for ``env.max_steps`` steps (docs/results/baselines.md). This script loads each run's
final actor (the one at its success: a finished run stops learning) from the run directory's TorchRL
checkpoints and runs that same check, :func:`~torchrl_kdhp.training.evaluate.steps_balanced`, from the
same test states, every run of the batch at once. On an emulated rig every run meets the noise of a
baseline's check: test state ``s`` with the stream seeded ``eval.seed + s`` (before 4b8fcef the batched
check seeded its (state ``s``, run ``k``) element ``eval.seed + s R + k``). It writes ``frozen_criterion.jsonl``
into the run directory (``run``, ``seed``, ``steps_balanced`` per test state, ``meets``); the report
(``scripts/baselines_report.py``) shows how many successful runs meet the baselines' criterion, for which
the protocol's step count is then an upper bound of the steps to that criterion.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from torchrl_kdhp.algorithms import OnlineAlgorithm, build_agent, get_algorithm
from torchrl_kdhp.experiment import run_config
from torchrl_kdhp.training import build_env
from torchrl_kdhp.training.checkpoints import checkpoint_groups, load_checkpoint
from torchrl_kdhp.training.evaluate import steps_balanced, test_states


def check(run_dir: Path) -> list[dict]:
    ckpts = run_dir / "checkpoints"
    try:
        cfg = run_config(run_dir)
    except FileNotFoundError as err:
        raise SystemExit(str(err)) from None
    algorithm = get_algorithm(cfg)
    if not isinstance(algorithm, OnlineAlgorithm):
        raise SystemExit(f"{run_dir}: algo {cfg.algo.name!r}; this check is for the online protocol's algorithms "
                         "(the off-policy baselines check themselves)")
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    T = int(cfg.env.max_steps)
    if not algorithm.learns:  # a fixed controller: nothing to load
        env = build_env(cfg, [cfg.seed])
        policy = build_agent(cfg, env, [cfg.seed]).actor
        held = steps_balanced(env, policy, test_states(env, cfg.eval.states, seed=cfg.eval.seed), T, seed=cfg.eval.seed)
        return [{"run": 0, "seed": int(cfg.seed), "steps_balanced": held.tolist(), "meets": bool((held >= T).all())}]
    if not ckpts.is_dir():
        raise SystemExit(f"{run_dir}: no checkpoints/ (run kdhp-train with checkpoint=true)")
    out = []
    for ckpt, runs, seeds, newest in checkpoint_groups(ckpts):  # each run from its newest checkpoint, once
        if not newest:
            continue
        env = build_env(cfg, seeds)
        agent = build_agent(cfg, env, seeds)
        load_checkpoint(ckpt, actor=agent.actor)
        states = test_states(env, cfg.eval.states, seed=cfg.eval.seed)  # (S, n): the baselines' check states
        x0 = states.unsqueeze(1).expand(states.shape[0], len(runs), states.shape[-1])
        with torch.no_grad():
            held = steps_balanced(env, agent.actor, x0, T, seed=cfg.eval.seed)  # (S, R)
        for k in newest:
            run, seed, column = runs[k], seeds[k], held[:, k].tolist()
            out.append({"run": int(run), "seed": int(seed), "steps_balanced": column,
                        "meets": all(s >= T for s in column)})  # fmt: skip
    return sorted(out, key=lambda r: r["run"])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", type=Path)
    args = parser.parse_args(argv)
    for run_dir in args.run_dirs:
        records = check(run_dir)
        (run_dir / "frozen_criterion.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
        print(f"{run_dir}: {sum(r['meets'] for r in records)} of {len(records)} final policies meet the baselines' criterion")


if __name__ == "__main__":
    main()
