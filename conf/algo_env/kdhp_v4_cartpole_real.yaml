# @package _global_
# algo=kdhp_v4 on cartpole_real: algo=kdhp's settings here (no forgetting, so nothing to bound), frozen.
algo:
  critic:
    trace_decay: 0.6
    forgetting: 1.0
  actor:
    bound_mode: projected
    max_grad_norm: 0.03
env:
  estimator:
    kind: kalman
