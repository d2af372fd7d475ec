# KDHP with the per-plant defaults of before RLS-TD(0.8) on the single link (the paper's lambda = 0.6 on
# every plant): algo_env/kdhp_v1_<env>.yaml. algo=kdhp is today's (algo_env/kdhp_<env>.yaml).
defaults:
  - kdhp
  - _self_

name: kdhp_v1               # this config's name (the run directory's prefix)
