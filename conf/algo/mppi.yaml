# TorchRL's MPPI planner (torchrl.modules.planners.MPPIPlanner) on the nominal model, no learning: the
# model-based alternative. Settings chosen on tuning start states (scripts/mppi_tuning.py, docs/results/baselines.md).
name: mppi                  # this config's name (the run directory's prefix)
algorithm: mppi             # the registered algorithm that runs it (torchrl_kdhp.algorithms)
horizon: 5                  # planning horizon, control steps
candidates: 64              # action sequences sampled per round
top_k: 16                   # the best sequences each round's mean and std are refitted to (<= candidates)
optim_steps: 3              # rounds per control step
temperature: 1000.0         # weights exp(temperature * score) of the top_k (score: discounted -cost, 1/cost units)
terminal_value: lqr         # lqr: -gamma^H x^T P x at the horizon (P: discounted LQR Riccati solution) | none
R: ${env.lqr_R}             # the control weight of that LQR (Q is the plant's)
