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
  name: sigmoid
  k: 2.0
  theta: 0.5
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
  name: table2
  title: 'Table II: KDHP with the sigmoid kernel, different (k, theta) (single link,
    simulated data)'
  paper_columns:
  - trials_mean
  - success
  - J
  cells:
  - name: k = 0.5, theta = 0.5
    overrides:
    - kernel.k=0.5
    - kernel.theta=0.5
    paper:
      trials_mean: 62.4
      success: 22
      J: 11.483
  - name: k = 0.5, theta = 1
    overrides:
    - kernel.k=0.5
    - kernel.theta=1.0
    paper:
      trials_mean: 55.7
      success: 34
      J: 9.827
  - name: k = 1, theta = 0.5
    overrides:
    - kernel.k=1.0
    - kernel.theta=0.5
    paper:
      trials_mean: 36.1
      success: 52
      J: 7.688
  - name: k = 1, theta = 1
    overrides:
    - kernel.k=1.0
    - kernel.theta=1.0
    paper:
      trials_mean: 45.5
      success: 45
      J: 7.894
  - name: k = 2, theta = 0.5
    overrides:
    - kernel.k=2.0
    - kernel.theta=0.5
    paper:
      trials_mean: 19.3
      success: 82
      J: 5.104
  - name: k = 2, theta = 1.5
    overrides:
    - kernel.k=2.0
    - kernel.theta=1.5
    paper:
      trials_mean: 23.9
      success: 61
      J: 6.217
  - name: k = 2, theta = 2
    overrides:
    - kernel.k=2.0
    - kernel.theta=2.0
    paper:
      trials_mean: 31.3
      success: 47
      J: 7.3
