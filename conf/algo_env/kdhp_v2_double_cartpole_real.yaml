# @package _global_
# algo=kdhp_v2 on the double-link rig: its double link's settings.
defaults:
  - kdhp_v2_double_cartpole
  - _self_
