"""A numerical soak of KDHP: one run learning online for a long time, its critic checked as it goes.

The run is ``kdhp-train``'s (the same config, algorithm and learner), but it never stops: a trial that fails or
succeeds is reset and learning goes on, for ``--steps`` control periods. Every ``--check-every`` steps the
critic's RLS matrix ``P`` (its filled block) must be symmetric to rounding and positive definite (a Cholesky
factor exists), and every learned tensor (the actor's parameters, the critic's ``alpha``, ``P`` and ``K^-1``)
finite. One JSON line per check goes to ``--out`` as it is made (an interrupted soak keeps its checks); the
last line is the summary. Exit status 1 when a check fails.

    python scripts/soak.py --steps 1000000 --compile --out outputs/soak.jsonl
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_module

from torchrl_kdhp.algorithms import build_agent
from torchrl_kdhp.critics import KernelCritic
from torchrl_kdhp.training.agents import build_env


def check_critic(critic: KernelCritic, actor: torch.nn.Module) -> dict:
    """The soak's checks of one run's learner (the critic with ``batch_shape (1,)``): a dict of measures and
    ``ok``."""
    w = max(int(critic.size.max()), 1)
    reps = critic.reps
    P = critic.P[0, : w * reps, : w * reps]
    scale = float(P.abs().max())
    asym = float((P - P.mT).abs().max()) / max(scale, torch.finfo(P.dtype).tiny)
    chol = torch.linalg.cholesky_ex(P)
    min_eig = float(torch.linalg.eigvalsh(0.5 * (P + P.mT)).min())
    tensors = [*actor.parameters(), critic.alpha, critic.P, critic.Kinv]
    finite = all(bool(torch.isfinite(t).all()) for t in tensors)
    ok = finite and int(chol.info) == 0 and asym <= 1e-12 and min_eig > 0
    return {"ok": ok, "finite": finite, "cholesky": int(chol.info) == 0, "asymmetry": asym, "min_eig": min_eig,
            "max_P": scale, "dict_size": int(critic.size[0]), "max_alpha": float(critic.alpha.abs().max())}  # fmt: skip


def soak(steps: int, *, check_every: int = 10_000, seed: int = 0, compile: bool = False, overrides: tuple[str, ...] = (),
         out: Path | None = None) -> dict:  # fmt: skip
    """Run the soak; returns the summary (``ok``: every check passed)."""
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", overrides=["runs=1", f"seed={seed}", f"compile={str(compile).lower()}",
                                                       "dtype=float64", *overrides])  # fmt: skip
    torch.manual_seed(seed)
    env = build_env(cfg, [seed])
    agent = build_agent(cfg, env, [seed])
    if not isinstance(agent.critic, KernelCritic):
        raise ValueError(f"the soak checks a kernel critic's P; algo={cfg.algo.name} has {type(agent.critic).__name__}")
    rows, trials, start = [], 0, time.perf_counter()
    sink = None if out is None else out.open("a")
    td = env.reset()
    try:
        for t in range(1, steps + 1):
            with torch.no_grad():
                td = agent.policy(td)
            td, td_next = env.step_and_maybe_reset(td)
            agent.learner.learn(td)
            trials += int(td["next", "done"].sum())
            td = td_next
            if t % check_every == 0 or t == steps:
                row = {"step": t, "trials": trials, "wall_s": round(time.perf_counter() - start, 1),
                       **check_critic(agent.critic, agent.actor)}  # fmt: skip
                rows.append(row)
                if sink is not None:
                    sink.write(json.dumps(row) + "\n")
                    sink.flush()
                if not row["ok"]:
                    break
        summary = {"summary": True, "steps": rows[-1]["step"], "checks": len(rows), "ok": all(r["ok"] for r in rows),
                   "max_asymmetry": max(r["asymmetry"] for r in rows), "min_eig": min(r["min_eig"] for r in rows),
                   "max_P": max(r["max_P"] for r in rows), "max_alpha": max(r["max_alpha"] for r in rows),
                   "trials": trials, "dict_size": rows[-1]["dict_size"], "wall_s": rows[-1]["wall_s"],
                   "config": {"algo": cfg.algo.name, "env": cfg.env.name, "seed": seed, "compile": compile,
                              "overrides": list(overrides)}}  # fmt: skip
        if sink is not None:
            sink.write(json.dumps(summary) + "\n")
        return summary
    finally:
        if sink is not None:
            sink.close()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--check-every", type=int, default=10_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--compile", action="store_true")
    p.add_argument("--out", type=Path, default=Path("outputs/soak.jsonl"))
    p.add_argument("overrides", nargs="*", help="kdhp-train overrides (env=..., algo.critic....)")
    args = p.parse_args(argv)
    for name in ("steps", "check_every"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    summary = soak(args.steps, check_every=args.check_every, seed=args.seed, compile=args.compile,
                   overrides=tuple(args.overrides), out=args.out)  # fmt: skip
    print(json.dumps(summary))
    if not summary["ok"]:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
