# @package _global_
# Table IV: DHP and KDHP learning online on the emulated real plant (scheme 2), single link.
# The paper ran 10 runs; we run 100 and report the first 10 (the paper's count) beside all 100.
#   python scripts/reproduce_paper.py --tables table4        (writes docs/results/table4.md)
#   kdhp-train -m +experiment=table4
defaults:
  - override /env: cartpole_real
  - override /kernel: gaussian
  - _self_

runs: 100
seed: 8000                  # runs 8000-8009 are README's scheme-2 runs

experiment:
  name: table4
  title: "Table IV: DHP and KDHP learning online on the emulated real plant (single link, scheme 2)"
  paper_columns: [trials_min, trials_max, trials_mean, success]
  subsets: [10, 100]        # report the first 10 runs (the paper's count) and all 100
  notes:
    - "Scheme 2: every run learns online on the emulated rig (`env=cartpole_real`, docs/real_plant.md) and its
      frozen policy is tested on the rig. The rig's runs depend on their batch through the encoders'
      quantization (README), so the first 10 of these runs are not a 10-run experiment's."
    - "KDHP: our default, `algo=kdhp` (on this rig RLS-TD(0.6) on a Kalman estimate of the state,
      `env.estimator.kind=kalman`, and each run's actor gradient norm bounded at 0.03 with the projected
      straight-through step: `conf/algo_env/kdhp_cartpole_real.yaml`, docs/real_plant.md); \"KDHP, learning on
      to its third success\": the default learning on past its first successful trial until it has balanced three
      (`success_trials=3`): its success and trials are the first success's, its J, balanced and costate the final
      policy's and critic's; \"KDHP, without the
      actor-step bound\": the same without the bound and the projection (`algo=kdhp_v3`; its runs were made as
      `algo=kdhp`, the default then); \"KDHP, on the rig's measurement\": that without the estimator
      (`env.estimator.kind=null`), the default before it;
      \"KDHP, earlier default\": `algo=kdhp_v0` (RLS-TD(0), the same settings on every plant, on the
      measurement). \"DHP, on a Kalman estimate\" and \"LQR, on a Kalman estimate\": those rows with the same
      estimator (`env.estimator.kind=kalman`; DHP and LQR default to the rig's measurement)."
    - "The estimator's rows (and the KDHP row, now on it) ran on cd1c4fb, KDHP's and LQR's with README.md and
      docs/ uncommitted (cd1c4fb-dirty; the code was cd1c4fb's). DHP on the estimate: 3 of its 51 successful
      runs' frozen policies cost 9 to 30 (under the 1e6 x LQR bound that counts a policy as diverged) and make
      its mean J; its median J is 0.02088 (J / J_lqr 1.08)."
    - "The KDHP row (the actor-step bound) has commit 6ede327-dirty: scripts/ablation.py was being edited while it
      ran; the library's code and configs were 6ede327's."
  cells:
    - {name: DHP, overrides: [algo=dhp], paper: {trials_min: 46, trials_max: 82, trials_mean: 61.8, success: 40}}
    - {name: "DHP, on a Kalman estimate", overrides: [algo=dhp, env.estimator.kind=kalman],
       paper: {trials_min: 46, trials_max: 82, trials_mean: 61.8, success: 40}}
    - {name: KDHP, overrides: [algo=kdhp], paper: {trials_min: 31, trials_max: 68, trials_mean: 44.3, success: 70}}
    - {name: "KDHP, learning on to its third success", overrides: [algo=kdhp, success_trials=3], paper: {}}
    - {name: "KDHP, without the actor-step bound", overrides: [algo=kdhp, algo.actor.max_grad_norm=null, algo.actor.bound_mode=straight_through],
       paper: {trials_min: 31, trials_max: 68, trials_mean: 44.3, success: 70}}
    - {name: "KDHP, on the rig's measurement", overrides: [algo=kdhp, env.estimator.kind=null, algo.actor.max_grad_norm=null, algo.actor.bound_mode=straight_through],
       paper: {trials_min: 31, trials_max: 68, trials_mean: 44.3, success: 70}}
    - {name: "KDHP, earlier default", overrides: [algo=kdhp_v0], paper: {trials_min: 31, trials_max: 68, trials_mean: 44.3, success: 70}}
    - {name: LQR, overrides: [algo=lqr], paper: {}}
    - {name: "LQR, on a Kalman estimate", overrides: [algo=lqr, env.estimator.kind=kalman], paper: {}}

hydra:
  sweeper:
    params:
      algo: dhp,kdhp,kdhp_v0,lqr
  sweep:
    dir: outputs/paper/table4
    subdir: ${algo.name}
