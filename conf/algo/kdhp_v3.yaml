# KDHP with the per-plant defaults of before the actor's gradient bound (algo_env/kdhp_v3_<env>.yaml, and on the
# double link before the projected straight-through step). algo=kdhp is today's.
defaults:
  - kdhp
  - _self_

name: kdhp_v3               # this config's name (the run directory's prefix)
