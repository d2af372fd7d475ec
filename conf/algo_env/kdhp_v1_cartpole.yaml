# @package _global_
# algo=kdhp_v1 on the single link: RLS-TD(0.6), forgetting 0.999 (algo=kdhp's until RLS-TD(0.8)).
algo:
  critic:
    trace_decay: 0.6
    forgetting: 0.999
