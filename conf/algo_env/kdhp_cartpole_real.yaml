# @package _global_
# algo=kdhp on the single-link rig: RLS-TD(0.6) without forgetting. On seeds no table uses
# (docs/results/critic_settings_cartpole_real.md and critic_trace.md, 10 runs, seeds 40000-40009): RLS-TD(0.6) 10 of 10, 6.9
# average trials, every test state balanced, median costate slopes 0.90 / 0.78 / 0.80 / 0.78; with
# forgetting 0.999 as well, 9 of 10 (one run's weights became non-finite) and 95% of the test states
# balanced; the single link's RLS-TD(0.8) 9 of 10, 4.4 trials, but 89% of the test states balanced.
algo:
  critic:
    trace_decay: 0.6
    forgetting: 1.0
