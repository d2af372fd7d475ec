# KDHP with the per-plant defaults of before the odd critic, the 10-unit actor and the exact du/dx on the double link
# (algo_env/kdhp_v2_<env>.yaml: on the other plants the same as algo=kdhp). algo=kdhp is today's.
defaults:
  - kdhp
  - _self_

name: kdhp_v2               # this config's name (the run directory's prefix)
