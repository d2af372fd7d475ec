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
kernel:
  name: gaussian
  sigma: 3.6
algo:
  actor:
    hidden: 5
    activation: sigmoid
    init_range: 0.5
    odd: true
    bound_mode: straight_through
    scale_inputs: true
  name: kdhp
  algorithm: kdhp
  actor_lr: 30.0
  critic:
    capacity: 300
    ald_threshold: 0.05
    forgetting: 1.0
    bounded_forgetting: false
    trace_decay: 0.8
    growth: zero
    bounded_trace: false
    p0: 100.0
    td_mode: bootstrap
    odd: false
    scale_inputs: true
    dictionary: online
    prebuilt_samples: 2000
runs: 100
seed: 12000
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
  name: table5
  title: 'Table V: DHP and KDHP in 100 runs (double link, simulated data)'
  paper_columns:
  - trials_min
  - trials_max
  - trials_mean
  - success
  notes:
  - 'KDHP: our default, `algo=kdhp`: on this plant sigma 3.6, P0 = 100 I, ALD threshold
    0.05 and RLS-TD(0.8) (`conf/algo_env/kdhp_double_cartpole.yaml`, `algo_env_kernel/kdhp_double_cartpole_gaussian.yaml`).
    "KDHP, previous default": the same with the paper''s RLS-TD(0.6), the settings
    of `algo=kdhp_v1` (its runs were made as `algo=kdhp`, then with lambda = 0.6,
    under the name they had then; the row''s overrides `algo=kdhp algo.critic.trace_decay=0.6`
    give the same settings). "KDHP, earlier default + Table V settings": `algo=kdhp_v0
    kernel.sigma=3.6 algo.critic.p0=100 algo.critic.ald_threshold=0.05` (RLS-TD(0)),
    this table''s KDHP row before the per-plant defaults. Sigma, P0 and the threshold
    were chosen in 31 experiments (about 25 distinct settings) on seeds 11000-11019
    (9 of 20 succeeded there; with the single link''s settings 1 of 10: the dictionary
    fills its 300 slots); RLS-TD(0.6) on seeds 30000-30005 (4 of 6 against 3 of 6),
    RLS-TD(0.8) on seeds 30000-30011 (10 of 12). The runs that fail balance the poles
    but let the cart drift to its limit: their actors'' cart-velocity gain has the
    wrong sign, and the critic''s costate is several times smaller than the exact
    one of the linearized closed loop (the costate columns of docs/results/critic_settings_double_cartpole.md).'
  - 'DHP row: the single link''s settings; none of 12 settings tried on seeds 11000-11004
    learned (actor rates 0.03 to 1, critic rates 0.03 to 0.3, gamma 0.8 to 0.95, a
    20-unit critic, a smaller critic init, a tanh bound): trials collapse to 4 to
    12 steps as the actor''s weights diverge.'
  - The paper's Table V says 100 runs, its text 10.
  cells:
  - name: DHP
    overrides:
    - algo=dhp
    paper:
      trials_min: 56
      trials_max: 143
      trials_mean: 95.2
      success: 31
  - name: KDHP
    overrides:
    - algo=kdhp
    paper:
      trials_min: 29
      trials_max: 115
      trials_mean: 67.5
      success: 53
  - name: KDHP, previous default
    overrides:
    - algo=kdhp
    - algo.critic.trace_decay=0.6
    paper:
      trials_min: 29
      trials_max: 115
      trials_mean: 67.5
      success: 53
  - name: KDHP, earlier default + Table V settings
    overrides:
    - algo=kdhp_v0
    - kernel.sigma=3.6
    - algo.critic.p0=100.0
    - algo.critic.ald_threshold=0.05
    paper:
      trials_min: 29
      trials_max: 115
      trials_mean: 67.5
      success: 53
  - name: LQR
    overrides:
    - algo=lqr
    paper: {}
