env:
  name: double_cartpole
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
algo:
  name: lqr
  R: ${env.lqr_R}
kernel:
  name: gaussian
  sigma: 1.8
runs: 1
seed: 0
max_trials: 200
max_total_steps: null
gamma: 0.95
dtype: float64
threads: 1
compile: false
resume: true
log_every: 500
progress: false
checkpoint: false
eval:
  states: 20
  seed: 20140101
  balance_steps: 2000
  batch_runs: 10
  max_wait_s: 60.0
  deploy: null
  validate_impulses:
    rate: 0.5
    std: 0.05
