# MLP DHP with the paper's settings read literally (Sec. IV-A): 4-5-1 and 4-5-4, rate 0.3 for both.
defaults:
  - dhp
  - _self_

name: dhp_paper             # this config's name (the run directory's prefix)
actor_lr: 0.3
critic_lr: 0.3
actor:
  odd: false
  scale_inputs: false
critic:
  scale_inputs: false
