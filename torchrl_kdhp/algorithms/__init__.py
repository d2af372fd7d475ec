"""Every algorithm an experiment can run, by the name its config's ``algo.algorithm`` gives.

    ALGORITHMS["kdhp"]   KDHP: kernel critic (ALD, kernel RLS-TD), MLP actor        (kdhp.py)
    ALGORITHMS["khdp"]   kernel HDP: the kernel critic's value mode V(x)             (kdhp.py)
    ALGORITHMS["dhp"]    MLP DHP, the paper's baseline                             (dhp.py)
    ALGORITHMS["hdp"]    HDP: an MLP value critic, the actor through its dV/dx     (dhp.py)
    ALGORITHMS["gdhp"]   GDHP: HDP's value critic on DHP's costate error as well  (dhp.py)
    ALGORITHMS["adhdp"]  ADHDP: an MLP Q(x, u) critic, no model                   (dhp.py)
    ALGORITHMS["lqr"]    LQR on the linearization, the reference                   (lqr.py)
    ALGORITHMS["mppi"]   TorchRL's MPPI planner on the nominal model (no learning)  (mppi.py)
    ALGORITHMS["ddpg"], ["td3"], ["sac"]   TorchRL's own off-policy agents         (offpolicy.py)

A new algorithm is one module here (its config dataclass and an :class:`Algorithm` registered with
:func:`register`), one line importing it below, and its config file ``conf/algo/<name>.yaml``
(docs/architecture.md).
"""
from __future__ import annotations

from collections.abc import Sequence

from omegaconf import DictConfig

from torchrl_kdhp.algorithms import dhp, kdhp, lqr, mppi, offpolicy  # noqa: F401  (each registers its algorithms)
from torchrl_kdhp.algorithms.base import ALGORITHMS, Algorithm, OnlineAlgorithm, get_algorithm, register
from torchrl_kdhp.envs import PendulumEnv
from torchrl_kdhp.training.agents import Agent


def build_agent(cfg: DictConfig, env: PendulumEnv, seeds: Sequence[int]) -> Agent:
    """The agent of ``cfg.algo`` (an online algorithm's) for the runs of ``env``, element ``i`` seeded ``seeds[i]``."""
    algorithm = get_algorithm(cfg)
    if not isinstance(algorithm, OnlineAlgorithm):
        raise TypeError(f"algo.algorithm={algorithm.name} is not run by the online protocol; it has no batched Agent")
    return algorithm.build(cfg, env, seeds)


__all__ = ["ALGORITHMS", "Algorithm", "OnlineAlgorithm", "build_agent", "get_algorithm", "register"]
