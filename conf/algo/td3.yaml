# TorchRL's TD3Loss (deterministic tanh actor, two Q-networks, target smoothing, delayed actor): see docs/results/baselines.md.
defaults:
  - /algo_parts/offpolicy@_here_
  - _self_

name: td3                   # this config's name (the run directory's prefix)
algorithm: td3              # the registered algorithm that runs it (torchrl_kdhp.algorithms)
scale_inputs: true          # divide states by env.actor_scale before the networks (raw states: 1 of 3 single-link runs
                            # succeeded, scaled 4 of 4: docs/results/baselines.md)
exploration_noise: 1.0      # std of the Gaussian action noise, m/s^2 (TorchRL does not scale it to the bound)
policy_noise: 2.0           # target policy smoothing noise std, m/s^2
noise_clip: 5.0             # target policy smoothing: the noise is clipped to +-noise_clip (m/s^2)
policy_delay: 2             # actor and target updates every policy_delay critic updates
