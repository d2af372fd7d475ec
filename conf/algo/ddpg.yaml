# TorchRL's DDPGLoss (deterministic tanh actor, one Q-network, target actor and critic): see docs/results/baselines.md.
defaults:
  - /algo_parts/offpolicy@_here_
  - _self_

name: ddpg                  # this config's name (the run directory's prefix)
algorithm: ddpg             # the registered algorithm that runs it (torchrl_kdhp.algorithms)
exploration_noise: 1.0      # std of the Gaussian action noise, m/s^2 (AdditiveGaussianModule)
