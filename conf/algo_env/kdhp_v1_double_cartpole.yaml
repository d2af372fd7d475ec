# @package _global_
# algo=kdhp_v1 on the double link: P0 = 100 I, ALD threshold 0.05, RLS-TD(0.6) (the Gaussian's width in
# algo_env_kernel/kdhp_v1_double_cartpole_gaussian.yaml).
algo:
  critic:
    p0: 100.0
    ald_threshold: 0.05
    trace_decay: 0.6
