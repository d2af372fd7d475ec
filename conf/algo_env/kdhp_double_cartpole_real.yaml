# @package _global_
# algo=kdhp on the double-link rig: the double link's settings before its odd critic, 10-unit actor and exact du/dx (the same
# as algo=kdhp_v2 here). No setting tried learns on this rig; with the odd critic and the 10-unit actor 16 of 20
# tuning runs (seeds 46000-46019) stopped with non-finite weights, against 6 without them
# (docs/results/critic_trace.md, "The critic's and the actor's structure on the double link").
algo:
  critic:
    p0: 100.0
    ald_threshold: 0.05
    trace_decay: 0.8
