# @package _global_
# algo=kdhp on the double-link rig: the double link's settings (kdhp_double_cartpole.yaml). No setting tried
# learns on this rig. On its 20 tuning runs (seeds 46000-46019) with these settings none learned and none stopped
# with non-finite weights; without the exact du/dx (the odd critic and the 10-unit actor alone) 16 of 20 stopped
# non-finite, with the previous default (algo=kdhp_v2) 6 of 20 (docs/results/critic_trace.md, "The critic's and
# the actor's structure on the double link").
defaults:
  - kdhp_double_cartpole
  - _self_
