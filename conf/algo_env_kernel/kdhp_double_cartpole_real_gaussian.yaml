# @package _global_
# algo=kdhp with the Gaussian kernel on the double-link rig: the double link's width.
defaults:
  - kdhp_double_cartpole_gaussian
  - _self_
