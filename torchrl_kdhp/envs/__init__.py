"""TorchRL environments around the plants, batched over independent runs."""
from __future__ import annotations

from torchrl_kdhp.envs.pendulum_env import PendulumEnv
from torchrl_kdhp.plants import PLANTS, make_plant

ENV_NAMES = tuple(PLANTS)
ENV_ARGS = ("batch_size", "action_bound", "theta_limit", "x_limit", "max_steps", "seed", "dtype", "device")


def make_env(name: str, batch_size: list[int] | tuple[int, ...] = (), seed: int | None = None, **overrides) -> PendulumEnv:
    """Build the balancing environment of a plant by name.

    ``overrides`` are :class:`PendulumEnv` keyword arguments (``action_bound``, ``theta_limit``, ``x_limit``,
    ``max_steps``, ``dtype``, ``device``); any other keyword goes to the plant's constructor (``dt``, ...).

    Examples:
        >>> from torchrl_kdhp import make_env
        >>> env = make_env("double_cartpole", batch_size=[4], seed=1, x_limit=1.0)
        >>> env.reset()["observation"].shape
        torch.Size([4, 6])
    """
    if name not in ENV_NAMES:
        raise ValueError(f"env name must be one of {list(ENV_NAMES)}, got {name!r}")
    env_kwargs = {k: overrides.pop(k) for k in list(overrides) if k in ENV_ARGS}
    return PendulumEnv(make_plant(name, **overrides), batch_size=batch_size, seed=seed, **env_kwargs)


__all__ = ["ENV_NAMES", "PendulumEnv", "make_env"]
