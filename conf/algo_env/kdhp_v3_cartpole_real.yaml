# @package _global_
# algo=kdhp_v3 on cartpole_real: algo=kdhp's settings here before the actor's gradient bound, frozen.
algo:
  critic:
    trace_decay: 0.6
    forgetting: 1.0
env:
  estimator:
    kind: kalman
