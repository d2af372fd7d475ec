"""Pure, differentiable plant dynamics and costs: ``f(x, u) -> x'``, ``c(x, u)``."""
from __future__ import annotations

from torchrl_kdhp.plants.cartpole import CartPole
from torchrl_kdhp.plants.double_cartpole import DoubleCartPole
from torchrl_kdhp.plants.model import PlantModel

PLANTS: dict[str, type[PlantModel]] = {"cartpole": CartPole, "double_cartpole": DoubleCartPole}


def make_plant(name: str, **kwargs) -> PlantModel:
    """Build a plant by name (``"cartpole"`` or ``"double_cartpole"``); keyword arguments go to its class."""
    if name not in PLANTS:
        raise ValueError(f"plant name must be one of {sorted(PLANTS)}, got {name!r}")
    return PLANTS[name](**kwargs)


__all__ = ["CartPole", "DoubleCartPole", "PlantModel", "PLANTS", "make_plant"]
