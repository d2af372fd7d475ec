"""What limits a KDHP policy's J: its actor, or the costate the actor descends? Greedy policies on learned and exact costates.

    python scripts/greedy_costate.py RUN_DIR [RUN_DIR ...] [--runs 10] [--out docs/results/greedy_costate.json]

DHP's actor descends ``dJ/du = dc/du + gamma lambda(x')^T G`` (eq. (19)), so the policy it converges to is the
greedy one of its critic: at each state the action in ``[-b, b]`` where that derivative is zero (a minimum
along ``u``; the bound where it has none). For each run of each run directory (made with ``checkpoint=true``)
this script rolls out, from the run's frozen-test states for the discounted horizon, the run's actor and the
greedy policies of four costates:

- ``learned``: the run's final critic ``lambda``;
- ``rescaled``: that critic with each component's least-squares line on the exact costate of the actor's
  linearized closed loop undone, ``(lambda_j - a_j) / s_j`` (the shrink the records' ``costate_slope`` measures);
- ``exact``: ``2 P x`` of the actor's own linearized closed loop (``torchrl_kdhp.control.closed_loop_costate``;
  its greedy policy is one policy-improvement step on the linearization);
- ``lqr``: ``2 P x`` of LQR's closed loop (R = ``env.lqr_R``, the records' J_lqr controller).

It prints and writes, per run and as medians, each policy's J over J_opt (``scripts/reproduce_paper.py``'s
cache, ``--j-opt``) and the fraction of test states it keeps within the limits over the horizon. If the greedy
policy of ``learned`` is as good as the actor, the actor has converged to what its critic asks; if ``rescaled``
or ``exact`` is much better, the costate's shape is what limits J.
"""
from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import torch

from torchrl_kdhp.control import LQRPolicy, closed_loop_costate
from torchrl_kdhp.experiment import load_agent, run_config
from torchrl_kdhp.training import build_env
from torchrl_kdhp.training.evaluate import horizon_for, rollout_cost, test_states
from torchrl_kdhp.training.results import j_opt_path

KINDS = ("learned", "rescaled", "exact", "lqr")


