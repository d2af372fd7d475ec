# KDHP with the per-plant defaults of before the single link's bounded forgetting (algo_env/kdhp_v4_<env>.yaml;
# the other plants' are today's). algo=kdhp is today's.
defaults:
  - kdhp
  - _self_

name: kdhp_v4               # this config's name (the run directory's prefix)
