# @package _global_
# algo=kdhp on the double-link rig: the double link's settings (kdhp_double_cartpole.yaml), on a Kalman estimate
# of the state (env.estimator, torchrl_kdhp.envs.Estimator; process_std 0.3 and joint_std 1.0 in
# conf/env/double_cartpole_real.yaml). On the rig's measurement nothing tried learns here: with these settings
# none of 40 tuning runs (seeds 46000-46039), because of the encoders' finite-difference velocities and the servo's
# lag (docs/real_plant.md, "What stops KDHP learning on the double-link rig"). On the estimate 27 of 40 learned,
# with process_std 0.3 and joint_std 0 or 1.0 alike (24 with 1.0 and 0, 25 with 1.0 and 1.0, 23 with 3.0 and 0);
# joint_std 1.0 keeps nominal LQR's transients on the estimate as on the measurement (docs/real_plant.md).
# env.estimator.kind=null gives the previous default (the rig's measurement).
defaults:
  - kdhp_double_cartpole
  - _self_

env:
  estimator:
    kind: kalman