def greedy(plant, costate, bound: float, gamma: float, *, iters: int = 30):
    """The policy whose action zeroes ``dc/du + gamma costate(x')^T G`` in ``[-bound, bound]`` (bisection; the bound
    where the derivative keeps one sign there), for a single-input plant; ``x (S, n) -> u (S, 1)``."""

    def dJdu(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        with torch.enable_grad():  # the rollout runs under no_grad; the model's Jacobians need autograd
            u = u.detach().requires_grad_(True)
            dc = torch.autograd.grad(plant.cost(x, u).sum(), u)[0]
            _, G = plant.jacobians(x, u.detach())
        lam = costate(plant(x, u.detach()))
        return (dc + gamma * (lam.unsqueeze(-2) @ G.detach()).squeeze(-2)).squeeze(-1).detach()

    def policy(x: torch.Tensor) -> torch.Tensor:
        lo = torch.full(x.shape[:-1], -bound, dtype=x.dtype)
        hi = torch.full_like(lo, bound)
        g_lo, g_hi = dJdu(x, lo[..., None]), dJdu(x, hi[..., None])
        for _ in range(iters):
            mid = 0.5 * (lo + hi)
            up = dJdu(x, mid[..., None]) > 0  # J increasing at mid: the minimum is below it
            hi, lo = torch.where(up, mid, hi), torch.where(up, lo, mid)
        u = 0.5 * (lo + hi)
        u = torch.where(g_lo >= 0, torch.full_like(u, -bound), u)  # J increases from -b on: the lower bound
        u = torch.where((g_hi <= 0) & (g_lo < 0), torch.full_like(u, bound), u)  # decreases up to +b: the upper
        return u[..., None]

    return policy


def linear_fit(learned: torch.Tensor, exact: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per component ``j``, the least-squares ``learned_j ~ a_j + s_j exact_j`` over the rows: ``(a, s)``, each ``(n,)``."""
    e, l = exact - exact.mean(0), learned - learned.mean(0)
    s = (e * l).sum(0) / (e * e).sum(0)
    return learned.mean(0) - s * exact.mean(0), s


def measure(run_dir: Path, run: int, j_opt_dir: Path) -> dict:
    cfg = run_config(run_dir)
    seed = int(cfg.seed) + run
    env = build_env(cfg, [seed])
    plant, gamma, bound = env.plant, float(cfg.gamma), float(env.action_bound)
    if plant.action_dim != 1:
        raise ValueError(f"the greedy policies need a single-input plant, {cfg.env.name} has {plant.action_dim}")
    actor, critic = load_agent(run_dir, run)
    states = test_states(env, int(cfg.eval.states), seed=int(cfg.eval.seed))
    T = horizon_for(gamma)
    n = plant.state_dim
    K = actor.input_jacobian(torch.zeros(n, dtype=states.dtype)).detach()
    P, ok = closed_loop_costate(plant, K, gamma)
    lqr = LQRPolicy(plant, R=float(cfg.env.lqr_R), gamma=gamma, action_bound=bound)
    P_lqr, _ = closed_loop_costate(plant, -lqr.K.detach().to(states.dtype), gamma)
    with torch.no_grad():
        a, s = linear_fit(critic(states), 2 * states @ P)
    costates = {
        "learned": lambda x: critic(x).detach(),
        "rescaled": lambda x: (critic(x).detach() - a) / s,
        "exact": lambda x: 2 * x @ P,
        "lqr": lambda x: 2 * x @ P_lqr,
    }
    J_opt = json.loads(j_opt_path(cfg, j_opt_dir).read_text())["J_opt"]
    policies = {"actor": lambda x: actor.act(x).detach()} | {k: greedy(plant, c, bound, gamma) for k, c in costates.items()}
    out = {"run_dir": str(run_dir), "run": run, "seed": seed, "slope": s.tolist(), "exact_available": bool(ok)}
    for name, policy in policies.items():
        with torch.no_grad():
            r = rollout_cost(env, policy, states, gamma=gamma, steps=T)
        out[name] = {"J_over_J_opt": float(r["J"].mean()) / J_opt, "kept": float((~r["failed"]).double().mean())}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dirs", nargs="+", type=Path)
    parser.add_argument("--runs", type=int, default=10, help="the first N runs of each directory")
    parser.add_argument("--j-opt", type=Path, default=Path("docs/results/paper_runs/j_opt"))
    parser.add_argument("--out", type=Path, default=None, help="a JSON file for the per-run results and medians")
    parser.add_argument("--table", type=Path, default=None, help="a markdown table of the same")
    args = parser.parse_args()
    torch.set_default_dtype(torch.float64)
    rows = []
    for run_dir in args.run_dirs:
        for run in range(min(args.runs, int(run_config(run_dir).runs))):
            row = measure(run_dir, run, args.j_opt)
            rows.append(row)
            cells = "  ".join(f"{k} {row[k]['J_over_J_opt']:.4f} ({row[k]['kept']:.2f})" for k in ("actor", *KINDS))
            print(f"{run_dir} run {run}: J / J_opt (kept)  {cells}", flush=True)
    median = {k: statistics.median(r[k]["J_over_J_opt"] for r in rows) for k in ("actor", *KINDS)}
    print("median J / J_opt: " + "  ".join(f"{k} {v:.4f}" for k, v in median.items()))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"runs": rows, "median_J_over_J_opt": median}, indent=1) + "\n")
        print(f"wrote {args.out}")
    if args.table is not None:
        args.table.parent.mkdir(parents=True, exist_ok=True)
        args.table.write_text(markdown(rows, median))
        print(f"wrote {args.table}")


def markdown(rows: list[dict], median: dict) -> str:
    """A table of each run's J / J_opt (and the fraction of test states kept) per policy, and the medians."""
    names = ("actor", *KINDS)
    head = "| run (seed) | " + " | ".join(f"{n}: J / J_opt (kept)" for n in names) + " |"
    lines = [head, "| --- |" + " --- |" * len(names)]
    fmt = lambda v: f"{v:.4f}" if v < 1e3 else f"{v:.2g}"  # noqa: E731 (a diverged rollout's J is astronomical)
    for r in rows:
        lines.append(f"| {r['run']} ({r['seed']}) | " + " | ".join(f"{fmt(r[n]['J_over_J_opt'])} ({r[n]['kept']:.2f})" for n in names) + " |")
    kept = {n: sum(r[n]["kept"] == 1.0 for r in rows) for n in names}
    lines.append("| median (runs keeping every test state) | " + " | ".join(f"{fmt(median[n])} ({kept[n]} of {len(rows)})" for n in names) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
