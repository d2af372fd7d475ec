# The double-link pendulum on an emulated rig (torchrl_kdhp/envs/real.py): the learner's model is the
# nominal eq. (34) (env.plant), the world is a hidden true plant behind an imperfect servo and encoders.
# Limits, scales and lqr_R are double_cartpole.yaml's.
# The `real` block is the rig: make_env("double_cartpole_real") and envs.PRESETS read it from here.
# Every key is off when 0 / null / false. Why these values and what nominal LQR does on them: docs/real_plant.md.
defaults:
  - double_cartpole
  - _self_

name: double_cartpole_real  # the plant: cartpole | double_cartpole | cartpole_real | double_cartpole_real (the emulated rigs)
real:
  mismatch:
    A_scale: 1.05           # the pendulum rows of eq. (34)'s continuous A, 5% stiffer (more unstable)
    B_scale: 0.95           # the pendulum rows of B, 5% weaker
  cart_viscous: 0.5         # 1/s
  cart_coulomb: 0.05        # m/s^2
  joint_viscous: 0.05       # 1/s, each joint
  joint_coulomb: 0.02       # rad/s^2, each joint
  actuator_tau: 0.01        # s (bandwidth 16 Hz); null = ideal servo
  action_noise_std: 0.05    # m/s^2 per control period
  sensor_noise_std: [1.0e-4, 2.0e-4, 2.0e-4, 0.0, 0.0, 0.0]   # m, rad, rad, m/s, rad/s, rad/s
  angle_resolution: 0.002617993877991494         # rad per count: 2 pi / 2400
  position_resolution: 1.0e-4                    # m per count
  velocity_from_differences: true
  delay: 0                  # control periods; 1 makes all 10 LQR runs fail (docs/real_plant.md)
  impulse_rate: 0.1         # impulses per s
  impulse_std: 0.05         # rad/s jump of each pole's angular velocity per impulse (std)
# The controller's state estimator (torchrl_kdhp.envs.Estimator; not part of the rig): kind null, the policy and
# the learner see the rig's measurement; kalman, a steady-state Kalman filter's estimate from the encoders'
# positions, the commands sent and the nominal model (the measured velocities unused). Its process noise: the
# error of the cart's realized acceleration per period (process_std, m/s^2; the poles feel it too) and each
# joint's own unmodelled angular acceleration (joint_std, rad/s^2); measurement_std: per measured position
# (cart, then each angle), null = the encoders' quantization and readout noise above; actuator_tau, the servo's
# lag as the controller assumes it (the estimator predicts with the lagged acceleration instead of the command).
estimator:                # the controller's state estimator (torchrl_kdhp.envs.Estimator)
  kind: null                # null: the rig's measurement; kalman: the estimate (algo=kdhp sets it: conf/algo_env/kdhp_double_cartpole_real.yaml)
  process_std: 0.3         # with joint_std 1.0: chosen on KDHP's tuning runs here and on LQR (docs/real_plant.md)
  joint_std: 1.0            # rad/s^2: each joint's own unmodelled angular acceleration per period
  measurement_std: null     # per measured position (cart m, each angle rad); null: the encoders' quantization and noise
  actuator_tau: null        # s: the servo time constant the estimator models (its own servo state, driven by the commands); null: an ideal servo
