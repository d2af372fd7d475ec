# @package _global_
# algo=kdhp_v1 on the double-link rig: the double link's settings.
defaults:
  - kdhp_v1_double_cartpole
  - _self_
