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
  sigma: 2.4
algo:
  actor:
    hidden: 5
    activation: sigmoid
    init_range: 0.5
    odd: true
    bound_mode: straight_through
    scale_inputs: true
    max_grad_norm: null
    exploration_std: null
  name: kdhp_v0
  algorithm: kdhp
  actor_lr: 30.0
  critic:
    capacity: 300
    ald_threshold: 0.01
    forgetting: 1.0
    bounded_forgetting: false
    trace_decay: 0.0
    growth: zero
    bounded_trace: false
    p0: 1.0
    td_mode: bootstrap
    odd: false
    scale_inputs: true
    dictionary: online
    prebuilt_samples: 2000
model:
  name: nominal
runs: 100
seed: 5000
max_trials: 200
max_total_steps: null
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
  check_every: null
  validate_impulses:
    rate: 0.5
    std: 0.05
experiment:
  name: table1
  title: 'Table I: KDHP with the Gaussian kernel, different sigma (single link, simulated
    data)'
  paper_columns:
  - trials_mean
  - success
  - J
  cells:
  - name: sigma = 2.7
    overrides:
    - kernel.sigma=2.7
    paper:
      trials_mean: 37.1
      success: 12
      J: 12.745
  - name: sigma = 2.4
    overrides:
    - kernel.sigma=2.4
    paper:
      trials_mean: 25.7
      success: 41
      J: 7.397
  - name: sigma = 2.1
    overrides:
    - kernel.sigma=2.1
    paper:
      trials_mean: 22.4
      success: 75
      J: 5.214
  - name: sigma = 1.8
    overrides:
    - kernel.sigma=1.8
    paper:
      trials_mean: 15.9
      success: 93
      J: 4.548
  - name: sigma = 1.5
    overrides:
    - kernel.sigma=1.5
    paper:
      trials_mean: 17.1
      success: 90
      J: 4.801
  - name: sigma = 1.2
    overrides:
    - kernel.sigma=1.2
    paper:
      trials_mean: 17.8
      success: 84
      J: 5.069
  - name: sigma = 0.9
    overrides:
    - kernel.sigma=0.9
    paper:
      trials_mean: 19.5
      success: 86
      J: 5.281
