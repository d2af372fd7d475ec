# @package _global_
# Table V: DHP and KDHP on the double-link pendulum (linear model eq. 34), simulated data, 100 runs each.
#   python scripts/reproduce_paper.py --tables table5        (writes docs/results/table5.md)
#   kdhp-train -m +experiment=table5
defaults:
  - override /env: double_cartpole
  - override /kernel: gaussian
  - _self_

runs: 100
seed: 12000                 # no setting was tuned on 12000-12099 (tuning used 10000-11999)

experiment:
  name: table5
  title: "Table V: DHP and KDHP in 100 runs (double link, simulated data)"
  paper_columns: [trials_min, trials_max, trials_mean, success]
  notes:
    - "KDHP: our default, `algo=kdhp`: on this plant sigma 3.6, P0 = 100 I, ALD threshold 0.05, RLS-TD(0.8), an odd
      critic (antisymmetrized Gaussian), a 10-unit actor and each run's actor gradient norm bounded at 0.03 with
      the projected straight-through step (`conf/algo_env/kdhp_double_cartpole.yaml`,
      `algo_env_kernel/kdhp_double_cartpole_gaussian.yaml`), chosen on seeds 30000-30079
      (docs/results/critic_trace.md: the bound and the projection 80 of 80 there, against 72 of 80 without them).
      \"KDHP, learning on to its third success\": the default learning on past its first successful trial
      until it has balanced three (`success_trials=3`): its success and trials are the first success's, its J,
      balanced and costate the final policy's and critic's.
      \"KDHP, without the actor-step bound\": the default before (`algo=kdhp_v3`; its runs were made as
      `algo=kdhp`): no bound, the straight-through step and the clamped actor's exact du/dx in the critic's D
      (`algo.actor.jacobian_at_bound=zero`). \"KDHP, straight-through du/dx\": that with the straight-through du/dx
      (the default of cf0db78 for a while, not released). The exact du/dx was chosen on the tuning seeds (72 of 80
      and no run non-finite, against 71 of 80 and 5) before its row here ran: on these seeds it learns in 88 of 100
      runs, none stopped non-finite, and the straight-through variant in 93, 4 of its failures stopped non-finite. \"KDHP, previous default\": that without the odd critic and
      with 5 hidden units, the settings of `algo=kdhp_v2` (its runs were made as `algo=kdhp` under the name they had
      then; the row's overrides give the same settings).
      \"KDHP, the default before\": that with the paper's RLS-TD(0.6), the settings of `algo=kdhp_v1` (made as
      `algo=kdhp` with lambda = 0.6 likewise).
      \"KDHP, earlier default + Table V settings\": `algo=kdhp_v0 kernel.sigma=3.6 algo.critic.p0=100
      algo.critic.ald_threshold=0.05` (RLS-TD(0)), this table's KDHP row before the per-plant defaults. Sigma, P0
      and the threshold were chosen in 31 experiments (about 25 distinct settings) on seeds 11000-11019 (9 of 20
      succeeded there; with the single link's settings 1 of 10: the dictionary fills its 300 slots); RLS-TD(0.6)
      on seeds 30000-30005 (4 of 6 against 3 of 6), RLS-TD(0.8) on seeds 30000-30011 (10 of 12). The runs that fail balance the poles but let the cart drift to
      its limit: their actors' cart-velocity gain has the wrong sign, and the critic's costate is several times
      smaller than the exact one of the linearized closed loop (the costate columns of
      docs/results/critic_settings_double_cartpole.md)."
    - "The row \"KDHP, previous default\" has commit 49aec25-dirty: the same command, resuming the DHP row before it, had rewritten
      that row's config.yaml (the same settings, in another key order); the code was 49aec25's."
    - "DHP row: the single link's settings; none of 12 settings tried on seeds 11000-11004 learned (actor rates
      0.03 to 1, critic rates 0.03 to 0.3, gamma 0.8 to 0.95, a 20-unit critic, a smaller critic init, a tanh
      bound): trials collapse to 4 to 12 steps as the actor's weights diverge."
    - "The paper's Table V says 100 runs, its text 10."
  cells:
    - {name: DHP, overrides: [algo=dhp], paper: {trials_min: 56, trials_max: 143, trials_mean: 95.2, success: 31}}
    - {name: KDHP, overrides: [algo=kdhp], paper: {trials_min: 29, trials_max: 115, trials_mean: 67.5, success: 53}}
    - {name: "KDHP, learning on to its third success", overrides: [algo=kdhp, success_trials=3], paper: {}}
    - {name: "KDHP, without the actor-step bound", overrides: [algo=kdhp, algo.actor.max_grad_norm=null, algo.actor.bound_mode=straight_through, algo.actor.jacobian_at_bound=zero],
       paper: {trials_min: 29, trials_max: 115, trials_mean: 67.5, success: 53}}
    - {name: "KDHP, straight-through du/dx", overrides: [algo=kdhp, algo.actor.jacobian_at_bound=straight_through, algo.actor.max_grad_norm=null, algo.actor.bound_mode=straight_through],
       paper: {trials_min: 29, trials_max: 115, trials_mean: 67.5, success: 53}}
    - {name: "KDHP, previous default", overrides: [algo=kdhp, algo.critic.odd=false, algo.actor.hidden=5, algo.actor.jacobian_at_bound=straight_through, algo.actor.max_grad_norm=null, algo.actor.bound_mode=straight_through],
       paper: {trials_min: 29, trials_max: 115, trials_mean: 67.5, success: 53}}
    - {name: "KDHP, the default before", overrides: [algo=kdhp, algo.critic.trace_decay=0.6, algo.critic.odd=false, algo.actor.hidden=5, algo.actor.jacobian_at_bound=straight_through, algo.actor.max_grad_norm=null, algo.actor.bound_mode=straight_through],
       paper: {trials_min: 29, trials_max: 115, trials_mean: 67.5, success: 53}}
    - {name: "KDHP, earlier default + Table V settings",
       overrides: [algo=kdhp_v0, kernel.sigma=3.6, algo.critic.p0=100.0, algo.critic.ald_threshold=0.05],
       paper: {trials_min: 29, trials_max: 115, trials_mean: 67.5, success: 53}}
    - {name: LQR, overrides: [algo=lqr], paper: {}}

hydra:
  sweeper:
    params:
      algo: dhp,kdhp,lqr     # the previous default's row: kdhp-train +experiment=table5 algo=kdhp algo.critic.odd=false algo.actor.hidden=5; the one before: ... algo.critic.trace_decay=0.6 as well; the earlier row: kdhp-train +experiment=table5 algo=kdhp_v0 kernel.sigma=3.6 ...
  sweep:
    dir: outputs/paper/table5
    subdir: ${algo.name}
