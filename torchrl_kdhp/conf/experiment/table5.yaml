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
  notes:
    - "KDHP row: `kernel.sigma=3.6 algo.critic.p0=100 algo.critic.ald_threshold=0.05`, chosen in 31 experiments (about 25
      distinct settings) on seeds 11000-11019 (9 of 20 succeeded there; with the single link's settings 1 of 10: the
      dictionary fills its 300 slots). The runs that fail balance the poles but let the cart drift to its
      limit: their actors' cart-velocity gain has the wrong sign, and the bootstrap critic's costate is 3 to 30
      times smaller than the exact one of the linearized closed loop. The exact LSTD critic learned in 6 of 9
      runs there (`algo.critic.td_mode=lstd algo.critic.capacity=150 algo.critic.p0=0.1`, ALD 0.05) at over four
      times the wall time; with p0 = 1 it collapses."
    - "DHP row: the single link's settings; none of 12 settings tried on seeds 11000-11004 learned (actor rates
      0.03 to 1, critic rates 0.03 to 0.3, gamma 0.8 to 0.95, a 20-unit critic, a smaller critic init, a tanh
      bound): trials collapse to 4 to 12 steps as the actor's weights diverge."
    - "The paper's Table V says 100 runs, its text 10."
  cells:
    - {name: DHP, overrides: [algo=dhp], paper: {trials_min: 56, trials_max: 143, trials_mean: 95.2, success: 31}}
    # the double link's KDHP settings: a wider kernel (sigma 3.6 in kernel_scale units: the dictionary stays
    # near 90 elements instead of filling its 300), a looser RLS prior and a sparser dictionary; chosen on
    # seeds 11000-11019 (9 of 20 succeeded, against 1 of 10 with the single link's settings)
    - {name: KDHP, overrides: [algo=kdhp, kernel.sigma=3.6, algo.critic.p0=100.0, algo.critic.ald_threshold=0.05],
       paper: {trials_min: 29, trials_max: 115, trials_mean: 67.5, success: 53}}
    - {name: LQR, overrides: [algo=lqr], paper: {}}

hydra:
  sweeper:
    params:
      algo: dhp,lqr          # the KDHP row has overrides of its own: kdhp-train +experiment=table5 algo=kdhp kernel.sigma=3.6 ...
  sweep:
    dir: outputs/paper/table5
    subdir: ${algo.name}
