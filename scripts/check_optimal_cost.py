"""J_opt against an independent NLP solver: ``optimal_cost`` (control-limited iLQR through the torch plant)
beside CasADi + IPOPT (multiple shooting, the same RK4 step written anew in CasADi, the same discounted
cost, horizon and action bound) on the tables' test states; writes ``docs/results/optimal_cost_check.md``.

    pip install casadi
    python scripts/check_optimal_cost.py                  # both plants, the 20 test states
    python scripts/check_optimal_cost.py --env cartpole --states 5

The single link's model is eq. (28) under acceleration input, from the plant's parameters; the double
link's is linear (eq. 34), so its CasADi model is the plant's own discrete ``(A, B)`` (``PlantModel.linearize``
is exact for a linear step) and the check is of the optimizer alone.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_module

from torchrl_kdhp import make_env, make_plant
from torchrl_kdhp.control import LQRPolicy, optimal_cost
from torchrl_kdhp.training.evaluate import test_states

def ipopt_optimum(plant, x0: np.ndarray, gamma: float, bound: float, T: int) -> float:
    """The minimum of ``sum_{t<T} gamma^t x_t^T Q x_t`` over ``|u_t| <= bound`` from ``x0``, by IPOPT."""
    import casadi as ca

    n = plant.state_dim
    if type(plant).__name__ == "CartPole":
        c = plant.pole_mass * plant.half_length / (plant.inertia + plant.pole_mass * plant.half_length**2)
        g, h = plant.gravity, plant.dt / plant.substeps

        def f(x, u):
            return ca.vertcat(x[1], u, x[3], c * (g * ca.sin(x[2]) + u * ca.cos(x[2])))

        def step(x, u):
            for _ in range(plant.substeps):
                k1 = f(x, u)
                k2 = f(x + 0.5 * h * k1, u)
                k3 = f(x + 0.5 * h * k2, u)
                k4 = f(x + h * k3, u)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return x
    else:
        A, B = (ca.DM(t.numpy()) for t in plant.linearize())

        def step(x, u):
            return ca.mtimes(A, x) + ca.mtimes(B, u)

    if float(plant.R.abs().max()) != 0.0:
        raise ValueError("the CasADi problem here has no action cost (R = 0, as both plants)")
    Q = ca.DM(plant.Q.numpy())
    opti = ca.Opti()
    X, U = opti.variable(n, T + 1), opti.variable(1, T)
    opti.subject_to(X[:, 0] == x0)
    J = 0
    for t in range(T):
        opti.subject_to(X[:, t + 1] == step(X[:, t], U[0, t]))
        J += gamma**t * ca.mtimes([X[:, t].T, Q, X[:, t]])
    opti.subject_to(opti.bounded(-bound, U, bound))
    opti.minimize(J)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "tol": 1e-14, "max_iter": 3000})
    return float(opti.solve().value(J))


def env_config(name: str):
    """The env config group's entry ``name`` (``conf/env/<name>.yaml``)."""
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        return compose(config_name="config", overrides=[f"env={name}"]).env


def compare(env_name: str, states: int, gamma: float = 0.95, bound: float = 10.0, seed: int = 20140101) -> dict:
    """Per test state: our J_opt, IPOPT's, and the relative difference; with the wall times."""
    torch.set_num_threads(1)
    plant = make_plant(env_name)
    x0 = test_states(make_env(env_name, batch_size=[1]), states, seed=seed)
    T = math.ceil(math.log(1e-6) / math.log(gamma))
    start = time.perf_counter()
    lqr = LQRPolicy(plant, R=env_config(env_name).lqr_R, action_bound=bound)  # the tables' warm start
    opt = optimal_cost(plant, x0, gamma=gamma, action_bound=bound, feedback=lqr.module)
    ours_s = time.perf_counter() - start
    start = time.perf_counter()
    ref = np.array([ipopt_optimum(plant, x.numpy(), gamma, bound, T) for x in x0])
    ipopt_s = time.perf_counter() - start
    rel = opt.J.numpy() / ref - 1
    return {"env": env_name, "states": states, "T": T, "ours": opt.J.tolist(), "ipopt": ref.tolist(),
            "rel": rel.tolist(), "iterations": opt.iterations, "ours_s": ours_s, "ipopt_s": ipopt_s,
            "warm": (opt.J_init.numpy() / ref - 1).tolist()}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", type=str, default="cartpole,double_cartpole")
    parser.add_argument("--states", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("docs/results/optimal_cost_check.md"))
    args = parser.parse_args()
    rows = []
    for name in args.env.split(","):
        r = compare(name, args.states)
        rel, warm = np.array(r["rel"]), np.array(r["warm"])
        rows.append(
            f"| {name} | {r['states']} | {r['T']} | {np.mean(r['ours']):.6g} | {np.mean(r['ipopt']):.6g} | "
            f"{rel.mean():.2e} | {rel.max():.2e} | {rel.min():.2e} | {warm.mean():.2e} | {r['iterations']} | "
            f"{r['ours_s']:.0f} | {r['ipopt_s']:.0f} |"
        )
        print(rows[-1], flush=True)
    text = (
        "# J_opt against IPOPT\n\n"
        f"Command: `python scripts/check_optimal_cost.py --env {args.env} --states {args.states}` (needs "
        "`pip install casadi`). `torchrl_kdhp.control.optimal_cost` (control-limited iLQR, warm-started at LQR) "
        "beside CasADi + IPOPT (multiple shooting on the same RK4 step, tolerance 1e-14) from the tables' test "
        "states (seed 20140101), gamma 0.95, the horizon to gamma^T < 1e-6, |u| <= 10. \"ours / IPOPT - 1\" is "
        "per state (positive: ours is above IPOPT's optimum); \"LQR / IPOPT - 1\" the warm start's. Wall times on "
        "a shared 2-core CPU.\n\n"
        "| plant | states | T | J_opt (ours, mean) | IPOPT (mean) | ours / IPOPT - 1, mean | max | min | "
        "LQR / IPOPT - 1, mean | iLQR iterations | ours (s) | IPOPT (s) |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n" + "\n".join(rows) + "\n"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
