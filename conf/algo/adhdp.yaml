# ADHDP, action-dependent HDP (Prokhorov & Wunsch 1997): an MLP critic Q(x, u), (n + 1)-5-1, learned by
# semi-gradient TD(0) from the observed costs, and the same actor as algo=hdp, descending dQ/du: no plant model
# (the learner's Jacobians are never computed). The applied action carries Gaussian exploration noise while
# learning; the frozen tests run the actor alone. HDP's rates (algo/hdp.yaml).
defaults:
  - /algo_parts/actor@actor
  - _self_

name: adhdp                 # this config's name (the run directory's prefix)
algorithm: adhdp            # the registered algorithm that runs it (torchrl_kdhp.algorithms)
actor_lr: 3.0               # SGD on the actor, one step per control period
critic_lr: 1.0              # SGD on the MLP Q critic, one step per control period
exploration_std: 0.5        # std of the Gaussian noise on the applied action while learning (m/s^2, the bound is 10)
critic:
  hidden: 5                 # hidden units of the critic's MLP
  activation: sigmoid       # sigmoid | tanh
  init_range: 0.5           # weights drawn uniformly in +-init_range
  scale_inputs: true        # divide x by env.kernel_scale and u by env.action_bound before the critic
