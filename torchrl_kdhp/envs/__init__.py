"""TorchRL environments around the plants, batched over independent runs."""
from __future__ import annotations

from collections.abc import Mapping

from torchrl_kdhp.envs.pendulum_env import PendulumEnv
from torchrl_kdhp.envs.real import PRESETS, Estimator, Imperfections, RealPendulumEnv
from torchrl_kdhp.plants import PLANTS, make_plant

# every env name and the plant it balances; "<plant>_real" is that plant on the emulated rig (envs/real.py)
ENV_PLANTS: dict[str, str] = {**{name: name for name in PLANTS}, **{f"{name}_real": name for name in PLANTS}}
ENV_NAMES = tuple(ENV_PLANTS)
ENV_ARGS = ("batch_size", "action_bound", "theta_limit", "x_limit", "max_steps", "seed", "dtype", "device")


def make_env(
    name: str,
    batch_size: list[int] | tuple[int, ...] = (),
    seed: int | None = None,
    *,
    real: Imperfections | Mapping | None = None,
    estimator: Estimator | Mapping | None = None,
    **overrides,
) -> PendulumEnv:
    """Build the balancing environment of a plant by name.

    ``overrides`` are :class:`PendulumEnv` keyword arguments (``action_bound``, ``theta_limit``, ``x_limit``,
    ``max_steps``, ``dtype``, ``device``); any other keyword goes to the (nominal) plant's constructor
    (``dt``, ...). ``"cartpole_real"`` and ``"double_cartpole_real"`` give a :class:`RealPendulumEnv`: the
    nominal plant as ``env.plant`` on an emulated rig, whose imperfections are ``real`` (an
    :class:`Imperfections` or a mapping of its fields, e.g. a Hydra ``env.real`` block), by default the
    name's preset ``PRESETS[name]``, and an optional ``estimator`` (an :class:`Estimator`, or a mapping as a
    Hydra ``env.estimator`` block, ``kind`` null or ``kalman``): the controller's state estimator, whose
    estimate is then the observation.

    Examples:
        >>> from torchrl_kdhp import make_env
        >>> env = make_env("double_cartpole", batch_size=[4], seed=1, x_limit=1.0)
        >>> env.reset()["observation"].shape
        torch.Size([4, 6])
        >>> type(make_env("cartpole_real", real={"delay": 1})).__name__
        'RealPendulumEnv'
    """
    if name not in ENV_PLANTS:
        raise ValueError(f"env name must be one of {list(ENV_NAMES)}, got {name!r}")
    env_kwargs = {k: overrides.pop(k) for k in list(overrides) if k in ENV_ARGS}
    plant = make_plant(ENV_PLANTS[name], **overrides)
    if name in PRESETS:
        if real is None:
            real = PRESETS[name]
        elif not isinstance(real, Imperfections):
            real = Imperfections.from_dict(real)
        if estimator is not None and not isinstance(estimator, Estimator):
            estimator = Estimator.from_dict(estimator)
        return RealPendulumEnv(plant, imperfections=real, estimator=estimator, batch_size=batch_size, seed=seed, **env_kwargs)
    if real is not None:
        raise ValueError(f"real applies to the emulated rigs {sorted(PRESETS)}, not {name!r}")
    if estimator is not None:
        raise ValueError(f"estimator applies to the emulated rigs {sorted(PRESETS)}, not {name!r}")
    return PendulumEnv(plant, batch_size=batch_size, seed=seed, **env_kwargs)


from torchrl_kdhp.envs.gym import GYM_IDS, GymPendulum, register_gym_envs  # noqa: E402

register_gym_envs()  # gymnasium.make("torchrl_kdhp/CartPole-v0"), ... after import torchrl_kdhp

__all__ = [
    "ENV_NAMES", "ENV_PLANTS", "GYM_IDS", "GymPendulum", "Estimator", "Imperfections", "PRESETS", "PendulumEnv", "RealPendulumEnv",
    "make_env",
]
