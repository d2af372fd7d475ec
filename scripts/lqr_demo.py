"""Demo: LQR balancing the single-link pendulum for a full trial, printing trial length and cost."""
from __future__ import annotations

import torch

from torchrl_kdhp import make_env
from torchrl_kdhp.control import LQRPolicy

GAMMA = 0.95

if __name__ == "__main__":
    env = make_env("cartpole", batch_size=[10], seed=0)
    policy = LQRPolicy(env.plant, R=1e-3, action_bound=env.action_bound)
    with torch.no_grad():
        td = env.rollout(env.max_steps, policy, break_when_any_done=False)
    cost = -td["next", "reward"].squeeze(-1)
    steps = (~td["next", "terminated"].squeeze(-1)).cumprod(-1).sum(-1)
    discount = GAMMA ** torch.arange(cost.shape[-1], dtype=cost.dtype)
    print(f"LQR (R=1e-3) on cartpole, 10 runs from the paper's initial distribution")
    print(f"trial length (steps balanced, of {env.max_steps}): {steps.tolist()}")
    print(f"discounted cost J (gamma={GAMMA}): mean {(cost * discount).sum(-1).mean():.5f}")
