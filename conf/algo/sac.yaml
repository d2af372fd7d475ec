# TorchRL's SACLoss (TanhNormal actor, two Q-networks, learned entropy weight): see docs/results/baselines.md.
defaults:
  - /algo_parts/offpolicy@_here_
  - _self_

name: sac
algorithm: sac
lr_alpha: 3.0e-4
alpha_init: 1.0
