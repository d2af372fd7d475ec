# @package _global_
# algo=kdhp on the double-link rig: the double link's settings (kdhp_double_cartpole.yaml), on a Kalman estimate
# of the state (env.estimator, torchrl_kdhp.envs.Estimator; process_std 0.3 and joint_std 1.0 in
# conf/env/double_cartpole_real.yaml). On the rig's measurement nothing tried learns here: with these settings
# none of 40 tuning runs (seeds 46000-46039), because of the encoders' finite-difference velocities and the servo's
# lag (docs/real_plant.md, "What stops KDHP learning on the double-link rig"). On the estimate 27 of 40 learned,
# with process_std 0.3 and joint_std 0 or 1.0 alike (24 with 1.0 and 0, 25 with 1.0 and 1.0, 23 with 3.0 and 0);
# joint_std 1.0 keeps nominal LQR's transients on the estimate as on the measurement (docs/real_plant.md).
# env.estimator.kind=null gives the rig's measurement. With the double link's bounded, projected actor step
# (since it became the double link's default) 40 of the 40 tuning runs learn on the estimate, 15.8 and 18.2
# trials on the two sets of 20, against 27 of 40 without it (algo=kdhp_v3) and 38 of 40 with the bound alone
# (docs/results/critic_trace.md, "A bound on each run's actor step").
defaults:
  - kdhp_double_cartpole
  - _self_

env:
  estimator:
    kind: kalman
