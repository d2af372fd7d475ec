# @package _global_
# algo=kdhp_v4 on the double-link rig: its double link's settings, on the Kalman estimate.
defaults:
  - kdhp_v4_double_cartpole
  - _self_

env:
  estimator:
    kind: kalman
