# TorchRL's SACLoss (TanhNormal actor, two Q-networks, learned entropy weight): see docs/results/baselines.md.
defaults:
  - /algo_parts/offpolicy@_here_
  - _self_

name: sac                   # this config's name (the run directory's prefix)
algorithm: sac              # the registered algorithm that runs it (torchrl_kdhp.algorithms)
lr_alpha: 3.0e-4            # Adam on the entropy weight
alpha_init: 1.0             # the entropy weight's initial value
