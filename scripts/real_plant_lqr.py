"""Nominal LQR on the nominal env and on the emulated rig: J, largest |theta| and |x| (docs/real_plant.md).

    python scripts/real_plant_lqr.py --runs 20 --steps 10000
    python scripts/real_plant_lqr.py --envs cartpole_real --set delay=1      # one preset field changed
    python scripts/real_plant_lqr.py --envs double_cartpole_real --estimator kind=kalman   # on a Kalman estimate

Each of ``runs`` elements (seeds 0..runs-1) starts from the paper's initial distribution; the LQR gain is
computed on ``env.plant`` (the nominal model) with ``R = env.lqr_R`` of the configs. J is the README's discounted
cost over 270 steps (gamma^T < 1e-6), mean over runs, from the true state; the maxima are over all runs and
all steps, of the true state. The observation's error is the RMS over runs and steps 500 to the end of what the
policy sees minus the true state, per velocity component (the cart's, then each joint's).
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


def measure(name: str, runs: int, steps: int, changes: dict, estimator: dict | None = None, gamma: float = 0.95) -> dict:
    real = dataclasses.replace(PRESETS[name], **changes) if name in PRESETS else None
    env = make_env(name, batch_size=[runs], seed=0, max_steps=steps + 1, real=real,
                   estimator=estimator if name in PRESETS else None)  # fmt: skip
    plant = env.plant
    policy = LQRPolicy(plant, R=LQR_R[name.removesuffix("_real")], action_bound=env.action_bound)
    td = env.rollout(steps, policy, break_when_any_done=False)
    x = td.get("true_state", td["observation"])  # (runs, steps, n)
    u = td["action"].clamp(-env.action_bound, env.action_bound)
    c = plant.cost(x, u)
    T = math.ceil(math.log(1e-6) / math.log(gamma))
    J = (c[:, :T] * gamma ** torch.arange(T, dtype=c.dtype)).sum(-1).mean()
    angles = x[..., list(plant.angle_indices)]
    if name in PRESETS:  # what the policy saw (the measurement, or its estimate) against the true state
        velocities = [plant.velocity_index, *env.true_plant.angular_velocity_indices]
        error = [float(e) for e in (td["observation"] - x)[:, 500:, velocities].pow(2).mean(dim=(0, 1)).sqrt()]
    else:
        error = None
    return {
        "obs_error": error,
        "failed": int(td["next", "terminated"].any(-2).sum()),
        "J": float(J),
        "max_theta_deg": math.degrees(float(angles.abs().max())),
        "max_x_m": float(x[..., plant.position_index].abs().max()),
        "rms_theta_deg": math.degrees(float(angles[:, 500:].pow(2).mean().sqrt())),
        "max_u": float(u.abs().max()),
    }


def _fields(items: list[str]) -> dict:
    """``FIELD=VALUE`` arguments as a mapping, each value read as YAML."""
    return {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in items)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--envs", nargs="+", default=["cartpole", "cartpole_real", "double_cartpole", "double_cartpole_real"])
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="change preset fields (YAML values)")
    parser.add_argument("--estimator", nargs="*", default=None, metavar="FIELD=VALUE",
                        help="the rigs' state estimator (torchrl_kdhp.envs.Estimator), e.g. kind=kalman process_std=1.0")
    args = parser.parse_args()
    changes = _fields(args.set)
    estimator = None if args.estimator is None else _fields(args.estimator)
    torch.set_num_threads(1)
    print("| env | failed runs | J | max abs theta (deg) | max abs x (m) | rms theta after 10 s (deg) | max abs u (m/s^2) "
          "| observation's rms error after 10 s, velocities |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in args.envs:
        r = measure(name, args.runs, args.steps, changes, estimator)
        error = "-" if r["obs_error"] is None else " / ".join(f"{e:.3g}" for e in r["obs_error"])
        print(f"| {name} | {r['failed']}/{args.runs} | {r['J']:.4g} | {r['max_theta_deg']:.3g} | {r['max_x_m']:.3g} "
              f"| {r['rms_theta_deg']:.3g} | {r['max_u']:.3g} | {error} |", flush=True)


if __name__ == "__main__":
    main()
