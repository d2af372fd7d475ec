"""Export a run's final policy as a ``torch.export`` program that runs without torchrl_kdhp.

    python scripts/export_policy.py outputs/kdhp_cartpole/defaults --run 3 --out policy.pt2

Then, in any process with torch alone (states ``(N, n)`` in the plant's units and dtype, float64 by default)::

    policy = torch.export.load("policy.pt2").module()
    u = policy(x)

The run's actor (KDHP, DHP) or fixed controller (LQR) is rebuilt from its run directory
(:func:`torchrl_kdhp.load_agent`) and saved by :func:`torchrl_kdhp.export_policy`.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torchrl_kdhp import export_policy, load_agent
from torchrl_kdhp.envs import ENV_PLANTS
from torchrl_kdhp.experiment import run_config
from torchrl_kdhp.plants import make_plant


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--run", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="default <run_dir>/policy_run<run>.pt2")
    args = parser.parse_args(argv)
    cfg = run_config(args.run_dir)
    actor, _ = load_agent(args.run_dir, args.run)
    if not isinstance(actor, torch.nn.Module) or hasattr(actor, "in_keys"):
        raise ValueError(f"{args.run_dir}: algo={cfg.algo.name}'s policy is a TensorDict module; export_policy takes an "
                         "actor or a fixed controller mapping states to actions")  # fmt: skip
    state_dim = make_plant(ENV_PLANTS[cfg.env.name]).state_dim
    dtype = getattr(torch, cfg.dtype)
    out = export_policy(actor, args.out or args.run_dir / f"policy_run{args.run}.pt2", state_dim=state_dim, dtype=dtype)
    print(f"{out}: run {args.run}'s policy (algo={cfg.algo.name}, env={cfg.env.name}), states (N, {state_dim}) {cfg.dtype} in")
    return out


if __name__ == "__main__":
    main()
