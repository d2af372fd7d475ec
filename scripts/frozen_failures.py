"""Why a successful run's frozen policy loses test states: how it fails, and the stability of its linearized loop.

    python scripts/frozen_failures.py RUN_DIR [--passing 20] [--out FILE.json]

For every successful run of ``RUN_DIR`` (made with ``checkpoint=true``) whose record's ``balanced`` is below 1,
it reruns the frozen test from the experiment's test states for ``eval.balance_steps`` steps, on the run's env
(a rig: its replica, the same noise streams) and on the nominal plant, and reports for each state that leaves
the limits which limit it crosses first (``cart``: the position, ``pole``: an angle) and when. For those runs
and the first ``--passing`` successful runs that keep every state, it reports the spectral radius of the
actor's closed loop linearized at the origin on the nominal model (``A + B du/dx``): a radius above 1 is a slow
divergence that a discounted cost (gamma = 0.95 forgives a radius up to 1 / sqrt(gamma)) does not rule out.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from torchrl_kdhp.envs import ENV_PLANTS
from torchrl_kdhp.experiment import load_agent, run_config
from torchrl_kdhp.training import build_env
from torchrl_kdhp.training.evaluate import rollout_cost, test_states


def failures(env, policy, states: torch.Tensor, cfg) -> list[dict]:
    """The states ``policy`` does not keep within ``env``'s limits: ``{state, limit, step}`` each."""
    with torch.no_grad():
        r = rollout_cost(env, policy, states, gamma=float(cfg.gamma), steps=int(cfg.eval.balance_steps),
                         seed=int(cfg.eval.seed), return_states=True)  # fmt: skip
    plant, out = env.plant, []
    for s in r["failed"].nonzero().flatten().tolist():
        traj = r["states"][s]
        cart = (traj[:, plant.position_index].abs() > env.x_limit).nonzero().flatten()
        pole = (traj[:, list(plant.angle_indices)].abs() > env.theta_limit).any(-1).nonzero().flatten()
        first = {k: int(v[0]) for k, v in (("cart", cart), ("pole", pole)) if len(v)}
        limit = min(first, key=first.get)
        out.append({"state": s, "limit": limit, "step": first[limit]})
    return out


def radius(actor, plant) -> float:
    """The spectral radius of the actor's closed loop linearized at the origin on ``plant``."""
    A, B = (J.detach() for J in plant.linearize())
    K = actor.input_jacobian(torch.zeros(plant.state_dim, dtype=A.dtype)).detach()
    return float(torch.linalg.eigvals(A + B @ K).abs().max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--passing", type=int, default=20, help="successful runs that keep every state, for comparison")
    parser.add_argument("--out", type=Path, default=None, help="a JSON file for the results")
    args = parser.parse_args()
    cfg = run_config(args.run_dir)
    records = {r["run"]: r for r in map(json.loads, (args.run_dir / "results.jsonl").read_text().splitlines())}
    ok = sorted(i for i, r in records.items() if r["success"])
    failing = [i for i in ok if records[i]["balanced"] < 1]
    passing = [i for i in ok if records[i]["balanced"] == 1][: args.passing]
    nominal_name = ENV_PLANTS[cfg.env.name]
    result = {"run_dir": str(args.run_dir), "successful": len(ok), "failing": [], "passing_radius": []}
    for i in failing:
        seed = int(cfg.seed) + i
        env, nominal = build_env(cfg, [seed]), build_env(cfg, [seed], name=nominal_name)
        actor, _ = load_agent(args.run_dir, i)
        states = test_states(env, int(cfg.eval.states), seed=int(cfg.eval.seed))
        policy = lambda x: actor.act(x).detach()  # noqa: E731
        row = {"run": i, "seed": seed, "balanced": records[i]["balanced"], "radius": radius(actor, nominal.plant),
               "on_env": failures(env, policy, states, cfg), "on_nominal": failures(nominal, policy, states, cfg)}  # fmt: skip
        result["failing"].append(row)
        lost = row["on_env"]
        how = "" if not lost else (f" ({', '.join(sorted({f['limit'] for f in lost}))}; steps "
                                   f"{min(f['step'] for f in lost)}-{max(f['step'] for f in lost)})")  # fmt: skip
        # none lost here, where the record says some: an eager rerun of a compiled test, a marginal state's last bits
        print(f"run {i} (seed {seed}): radius {row['radius']:.5f}; loses {len(lost)} states on {cfg.env.name}{how} "
              f"(the record: {round((1 - row['balanced']) * len(states))}), {len(row['on_nominal'])} on {nominal_name}",
              flush=True)  # fmt: skip
    for i in passing:
        actor, _ = load_agent(args.run_dir, i)
        result["passing_radius"].append(radius(actor, build_env(cfg, [int(cfg.seed) + i], name=nominal_name).plant))
    radii = sorted(round(r, 5) for r in result["passing_radius"])
    print(f"{len(failing)} of {len(ok)} successful runs lose test states; radius of {len(passing)} that keep every one: {radii}")
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
