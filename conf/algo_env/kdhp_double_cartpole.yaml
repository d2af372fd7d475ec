# @package _global_
# algo=kdhp on the double link: a looser RLS prior, a sparser dictionary and RLS-TD(0.6); with the Gaussian
# kernel also a wider one (algo_env_kernel/kdhp_double_cartpole_gaussian.yaml).
# Sigma, p0 and the ALD threshold were chosen on seeds 11000-11019 (9 of 20 succeeded, against 1 of 10 with
# the single link's settings; docs/results/double_link_tuning.md), RLS-TD(0.6) on seeds 30000-30005
# (docs/results/critic_settings_double_cartpole.md: 4 of 6 in 52.5 average trials, against 3 of 6 in 93.3
# without it).
algo:
  critic:
    p0: 100.0
    ald_threshold: 0.05
    trace_decay: 0.6
