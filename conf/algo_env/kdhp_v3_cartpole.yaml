# @package _global_
# algo=kdhp_v3 on cartpole: algo=kdhp's settings here before the actor's gradient bound, frozen.
algo:
  critic:
    trace_decay: 0.8
    forgetting: 0.999
