# HDP (Prokhorov & Wunsch 1997): an MLP value critic V(x), n-5-1, semi-gradient TD(0) on the cost; the same
# actor as algo=kdhp and algo=dhp, trained through the model with the critic's dV/dx (autograd). The rates were
# chosen on tuning seeds 9000-9009 (10 runs each, single link): critic 0.1 / actor 3: 5 of 10 in 62 trials;
# critic 1 / actor 3: 5 of 10 in 44.2; critic 0.1 / actor 30: 1 of 10; critic 1 / actor 30: 4 of 10 in 85.5.
defaults:
  - /algo_parts/actor@actor
  - _self_

name: hdp                   # this config's name (the run directory's prefix)
algorithm: hdp              # the registered algorithm that runs it (torchrl_kdhp.algorithms)
actor_lr: 3.0               # SGD on the actor, one step per control period
critic_lr: 1.0              # SGD on the MLP value critic, one step per control period
critic:
  hidden: 5                 # hidden units of the critic's MLP
  activation: sigmoid       # sigmoid | tanh
  init_range: 0.5           # weights drawn uniformly in +-init_range
  scale_inputs: true        # divide states by env.kernel_scale before the critic
