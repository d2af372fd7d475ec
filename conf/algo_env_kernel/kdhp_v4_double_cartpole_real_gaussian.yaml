# @package _global_
# algo=kdhp_v4 with the Gaussian kernel on the double-link rig: the double link's width.
defaults:
  - kdhp_v4_double_cartpole_gaussian
  - _self_
