"""The best J an actor of a given shape can reach, with no critic: what bounds KDHP's J / J_opt from the actor's side.

KDHP's final policies end near J / J_opt = 1.12 on the single link. Either the critic's costate (too small)
limits them or the actor (the paper's 4-5-1 net, made odd) cannot represent anything better. This script
measures the second: for each actor shape it fits the actor to the optimal controls (``optimal_cost``'s
iLQR trajectories from the test states), then minimizes the frozen test's own J directly, by
backpropagation through the model's rollout from the 20 test states over the discount's horizon, batched
over random initializations (one independent actor each). The best of them bounds what any critic could
teach that actor: if it is far below 1.12, the critic is the limit.

    python scripts/actor_capacity.py                                  # single link, hidden 5, 10, 20
    python scripts/actor_capacity.py --env double_cartpole --hidden 5,10 --out docs/results/actor_capacity_double.json

J is the frozen test's (``torchrl_kdhp.training.evaluate.rollout_cost`` on the env, ``eval.balance_steps``
frozen steps, the same test states), so the numbers are the records' J; J_opt and J_lqr are recomputed here
on the same states.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_module

from torchrl_kdhp import make_env
from torchrl_kdhp.actors import MLPActor
from torchrl_kdhp.control import LQRPolicy, OptimalControl, optimal_cost
from torchrl_kdhp.training.evaluate import per_run, rollout_cost, test_states


def config(env_name: str):
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        return compose(config_name="config", overrides=[f"env={env_name}"])


def rollout_J(plant, actor, x0, gamma: float, T: int, bound: float) -> torch.Tensor:
    """The discounted cost of each actor from ``x0 (S, R, n)``, differentiable: ``(R,)`` (mean over states)."""
    x, J = x0, x0.new_zeros(x0.shape[:-1])
    for t in range(T):
        u = actor(x).clamp(-bound, bound)
        J = J + gamma**t * plant.cost(x, u)
        x = plant(x, u)
    return J.mean(0)


def fit(env_name: str, hidden: int, inits: int, seed: int, fit_steps: int, bptt_steps: int, lr: float,
        cache_dir: Path) -> dict:
    cfg = config(env_name)
    env = make_env(env_name, batch_size=[1])
    plant, bound, gamma = env.plant, env.action_bound, cfg.gamma
    T = math.ceil(math.log(1e-6) / math.log(gamma))
    x0 = test_states(env, cfg.eval.states, seed=cfg.eval.seed)
    lqr = LQRPolicy(plant, R=cfg.env.lqr_R, action_bound=bound)
    cache = cache_dir / f"{env_name}_g{gamma}_s{cfg.eval.states}_seed{cfg.eval.seed}_optimal_control.pt"
    if cache.exists():  # the iLQR solution (minutes): computed once per plant and test states
        opt = OptimalControl(**torch.load(cache, weights_only=True))
    else:
        opt = optimal_cost(plant, x0, gamma=gamma, action_bound=bound, feedback=lqr.module)
        cache.parent.mkdir(parents=True, exist_ok=True)
        torch.save(vars(opt), cache)
    J_opt = float(opt.J.mean())
    lqr_J = float(rollout_cost(env, lqr.module, x0, gamma=gamma, steps=cfg.eval.balance_steps)["J"].mean())
    actor = MLPActor(in_dim=plant.state_dim, hidden=hidden, batch_shape=(inits,), odd=True,
                     input_scale=list(cfg.env.actor_scale), action_bound=None,
                     generator=torch.Generator().manual_seed(seed))  # fmt: skip
    # 1. supervised: the optimal (state, action) pairs, the same for every init
    xs = opt.states[:, :-1].reshape(-1, plant.state_dim)
    us = opt.actions.reshape(-1, plant.action_dim)
    optim = torch.optim.Adam(actor.parameters(), lr=3e-2)
    start = time.perf_counter()
    for _ in range(fit_steps):
        optim.zero_grad()
        pred = actor(xs[:, None].expand(-1, inits, -1)).clamp(-bound, bound)
        ((pred - us[:, None]) ** 2).mean(0).sum().backward()
        optim.step()
    with torch.no_grad():
        J_fit = rollout_J(plant, actor, per_run(x0, (inits,)), gamma, T, bound)
    # 2. the J itself, through the model (each init its own loss: the sum keeps them independent)
    optim = torch.optim.Adam(actor.parameters(), lr=lr)
    best = J_fit.clone()
    best_state = {k: v.detach().clone() for k, v in actor.named_parameters()}  # each (inits, ...)
    for _ in range(bptt_steps):
        optim.zero_grad()
        J = rollout_J(plant, actor, per_run(x0, (inits,)), gamma, T, bound)
        with torch.no_grad():  # keep the parameters this J was measured at, before they step
            better = J.detach() < best
            best = torch.where(better, J.detach(), best)
            for k, v in actor.named_parameters():
                best_state[k] = torch.where(better.view((-1,) + (1,) * (v.ndim - 1)), v, best_state[k])
        J.sum().backward()
        optim.step()
    with torch.no_grad():
        for k, v in actor.named_parameters():
            v.copy_(best_state[k])
    frozen = rollout_cost(env, actor_bounded(actor, bound), per_run(x0, (inits,)), gamma=gamma, steps=cfg.eval.balance_steps)
    J_frozen = frozen["J"].mean(0)
    balanced = (~frozen["failed"]).double().mean(0)
    return {
        "env": env_name, "hidden": hidden, "inits": inits, "seed": seed, "fit_steps": fit_steps,
        "bptt_steps": bptt_steps, "lr": lr, "T": T, "J_opt": J_opt, "J_lqr": lqr_J,
        "J_lqr_over_J_opt": lqr_J / J_opt,
        "J_fit_over_J_opt": (J_fit / J_opt).tolist(),
        "J_over_J_opt": (J_frozen / J_opt).tolist(),
        "best_J_over_J_opt": float(J_frozen.min() / J_opt),
        "median_J_over_J_opt": float(J_frozen.median() / J_opt),
        "balanced": balanced.tolist(),
        "wall_s": time.perf_counter() - start,
    }  # fmt: skip


def actor_bounded(actor, bound):
    return lambda x: actor(x).clamp(-bound, bound)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="cartpole")
    parser.add_argument("--hidden", default="5,10,20")
    parser.add_argument("--inits", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fit-steps", type=int, default=2000)
    parser.add_argument("--bptt-steps", type=int, default=300)
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("docs/results/actor_capacity.json"))
    parser.add_argument("--cache", type=Path, default=Path("outputs/actor_capacity"), help="where the iLQR solutions are kept")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for h in (int(v) for v in args.hidden.split(",")):
        r = fit(args.env, h, args.inits, args.seed, args.fit_steps, args.bptt_steps, args.lr, args.cache)
        rows.append(r)
        print(f"hidden {h}: J/J_opt best {r['best_J_over_J_opt']:.4f}, median {r['median_J_over_J_opt']:.4f}; "
              f"after the supervised fit {min(r['J_fit_over_J_opt']):.4f}; LQR {r['J_lqr_over_J_opt']:.4f}; "
              f"{r['wall_s']:.0f} s", flush=True)  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": " ".join(["python scripts/actor_capacity.py", *sys.argv[1:]]), "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
