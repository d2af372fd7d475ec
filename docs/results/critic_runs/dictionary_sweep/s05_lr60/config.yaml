env:
  name: cartpole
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
  actor_lr: 60
  critic:
    capacity: 300
    ald_threshold: 0.01
    forgetting: 0.999
    bounded_forgetting: true
    trace_decay: 0.8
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
    dictionary_sweep: 0.5
    target_horizon: 1
model:
  name: nominal
runs: 20
seed: 21000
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
