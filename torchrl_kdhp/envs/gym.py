"""The balancing envs as gymnasium environments: ``gymnasium.make("torchrl_kdhp/CartPole-v0")`` and the like.

Each is one run of :func:`~torchrl_kdhp.envs.make_env`'s env (the same plant, limits, cost and seeding)
seen through gymnasium's API: NumPy float64 observations and actions, ``reward = -cost``, ``terminated``
when a pole or the cart leaves its limits, ``truncated`` after ``max_steps`` steps. So gymnasium-based tools
run on the same plants, and TorchRL's ``GymEnv`` on them steps exactly as ``make_env`` does.
"""
from __future__ import annotations

import gymnasium
import numpy as np
import torch
from tensordict import TensorDict

GYM_IDS = {  # gymnasium id -> make_env name
    "torchrl_kdhp/CartPole-v0": "cartpole",
    "torchrl_kdhp/DoubleCartPole-v0": "double_cartpole",
    "torchrl_kdhp/CartPoleReal-v0": "cartpole_real",
    "torchrl_kdhp/DoubleCartPoleReal-v0": "double_cartpole_real",
}


class GymPendulum(gymnasium.Env):
    """One run of ``make_env(name, **kwargs)`` as a ``gymnasium.Env`` (see the module's docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, name: str, **kwargs) -> None:
        from torchrl_kdhp.envs import make_env  # envs/__init__ imports this module's registry

        self.env = make_env(name, **kwargs)
        if self.env.batch_size != torch.Size([]):
            raise ValueError(f"a gymnasium env is one run: batch_size must be (), got {tuple(self.env.batch_size)}")
        n, m, bound = self.env.plant.state_dim, self.env.plant.action_dim, self.env.action_bound
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
        self.action_space = gymnasium.spaces.Box(-bound, bound, shape=(m,), dtype=np.float64)
        self._td = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
        self._td = self.env.reset()
        return self._td["observation"].numpy().copy(), {}

    def step(self, action):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        u = torch.as_tensor(np.asarray(action, dtype=np.float64), dtype=self.env.dtype).reshape(self.env.plant.action_dim)
        td = self.env.step(TensorDict(observation=self._td["observation"], action=u, step_count=self._td["step_count"]))
        nxt = td["next"]
        self._td = nxt.exclude("reward", "done", "terminated", "truncated")
        obs = nxt["observation"].numpy().copy()
        return obs, float(nxt["reward"]), bool(nxt["terminated"]), bool(nxt["truncated"]) and not bool(nxt["terminated"]), {}


def register_gym_envs() -> None:
    """Register :data:`GYM_IDS` with gymnasium (done on ``import torchrl_kdhp``; again is harmless)."""
    for gym_id, name in GYM_IDS.items():
        if gym_id not in gymnasium.registry:
            gymnasium.register(id=gym_id, entry_point=GymPendulum, kwargs={"name": name})
