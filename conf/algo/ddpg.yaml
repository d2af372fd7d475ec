# TorchRL's DDPGLoss (deterministic tanh actor, one Q-network, target actor and critic): see docs/results/baselines.md.
defaults:
  - /algo_parts/offpolicy@_here_
  - _self_

name: ddpg
algorithm: ddpg
exploration_noise: 1.0      # std of the Gaussian action noise, m/s^2 (AdditiveGaussianModule)
