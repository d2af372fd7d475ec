env:
  name: double_cartpole_real
  action_bound: 10.0
  theta_limit_deg: 12.0
  x_limit: 0.5
  max_steps: 10000
  actor_scale:
  - 0.2
  - 0.05
  - 0.05
  - 0.2
  - 0.5
  - 0.5
  kernel_scale:
  - 0.2
  - 0.05
  - 0.05
  - 0.2
  - 0.5
  - 0.5
  lqr_R: 0.001
  real:
    mismatch:
      A_scale: 1.05
      B_scale: 0.95
    cart_viscous: 0.5
    cart_coulomb: 0.05
    joint_viscous: 0.05
    joint_coulomb: 0.02
    actuator_tau: 0.01
    action_noise_std: 0.05
    sensor_noise_std:
    - 0.0001
    - 0.0002
    - 0.0002
    - 0.0
    - 0.0
    - 0.0
    angle_resolution: 0.002617993877991494
    position_resolution: 0.0001
    velocity_from_differences: true
    delay: 0
    impulse_rate: 0.1
    impulse_std: 0.05
  estimator:
    kind: kalman
    process_std: 0.3
    joint_std: 1.0
    measurement_std: null
kernel:
  name: gaussian
  sigma: 1.8
algo:
  step_budget: 60000
  eval_every: 1000
  stop_on_success: true
  gamma: 0.99
  alive_bonus: 1.0
  reward_scale: 1.0
  episode_steps: 1000
  init_random_frames: 1000
  frames_per_batch: 50
  updates_per_step: 1
  batch_size: 256
  buffer_size: 100000
  hidden: 64
  layers: 2
  scale_inputs: false
  lr_actor: 0.0003
  lr_critic: 0.0003
  tau: 0.005
  name: sac
  algorithm: sac
  lr_alpha: 0.0003
  alpha_init: 1.0
model:
  name: nominal
runs: 1
seed: 2
max_trials: 200
max_total_steps: null
shrink: 0.1
gamma: 0.95
dtype: float64
threads: 1
compile: false
resume: true
log_every: 500
logger: csv
progress: false
checkpoint: false
eval:
  states: 20
  seed: 20140101
  balance_steps: 2000
  batch_runs: 10
  max_wait_s: 60.0
  deploy: null
  deploy_estimator: null
  check_every: null
  validate_impulses:
    rate: 0.5
    std: 0.05
