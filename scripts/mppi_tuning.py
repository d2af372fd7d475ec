"""MPPI's settings chosen on tuning states: a small grid of planners on the nominal plant and its rig.

    python scripts/mppi_tuning.py [--seed 7] [--steps 300] [--out docs/results/mppi_tuning.json]

Each setting of :class:`~torchrl_kdhp.control.MPPIController` (conf/algo/mppi.yaml's other keys) runs frozen
from 20 tuning start states (``test_states`` with ``--seed``, not the tables' ``eval.seed``) for ``--steps``
steps (``gamma^300 = 2e-7``: J is complete), on ``cartpole`` and on ``cartpole_real`` (the rig's noise stream
of state ``s`` seeded ``--seed + s``), all start states in one batch; it reports J over the states that stayed
within the limits, the failures, J with LQR on the same states, and the planner's wall time per call (one call
plans for the 20 states). The row chosen for conf/algo/mppi.yaml: the cheapest planner whose J is within 1% of
the lowest on both plants.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import torch

from torchrl_kdhp import make_env
from torchrl_kdhp.control import LQRPolicy, MPPIController
from torchrl_kdhp.training.evaluate import rollout_cost, test_states

GAMMA, R = 0.95, 1e-6  # conf/config.yaml's gamma, env.lqr_R
GRID = [  # (horizon, candidates, top_k, terminal_value)
    (5, 64, 16, "lqr"), (10, 64, 16, "lqr"), (20, 64, 16, "lqr"), (10, 128, 16, "lqr"), (20, 64, 16, "none"),
    (50, 64, 16, "none"),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=7, help="the tuning start states' seed (not eval.seed)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--out", type=Path, default=Path("docs/results/mppi_tuning.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    for env_name in ("cartpole", "cartpole_real"):
        env = make_env(env_name, batch_size=[20])
        x0 = test_states(env, 20, seed=args.seed)
        lqr = rollout_cost(env, LQRPolicy(env.plant, R=R, action_bound=env.action_bound).module, x0, gamma=GAMMA,
                           steps=args.steps, seed=args.seed)  # fmt: skip
        for horizon, candidates, top_k, terminal in GRID:
            ctrl = MPPIController(env.plant, action_bound=env.action_bound, gamma=GAMMA, horizon=horizon,
                                  candidates=candidates, top_k=top_k, terminal_value=terminal, R=R, seed=args.seed)  # fmt: skip
            out = rollout_cost(env, ctrl, x0, gamma=GAMMA, steps=args.steps, seed=args.seed)
            ok = ~out["failed"]
            row = {
                "env": env_name, "horizon": horizon, "candidates": candidates, "top_k": top_k, "terminal_value": terminal,
                "failed": int(out["failed"].sum()), "J": float(out["J"][ok].mean()) if bool(ok.any()) else None,
                "J_lqr": float(lqr["J"][ok].mean()) if bool(ok.any()) else None,
                "ms_per_call": 1e3 * ctrl.seconds / ctrl.calls,
            }  # fmt: skip
            rows.append(row)
            print(json.dumps(row), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    args.out.write_text(json.dumps({"seed": args.seed, "steps": args.steps, "load": load, "rows": rows}, indent=1) + "\n")
    print("| env | horizon | candidates | top_k | terminal value | failed of 20 | J / J_lqr | ms per call (20 states) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        ratio = "-" if r["J"] is None else f"{r['J'] / r['J_lqr']:.4f}"
        print(f"| {r['env']} | {r['horizon']} | {r['candidates']} | {r['top_k']} | {r['terminal_value']} | {r['failed']} "
              f"| {ratio} | {r['ms_per_call']:.1f} |")
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
