# @package _global_
# algo=kdhp_v2 on cartpole_real: algo=kdhp's settings here (algo_env/kdhp_cartpole_real.yaml), frozen.
algo:
  critic:
    trace_decay: 0.6
    forgetting: 1.0
