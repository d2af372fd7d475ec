# KDHP with our defaults before they were chosen per plant: the same settings on every plant (RLS-TD(0),
# no forgetting, sigma 1.8). algo=kdhp is these plus the per-plant settings of algo_env/kdhp_<env>.yaml
# (which apply to the choice algo=kdhp only).
defaults:
  - kdhp
  - _self_

name: kdhp_v0               # this config's name (the run directory's prefix)
