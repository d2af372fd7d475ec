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
  actor_lr: 30.0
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
    target_horizon: 10
model:
  name: nominal
runs: 100
seed: 5000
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
experiment:
  name: table3
  title: 'Table III: DHP and KDHP in 100 runs (single link, simulated data)'
  paper_columns:
  - trials_min
  - trials_max
  - trials_mean
  - success
  notes:
  - 'KDHP: our default, `algo=kdhp` (on this plant RLS-TD(0.8) with forgetting 0.999,
    bounded: trace(P) at most P0 per dictionary element, and each run''s actor gradient
    norm bounded at 0.03 with the projected straight-through step, `conf/algo_env/kdhp_cartpole.yaml`);
    "KDHP, without bounded forgetting": the default before, the settings of `algo=kdhp_v4`
    (its runs were made as `algo=kdhp`; the row''s overrides give the same settings);
    "KDHP, learning on to its third success": the default learning on past its first
    successful trial until it has balanced three (`success_trials=3`): its success
    and trials are the first success''s, as the other rows'', its J, balanced and
    costate the final policy''s and critic''s; "KDHP, actor rate 60": the default
    at twice the actor''s rate (`algo.actor_lr=60.0`), measured as a candidate default
    and not chosen (on 200 tuning runs it learned in 198 against 199, at the same
    J: docs/results/critic_trace.md); "KDHP, target through 10 model steps": the default
    with the critic''s target expanded 9 steps through the model under the actor (`algo.critic.target_horizon=10`),
    measured as a candidate (docs/results/critic_trace.md, "The critic''s target expanded
    through the model"); "KDHP, without the actor-step bound": that without the bound
    and the projection, the settings of `algo=kdhp_v3` (its runs were made as `algo=kdhp`,
    the default then; the row''s overrides give the same settings); "KDHP, previous
    default": that with RLS-TD(0.6), the settings of `algo=kdhp_v1` (its runs were
    made as `algo=kdhp algo.critic.trace_decay=0.6`, the same settings under the name
    they had then); "KDHP, earlier default": `algo=kdhp_v0`, the same settings on
    every plant (RLS-TD(0), no forgetting), the default before the per-plant settings.'
  - 'The row "KDHP, without the actor-step bound" has commit 12715aa-dirty: the same
    command, resuming the rows before it, had rewritten their config.yaml files (the
    same settings, in another key order); the code was 12715aa''s.'
  - '"KDHP, LSTD critic": the earlier default with the exact vector LSTD critic (`algo=kdhp_v0
    algo.critic.td_mode=lstd algo.critic.capacity=100`) instead of the bootstrap RLS-TD
    one. With RLS-TD(0.6) and forgetting 0.999 (`algo=kdhp` with the same two overrides)
    the LSTD critic ran at about 3 steps a second for the 100 runs, too slow to finish
    here.'
  cells:
  - name: DHP
    overrides:
    - algo=dhp
    paper:
      trials_min: 10
      trials_max: 44
      trials_mean: 25.3
      success: 67
  - name: KDHP
    overrides:
    - algo=kdhp
    paper:
      trials_min: 5
      trials_max: 29
      trials_mean: 15.9
      success: 93
  - name: KDHP, learning on to its third success
    overrides:
    - algo=kdhp
    - success_trials=3
    paper: {}
  - name: KDHP, actor rate 60
    overrides:
    - algo=kdhp
    - algo.actor_lr=60.0
    paper: {}
  - name: KDHP, target through 10 model steps
    overrides:
    - algo=kdhp
    - algo.critic.target_horizon=10
    paper: {}
  - name: KDHP, without bounded forgetting
    overrides:
    - algo=kdhp
    - algo.critic.bounded_forgetting=false
    paper:
      trials_min: 5
      trials_max: 29
      trials_mean: 15.9
      success: 93
  - name: KDHP, without the actor-step bound
    overrides:
    - algo=kdhp
    - algo.critic.bounded_forgetting=false
    - algo.actor.max_grad_norm=null
    - algo.actor.bound_mode=straight_through
    paper:
      trials_min: 5
      trials_max: 29
      trials_mean: 15.9
      success: 93
  - name: KDHP, previous default
    overrides:
    - algo=kdhp
    - algo.critic.bounded_forgetting=false
    - algo.critic.trace_decay=0.6
    - algo.actor.max_grad_norm=null
    - algo.actor.bound_mode=straight_through
    paper:
      trials_min: 5
      trials_max: 29
      trials_mean: 15.9
      success: 93
  - name: KDHP, earlier default
    overrides:
    - algo=kdhp_v0
    paper:
      trials_min: 5
      trials_max: 29
      trials_mean: 15.9
      success: 93
  - name: KDHP, LSTD critic
    overrides:
    - algo=kdhp_v0
    - algo.critic.td_mode=lstd
    - algo.critic.capacity=100
    paper: {}
  - name: LQR
    overrides:
    - algo=lqr
    paper: {}
