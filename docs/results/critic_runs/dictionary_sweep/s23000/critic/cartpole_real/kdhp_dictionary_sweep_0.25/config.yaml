env:
  name: cartpole_real
  action_bound: 10.0
  theta_limit_deg: 12.0
  x_limit: 0.5
  max_steps: 10000
  actor_scale:
  - 0.2
  - 0.2
  - 0.05
  - 0.25
  kernel_scale:
  - 0.2
  - 0.2
  - 0.1
  - 0.5
  lqr_R: 1.0e-06
  real:
    mismatch:
      pole_mass: 0.12
      half_length: 0.235
    cart_viscous: 0.5
    cart_coulomb: 0.05
    joint_viscous: 0.05
    joint_coulomb: 0.02
    actuator_tau: 0.01
    action_noise_std: 0.05
    sensor_noise_std:
    - 0.0001
    - 0.0
    - 0.0002
    - 0.0
    angle_resolution: 0.002617993877991494
    position_resolution: 0.0001
    velocity_from_differences: true
    delay: 0
    impulse_rate: 0.1
    impulse_std: 0.05
  estimator:
    kind: null
    process_std: 0.3
    joint_std: 0.0
    measurement_std: null
    actuator_tau: null
kernel:
  name: gaussian
  sigma: 1.8
algo:
  actor:
    hidden: 5
    activation: sigmoid
    init_range: 0.5
    odd: true
    bound_mode: projected
    scale_inputs: true
    lr_warmup: 0
    max_grad_norm: 0.03
    exploration_std: null
    jacobian_at_bound: straight_through
  name: kdhp
  algorithm: kdhp
  actor_lr: 30.0
  critic:
    capacity: 300
    ald_threshold: 0.01
    forgetting: 1.0
    bounded_forgetting: false
    trace_decay: 0.6
    growth: zero
    bounded_trace: false
    p0: 1.0
    td_mode: bootstrap
    odd: false
    scale_inputs: true
    dictionary: online
    prebuilt_samples: 2000
    actor_after: 0
    actor_on_dictionary: 0.0
    dictionary_sweep: 0.25
    target_horizon: 1
model:
  name: nominal
runs: 20
seed: 23000
max_trials: 200
success_trials: 1
max_total_steps: null
shrink: 0.1
gamma: 0.95
dtype: float64
threads: 1
compile: true
resume: true
log_every: 500
logger: csv
progress: false
checkpoint: true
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
