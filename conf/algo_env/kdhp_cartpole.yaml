# @package _global_
# algo=kdhp on the single link: RLS-TD(lambda) with the paper's lambda = 0.6 (Sec. IV-A) and forgetting 0.999.
# Hydra picks this file for algo=kdhp env=cartpole (config.yaml's `optional algo_env: ${algo}_${env}`);
# command-line overrides still win. Chosen on seeds no table uses (docs/results/critic_settings_cartpole*.md):
# against RLS-TD(0) without forgetting, 6.0 average trials instead of 12.7 in 20 runs, J / J_lqr 1.050
# instead of 1.072, and a costate closer to the exact one (median slopes 0.72 / 0.56 / 0.64 / 0.53 against
# 0.44 / 0.28 / 0.33 / 0.25).
algo:
  critic:
    trace_decay: 0.6
    forgetting: 0.999
