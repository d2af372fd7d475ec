# KDHP with the paper's settings read literally (Sec. IV-A): raw states, actor 4-5-1 at rate 0.3.
name: kdhp_paper
actor_lr: 0.3
actor:
  hidden: 5
  activation: sigmoid
  init_range: 0.5
  odd: false
  bound_mode: straight_through
  scale_inputs: false
critic:
  capacity: 300
  ald_threshold: 0.001
  forgetting: 1.0
  bounded_forgetting: false
  growth: zero
  bounded_trace: false
  trace_decay: 0.0          # eqs. (15)-(17) as written; Sec. IV-A's "lambda is equal to 0.6" is trace_decay=0.6
  p0: 1.0
  td_mode: bootstrap
  odd: false
  scale_inputs: false
  dictionary: online
  prebuilt_samples: 2000
