# @package _global_
# Table I: KDHP with the Gaussian kernel, sigma from 0.9 to 2.7, single link, simulated data, 100 runs each.
#   python scripts/reproduce_paper.py --tables table1        (writes docs/results/table1.md)
#   kdhp-train -m +experiment=table1                          (the same cells as a Hydra multirun)
# Our kernel sees states divided by env.kernel_scale, so sigma is in those units, not the paper's raw ones.
defaults:
  - override /env: cartpole
  - override /algo: kdhp_v0       # our settings before the per-plant defaults (its runs were made with them)
  - override /kernel: gaussian
  - _self_

runs: 100
seed: 5000                  # runs 5000-5099: the same seeds in every cell (and in Table III)

experiment:
  name: table1
  title: "Table I: KDHP with the Gaussian kernel, different sigma (single link, simulated data)"
  paper_columns: [trials_mean, success, J]   # the paper's J is on its own scale (see the table's notes)
  cells:
    - {name: "sigma = 2.7", overrides: [kernel.sigma=2.7], paper: {trials_mean: 37.1, success: 12, J: 12.745}}
    - {name: "sigma = 2.4", overrides: [kernel.sigma=2.4], paper: {trials_mean: 25.7, success: 41, J: 7.397}}
    - {name: "sigma = 2.1", overrides: [kernel.sigma=2.1], paper: {trials_mean: 22.4, success: 75, J: 5.214}}
    - {name: "sigma = 1.8", overrides: [kernel.sigma=1.8], paper: {trials_mean: 15.9, success: 93, J: 4.548}}
    - {name: "sigma = 1.5", overrides: [kernel.sigma=1.5], paper: {trials_mean: 17.1, success: 90, J: 4.801}}
    - {name: "sigma = 1.2", overrides: [kernel.sigma=1.2], paper: {trials_mean: 17.8, success: 84, J: 5.069}}
    - {name: "sigma = 0.9", overrides: [kernel.sigma=0.9], paper: {trials_mean: 19.5, success: 86, J: 5.281}}

hydra:
  sweeper:
    params:
      kernel.sigma: 2.7,2.4,2.1,1.8,1.5,1.2,0.9
  sweep:
    dir: outputs/paper/table1
    subdir: sigma_${kernel.sigma}
