# MLP DHP, tuned as fairly as KDHP: the same actor as algo=kdhp, an MLP critic n-5-n.
defaults:
  - /algo_parts/actor@actor
  - _self_

name: dhp                   # this config's name (the run directory's prefix)
algorithm: dhp              # the registered algorithm that runs it (torchrl_kdhp.algorithms)
actor_lr: 3.0               # SGD on the actor, one step per control period
critic_lr: 0.1              # SGD on the MLP critic, one step per control period
critic:
  hidden: 5                 # hidden units of the critic's MLP
  activation: sigmoid       # sigmoid | tanh
  init_range: 0.5           # weights drawn uniformly in +-init_range
  scale_inputs: true        # divide states by env.kernel_scale before the critic
