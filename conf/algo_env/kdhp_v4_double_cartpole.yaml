# @package _global_
# algo=kdhp_v4 on the double link: algo=kdhp's settings here (no forgetting, so nothing to bound), frozen.
algo:
  critic:
    p0: 100.0
    ald_threshold: 0.05
    trace_decay: 0.8
    odd: true
  actor:
    hidden: 10
    bound_mode: projected
    jacobian_at_bound: straight_through
    max_grad_norm: 0.03
