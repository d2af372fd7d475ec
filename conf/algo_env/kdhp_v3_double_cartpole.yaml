# @package _global_
# algo=kdhp_v3 on the double link: algo=kdhp's settings here before the actor's gradient bound and the projected
# straight-through step, frozen.
algo:
  critic:
    p0: 100.0
    ald_threshold: 0.05
    trace_decay: 0.8
    odd: true
  actor:
    hidden: 10
    jacobian_at_bound: zero
