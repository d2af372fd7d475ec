# @package _global_
# algo=kdhp on the single-link rig: RLS-TD(0.6) without forgetting, on a Kalman estimate of the state.
# RLS-TD(0.6): on seeds no table uses (docs/results/critic_settings_cartpole_real.md and critic_trace.md, 10
# runs, seeds 40000-40009): RLS-TD(0.6) 10 of 10, 6.9 average trials, every test state balanced, median costate
# slopes 0.90 / 0.78 / 0.80 / 0.78; with forgetting 0.999 as well, 9 of 10 (one run's weights became non-finite)
# and 95% of the test states balanced; the single link's RLS-TD(0.8) 9 of 10, 4.4 trials, but 89% of the test
# states balanced.
# The estimator (env.estimator, torchrl_kdhp.envs.Estimator): on 40 tuning runs (seeds 40000-40039,
# docs/real_plant.md, "The controller's state estimator") every run learned with it and without; the frozen
# policies kept 99.5% of the test states balanced with process_std 0.3 (J / J_lqr 1.043 and 1.052 on the two
# sets of 20), against 87% on the rig's measurement (2.004 and 1.214); process_std 0.1 kept 90% (both sets), 1.0
# 89% (seeds 40000-40019).
# env.estimator.kind=null gives the rig's measurement.
# Since then the bounded, projected actor step of the other plants (each run's actor gradient norm at most 0.03):
# on the 40 tuning runs (40000-40039) it changes nothing measured here (40 of 40, 7.2 and 7.5 trials with it and
# without it, algo=kdhp_v3; docs/results/critic_trace.md, "A bound on each run's actor step").
algo:
  critic:
    trace_decay: 0.6
    forgetting: 1.0
  actor:
    bound_mode: projected
    max_grad_norm: 0.03
env:
  estimator:
    kind: kalman            # process_std 0.3: conf/env/cartpole_real.yaml
