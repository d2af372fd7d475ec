# KDHP with the paper's settings read literally (Sec. IV-A): raw states, actor 4-5-1 at rate 0.3.
defaults:
  - kdhp
  - _self_

name: kdhp_paper            # this config's name (the run directory's prefix)
actor_lr: 0.3
actor:
  odd: false
  scale_inputs: false
critic:
  ald_threshold: 0.001
  trace_decay: 0.0          # eqs. (15)-(17) as written; Sec. IV-A's "lambda is equal to 0.6" is trace_decay=0.6
  scale_inputs: false
