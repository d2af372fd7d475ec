# @package _global_
# The linear and polynomial kernels (eqs. 30, 31), which the paper says fail on this task, beside the Gaussian.
#   python scripts/reproduce_paper.py --tables kernels       (writes docs/results/kernels.md)
#   kdhp-train -m +experiment=kernels
defaults:
  - override /env: cartpole
  - override /algo: kdhp_v0       # our settings before the per-plant defaults (its runs were made with them)
  - _self_

runs: 100
seed: 5000

experiment:
  name: kernels
  title: "Kernel choice: linear and polynomial kernels against the Gaussian (single link, simulated data)"
  paper_columns: []         # the paper reports no numbers, only that they fail
  notes:
    - "The paper reports only that the linear and polynomial kernels fail here. A linear kernel's span holds
      the costate of the linearized problem (lambda = 2 P x), which may be why a third of its runs learn."
  cells:
    - {name: linear, overrides: [kernel=linear], paper: {}}
    - {name: "polynomial, degree 2", overrides: [kernel=polynomial], paper: {}}
    - {name: "Gaussian, sigma = 1.8", overrides: [kernel=gaussian], paper: {}}

hydra:
  sweeper:
    params:
      kernel: linear,polynomial,gaussian
  sweep:
    dir: outputs/paper/kernels
    subdir: ${kernel.name}
