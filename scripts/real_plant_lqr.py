"""Nominal LQR on the nominal env and on the emulated rig: J, largest |theta| and |x| (docs/real_plant.md).

    python scripts/real_plant_lqr.py --runs 20 --steps 10000
    python scripts/real_plant_lqr.py --envs cartpole_real --set delay=1      # one preset field changed

Each of ``runs`` elements (seeds 0..runs-1) starts from the paper's initial distribution; the LQR gain is
computed on ``env.plant`` (the nominal model) with ``R = env.lqr_R`` of the configs. J is the README's discounted
cost over 270 steps (gamma^T < 1e-6), mean over runs, from the true state; the maxima are over all runs and
all steps, of the true state.
"""
from __future__ import annotations

import argparse
import dataclasses
import math

import yaml

import torch

from torchrl_kdhp import make_env
from torchrl_kdhp.control import LQRPolicy
from torchrl_kdhp.envs import PRESETS

LQR_R = {"cartpole": 1e-6, "double_cartpole": 1e-3}  # conf/env/<name>.yaml lqr_R


def measure(name: str, runs: int, steps: int, changes: dict, gamma: float = 0.95) -> dict[str, float]:
    real = dataclasses.replace(PRESETS[name], **changes) if name in PRESETS else None
    env = make_env(name, batch_size=[runs], seed=0, max_steps=steps + 1, real=real)
    plant = env.plant
    policy = LQRPolicy(plant, R=LQR_R[name.removesuffix("_real")], action_bound=env.action_bound)
    td = env.rollout(steps, policy, break_when_any_done=False)
    x = td.get("true_state", td["observation"])  # (runs, steps, n)
    u = td["action"].clamp(-env.action_bound, env.action_bound)
    c = plant.cost(x, u)
    T = math.ceil(math.log(1e-6) / math.log(gamma))
    J = (c[:, :T] * gamma ** torch.arange(T, dtype=c.dtype)).sum(-1).mean()
    angles = x[..., list(plant.angle_indices)]
    return {
        "failed": int(td["next", "terminated"].any(-2).sum()),
        "J": float(J),
        "max_theta_deg": math.degrees(float(angles.abs().max())),
        "max_x_m": float(x[..., plant.position_index].abs().max()),
        "rms_theta_deg": math.degrees(float(angles[:, 500:].pow(2).mean().sqrt())),
        "max_u": float(u.abs().max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--envs", nargs="+", default=["cartpole", "cartpole_real", "double_cartpole", "double_cartpole_real"])
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="change preset fields (YAML values)")
    args = parser.parse_args()
    changes = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.set)}
    torch.set_num_threads(1)
    print("| env | failed runs | J | max abs theta (deg) | max abs x (m) | rms theta after 10 s (deg) | max abs u (m/s^2) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name in args.envs:
        r = measure(name, args.runs, args.steps, changes)
        print(f"| {name} | {r['failed']}/{args.runs} | {r['J']:.4g} | {r['max_theta_deg']:.3g} | {r['max_x_m']:.3g} "
              f"| {r['rms_theta_deg']:.3g} | {r['max_u']:.3g} |", flush=True)


if __name__ == "__main__":
    main()
