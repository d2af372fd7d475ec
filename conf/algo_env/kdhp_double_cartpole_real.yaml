# @package _global_
# algo=kdhp on the double-link rig: the double link's settings (kdhp_double_cartpole.yaml).
defaults:
  - kdhp_double_cartpole
  - _self_
