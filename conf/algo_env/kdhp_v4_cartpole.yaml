# @package _global_
# algo=kdhp_v4 on cartpole: algo=kdhp's settings here before the bounded forgetting, frozen.
algo:
  critic:
    trace_decay: 0.8
    forgetting: 0.999
  actor:
    bound_mode: projected
    max_grad_norm: 0.03
