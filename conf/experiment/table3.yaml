# @package _global_
# Table III: MLP DHP and KDHP, single link, simulated data, 100 runs each.
#   python scripts/reproduce_paper.py --tables table3        (writes docs/results/table3.md)
#   kdhp-train -m +experiment=table3
defaults:
  - override /env: cartpole
  - override /kernel: gaussian
  - _self_

runs: 100
seed: 5000

experiment:
  name: table3
  title: "Table III: DHP and KDHP in 100 runs (single link, simulated data)"
  paper_columns: [trials_min, trials_max, trials_mean, success]
  notes:
    - "KDHP: our default, `algo=kdhp` (on this plant RLS-TD(0.8) with forgetting 0.999, bounded: trace(P) at most
      P0 per dictionary element, and each run's actor gradient norm bounded at 0.03 with the projected
      straight-through step, `conf/algo_env/kdhp_cartpole.yaml`); \"KDHP, without bounded forgetting\": the
      default before, the settings of `algo=kdhp_v4` (its runs were made as `algo=kdhp`; the row's overrides give
      the same settings); \"KDHP, learning on to its third success\": the default learning on past its first
      successful trial until it has balanced three (`success_trials=3`): its success and trials are the first
      success's, as the other rows', its J, balanced and costate the final policy's and critic's; \"KDHP, actor
      rate 60\": the default at twice the actor's rate (`algo.actor_lr=60.0`), measured as a candidate default and
      not chosen (on 200 tuning runs it learned in 198 against 199, at the same J: docs/results/critic_trace.md);
      \"KDHP, target through 10 model steps\": the default with the critic's target expanded 9 steps through the
      model under the actor (`algo.critic.target_horizon=10`), measured as a candidate (docs/results/critic_trace.md,
      \"The critic's target expanded through the model\");
      \"KDHP, without the actor-step bound\": that without the bound and the projection, the settings of
      `algo=kdhp_v3` (its runs were made as `algo=kdhp`, the default then; the row's overrides give the same
      settings); \"KDHP, previous default\": that with RLS-TD(0.6), the
      settings of `algo=kdhp_v1` (its runs were made as `algo=kdhp algo.critic.trace_decay=0.6`, the same
      settings under the name they had then); \"KDHP, earlier default\": `algo=kdhp_v0`, the same settings on
      every plant (RLS-TD(0), no forgetting), the default before the per-plant settings."
    - "The row \"KDHP, without the actor-step bound\" has commit 12715aa-dirty: the same command, resuming the rows before it, had rewritten
      their config.yaml files (the same settings, in another key order); the code was 12715aa's."
    - "\"KDHP, LSTD critic\": the earlier default with the exact vector LSTD critic (`algo=kdhp_v0
      algo.critic.td_mode=lstd algo.critic.capacity=100`) instead of the bootstrap RLS-TD one. With RLS-TD(0.6)
      and forgetting 0.999 (`algo=kdhp` with the same two overrides) the LSTD critic ran at about 3 steps a
      second for the 100 runs, too slow to finish here."
  cells:
    - {name: DHP, overrides: [algo=dhp], paper: {trials_min: 10, trials_max: 44, trials_mean: 25.3, success: 67}}
    - {name: KDHP, overrides: [algo=kdhp], paper: {trials_min: 5, trials_max: 29, trials_mean: 15.9, success: 93}}
    - {name: "KDHP, learning on to its third success", overrides: [algo=kdhp, success_trials=3], paper: {}}
    - {name: "KDHP, actor rate 60", overrides: [algo=kdhp, algo.actor_lr=60.0], paper: {}}
    - {name: "KDHP, target through 10 model steps", overrides: [algo=kdhp, algo.critic.target_horizon=10], paper: {}}
    - {name: "KDHP, without bounded forgetting", overrides: [algo=kdhp, algo.critic.bounded_forgetting=false], paper: {trials_min: 5, trials_max: 29, trials_mean: 15.9, success: 93}}
    - {name: "KDHP, without the actor-step bound", overrides: [algo=kdhp, algo.critic.bounded_forgetting=false, algo.actor.max_grad_norm=null, algo.actor.bound_mode=straight_through], paper: {trials_min: 5, trials_max: 29, trials_mean: 15.9, success: 93}}
    - {name: "KDHP, previous default", overrides: [algo=kdhp, algo.critic.bounded_forgetting=false, algo.critic.trace_decay=0.6, algo.actor.max_grad_norm=null, algo.actor.bound_mode=straight_through], paper: {trials_min: 5, trials_max: 29, trials_mean: 15.9, success: 93}}
    - {name: "KDHP, earlier default", overrides: [algo=kdhp_v0], paper: {trials_min: 5, trials_max: 29, trials_mean: 15.9, success: 93}}
    - {name: "KDHP, LSTD critic", overrides: [algo=kdhp_v0, algo.critic.td_mode=lstd, algo.critic.capacity=100], paper: {}}
    - {name: LQR, overrides: [algo=lqr], paper: {}}

hydra:
  sweeper:
    params:
      algo: dhp,kdhp,kdhp_v0,lqr    # the LSTD row: kdhp-train +experiment=table3 algo=kdhp_v0 algo.critic.td_mode=lstd algo.critic.capacity=100; the previous default's: ... algo=kdhp algo.critic.trace_decay=0.6
  sweep:
    dir: outputs/paper/table3
    subdir: ${algo.name}
