# MLP DHP with the paper's settings read literally (Sec. IV-A): 4-5-1 and 4-5-4, rate 0.3 for both.
name: dhp_paper
actor_lr: 0.3
critic_lr: 0.3
actor:
  hidden: 5
  activation: sigmoid
  init_range: 0.5
  odd: false
  bound_mode: straight_through
  scale_inputs: false
critic:
  hidden: 5
  activation: sigmoid
  init_range: 0.5
  scale_inputs: false
