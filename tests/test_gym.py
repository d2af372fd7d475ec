"""The balancing envs as gymnasium environments: gymnasium's own checker, and TorchRL's GymEnv on them against make_env."""
from __future__ import annotations

import gymnasium
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tensordict import TensorDict
from torchrl.envs import GymEnv

import torchrl_kdhp  # noqa: F401  (registers the ids)
from torchrl_kdhp import make_env
from torchrl_kdhp.envs import GYM_IDS


@pytest.mark.parametrize("gym_id", list(GYM_IDS))
def test_each_env_passes_gymnasiums_checker(gym_id):
    env = gymnasium.make(gym_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert obs.shape == env.observation_space.shape and env.observation_space.contains(obs)


@pytest.mark.parametrize("name", ["cartpole", "double_cartpole"])
def test_torchrls_gymenv_on_them_steps_as_make_env_does(name):
    gym_id = next(k for k, v in GYM_IDS.items() if v == name)
    gym = GymEnv(gym_id)
    ours = make_env(name, seed=0)
    td = gym.reset()
    state = ours.reset(TensorDict(observation=td["observation"]), set_state=True)  # the same start
    gen = torch.Generator().manual_seed(0)
    for _ in range(300):
        u = (4.0 * torch.randn(ours.plant.action_dim, generator=gen, dtype=torch.float64)).clamp(-10, 10)
        a = gym.step(td.set("action", u))["next"]
        b = ours.step(state.set("action", u))["next"]
        assert torch.equal(a["observation"], b["observation"])
        assert torch.allclose(a["reward"], b["reward"].to(a["reward"].dtype), rtol=1e-6)
        assert bool(a["terminated"]) == bool(b["terminated"])
        if bool(a["done"]):
            break
        td, state = a, b.exclude("reward", "done", "terminated", "truncated")
    assert bool(a["terminated"])  # the random actions topple the pole: the failure is seen the same way
