# @package _global_
# algo=kdhp on the single-link rig: RLS-TD(0.6) as in simulation, without forgetting. On seeds no table uses
# (docs/results/critic_settings_cartpole_real.md, 10 runs): RLS-TD(0.6) alone 10 of 10, 6.9 average trials,
# every test state balanced, median costate slopes 0.90 / 0.78 / 0.80 / 0.78; with forgetting 0.999 as
# well, 9 of 10 (one run's weights became non-finite) and 95% of the test states balanced.
defaults:
  - kdhp_cartpole
  - _self_

algo:
  critic:
    forgetting: 1.0
