# @package _global_
# algo=kdhp_v1 on the single-link rig: RLS-TD(0.6), no forgetting.
algo:
  critic:
    trace_decay: 0.6
    forgetting: 1.0
