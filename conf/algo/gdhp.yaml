# GDHP (Prokhorov & Wunsch 1997): HDP's MLP value critic V(x), n-5-1, trained on its TD error and on DHP's
# costate error of its gradient dV/dx (weighted by costate_weight), and the same actor as algo=hdp, trained
# through the model with dV/dx. HDP's rates (algo/hdp.yaml); the weight chosen on seeds 9000-9009 (10 runs
# each, single link): 0.2 6 of 10 in 16.3 trials; 0.5 3 of 10 in 44.3; 0.8 2 of 8 finished (HDP, 0: 5 of 10).
defaults:
  - /algo_parts/actor@actor
  - _self_

name: gdhp                  # this config's name (the run directory's prefix)
algorithm: gdhp             # the registered algorithm that runs it (torchrl_kdhp.algorithms)
actor_lr: 3.0               # SGD on the actor, one step per control period
critic_lr: 1.0              # SGD on the MLP value critic, one step per control period
costate_weight: 0.2         # eta in [0, 1]: loss_critic = (1 - eta) TD error^2 / 2 + eta costate error^2 / 2 (0: HDP)
critic:
  hidden: 5                 # hidden units of the critic's MLP
  activation: sigmoid       # sigmoid | tanh
  init_range: 0.5           # weights drawn uniformly in +-init_range
  scale_inputs: true        # divide states by env.kernel_scale before the critic
