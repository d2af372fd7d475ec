# @package _global_
# algo=kdhp_v2 on cartpole: algo=kdhp's settings here (algo_env/kdhp_cartpole.yaml), frozen.
algo:
  critic:
    trace_decay: 0.8
    forgetting: 0.999
