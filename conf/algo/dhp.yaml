# MLP DHP, tuned as fairly as KDHP: the same actor as algo=kdhp, an MLP critic n-5-n.
defaults:
  - /algo_parts/actor@actor
  - _self_

name: dhp
algorithm: dhp
actor_lr: 3.0
critic_lr: 0.1
critic:
  hidden: 5
  activation: sigmoid
  init_range: 0.5
  scale_inputs: true        # divide states by env.kernel_scale before the critic
