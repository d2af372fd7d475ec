# @package _global_
# Table V: DHP and KDHP on the double-link pendulum (linear model eq. 34), simulated data, 100 runs each.
#   python scripts/reproduce_paper.py --tables table5        (writes docs/results/table5.md)
#   kdhp-train -m +experiment=table5
defaults:
  - override /env: double_cartpole
  - override /kernel: gaussian
  - _self_

runs: 100
seed: 12000                 # no setting was tuned on 12000-12099 (tuning used 10000-11999)

experiment:
  name: table5
  title: "Table V: DHP and KDHP in 100 runs (double link, simulated data)"
  paper_columns: [trials_min, trials_max, trials_mean, success]
  cells:
    - {name: DHP, overrides: [algo=dhp], paper: {trials_min: 56, trials_max: 143, trials_mean: 95.2, success: 31}}
    - {name: KDHP, overrides: [algo=kdhp], paper: {trials_min: 29, trials_max: 115, trials_mean: 67.5, success: 53}}
    - {name: LQR, overrides: [algo=lqr], paper: {}}

hydra:
  sweeper:
    params:
      algo: dhp,kdhp,lqr
  sweep:
    dir: outputs/paper/table5
    subdir: ${algo.name}
