# @package _global_
# Table II: KDHP with the sigmoid kernel over the paper's seven (k, theta) cells, single link, 100 runs each.
#   python scripts/reproduce_paper.py --tables table2        (writes docs/results/table2.md)
# The cells are not a grid, so there is no Hydra sweep here; one cell by hand: kdhp-train +experiment=table2
# kernel.k=1 kernel.theta=0.5.
defaults:
  - override /env: cartpole
  - override /algo: kdhp_v0       # our settings before the per-plant defaults (its runs were made with them)
  - override /kernel: sigmoid
  - _self_

runs: 100
seed: 5000

experiment:
  name: table2
  title: "Table II: KDHP with the sigmoid kernel, different (k, theta) (single link, simulated data)"
  paper_columns: [trials_mean, success, J]
  cells:
    - {name: "k = 0.5, theta = 0.5", overrides: [kernel.k=0.5, kernel.theta=0.5], paper: {trials_mean: 62.4, success: 22, J: 11.483}}
    - {name: "k = 0.5, theta = 1", overrides: [kernel.k=0.5, kernel.theta=1.0], paper: {trials_mean: 55.7, success: 34, J: 9.827}}
    - {name: "k = 1, theta = 0.5", overrides: [kernel.k=1.0, kernel.theta=0.5], paper: {trials_mean: 36.1, success: 52, J: 7.688}}
    - {name: "k = 1, theta = 1", overrides: [kernel.k=1.0, kernel.theta=1.0], paper: {trials_mean: 45.5, success: 45, J: 7.894}}
    - {name: "k = 2, theta = 0.5", overrides: [kernel.k=2.0, kernel.theta=0.5], paper: {trials_mean: 19.3, success: 82, J: 5.104}}
    - {name: "k = 2, theta = 1.5", overrides: [kernel.k=2.0, kernel.theta=1.5], paper: {trials_mean: 23.9, success: 61, J: 6.217}}
    - {name: "k = 2, theta = 2", overrides: [kernel.k=2.0, kernel.theta=2.0], paper: {trials_mean: 31.3, success: 47, J: 7.300}}

hydra:
  run:
    dir: outputs/paper/table2/k_${kernel.k}_theta_${kernel.theta}
