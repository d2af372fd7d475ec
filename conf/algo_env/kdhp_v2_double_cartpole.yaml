# @package _global_
# algo=kdhp_v2 on the double link: algo=kdhp's settings before the odd critic, the 10-unit actor and the exact du/dx.
algo:
  critic:
    p0: 100.0
    ald_threshold: 0.05
    trace_decay: 0.8
