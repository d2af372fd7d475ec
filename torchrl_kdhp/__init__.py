"""torchrl-kdhp: Kernel Dual Heuristic Programming and adaptive critic designs for TorchRL.

Implements Xu, Lian, Zuo & He, "Kernel-Based Approximate Dynamic Programming for Real-Time Online
Learning Control: An Experimental Study", IEEE TCST 22(1), 2014: a kernel critic of the costate
``lambda(x) = dV/dx`` learned in closed form (ALD-sparsified dictionary, kernel RLS-TD), an MLP actor
trained through it, on the paper's inverted pendulums, everything batched over independent runs.

The pieces (each also in its own module):

- Plants and envs: :func:`make_plant` (``"cartpole"``, ``"double_cartpole"``: differentiable
  :class:`PlantModel`, Jacobians by autograd) and :func:`make_env` (TorchRL envs batched over runs; the
  emulated rigs ``"cartpole_real"``, ``"double_cartpole_real"``).
- Kernels and critics: :class:`GaussianKernel`, :class:`SigmoidKernel`, :class:`LinearKernel`,
  :class:`PolynomialKernel`; :class:`KernelCritic` (KDHP's), :class:`MLPCritic` (DHP's).
- Losses: :class:`KDHPLoss`, :class:`DHPLoss`, :class:`HDPLoss`, :class:`GDHPLoss`, :class:`ADHDPLoss` (TorchRL
  ``LossModule``\\ s; one transition per run, a rollout ``[R, T]`` with ``runs_first=True``, or a replay sample); :class:`KernelValueLoss` (a scalar
  kernel critic ``V(x)`` learned in closed form, kernel HDP's critic, for any TorchRL agent).
- Policies and control: :class:`MLPActor` with :func:`make_actor_policy` (a TensorDict policy for
  ``env.rollout`` and collectors) and :func:`export_policy` (a ``torch.export`` program that runs
  without this package), :class:`LQRPolicy`, :func:`optimal_cost` (J_opt by trajectory optimization).
- Experiments: :func:`run_experiment` (what ``kdhp-train`` runs: the paper's protocol over a batch of
  runs, a record per run), :func:`validate` (the config checks), :func:`run_protocol` and
  :class:`OnlineLearner` (the protocol around a learner of one's own), :func:`load_policy` and
  :func:`load_agent` (a run back from its directory). The algorithms an experiment can run are in
  :mod:`torchrl_kdhp.algorithms` (KDHP, DHP, HDP, LQR, MPPI, and TorchRL's DDPG, TD3, SAC).

Command line: ``kdhp-train algo=kdhp env=cartpole runs=10`` (or ``python -m torchrl_kdhp``); README.md
and docs/architecture.md say more.

Examples:
    >>> import torchrl_kdhp as tk
    >>> env = tk.make_env("cartpole", batch_size=[3], seed=0)
    >>> actor = tk.MLPActor(in_dim=4, batch_shape=(3,), odd=True)
    >>> critic = tk.KernelCritic(kernel=tk.GaussianKernel(sigma=1.8), in_dim=4, out_dim=4, capacity=50, batch_shape=(3,))
    >>> loss = tk.KDHPLoss(actor, critic, env.plant)
    >>> td = env.rand_step(tk.make_actor_policy(actor)(env.reset()))
    >>> loss.update_critic(td)["dict_size"].item()
    1.0
"""
from __future__ import annotations

from torchrl_kdhp.actors import MLPActor, export_policy, make_actor_policy
from torchrl_kdhp.control import LQRPolicy, optimal_cost
from torchrl_kdhp.critics import KernelCritic, MLPCritic
from torchrl_kdhp.envs import PendulumEnv, make_env
from torchrl_kdhp.experiment import load_agent, load_policy, run_experiment, validate
from torchrl_kdhp.kernels import GaussianKernel, LinearKernel, PolynomialKernel, SigmoidKernel
from torchrl_kdhp.objectives import ADHDPLoss, DHPLoss, GDHPLoss, HDPLoss, KDHPLoss, KernelValueLoss
from torchrl_kdhp.plants import PlantModel, make_plant
from torchrl_kdhp.training import OnlineLearner, run_protocol

__version__ = "0.1.0"

__all__ = [
    "ADHDPLoss",
    "DHPLoss",
    "GDHPLoss",
    "GaussianKernel",
    "HDPLoss",
    "KDHPLoss",
    "KernelCritic",
    "KernelValueLoss",
    "LQRPolicy",
    "LinearKernel",
    "MLPActor",
    "MLPCritic",
    "OnlineLearner",
    "PendulumEnv",
    "PlantModel",
    "PolynomialKernel",
    "SigmoidKernel",
    "load_agent",
    "load_policy",
    "make_actor_policy",
    "export_policy",
    "make_env",
    "make_plant",
    "optimal_cost",
    "run_experiment",
    "run_protocol",
    "validate",
]
