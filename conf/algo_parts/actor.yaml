# The MLP actor of the adaptive critic designs (KDHP, DHP), torchrl_kdhp.actors.MLPActor: algo.actor.
hidden: 5                   # hidden units of the one-hidden-layer MLP
activation: sigmoid         # sigmoid | tanh
init_range: 0.5             # weights drawn uniformly in +-init_range
odd: true                   # u(s) = net(s) - net(-s): u(0) = 0
bound_mode: straight_through  # straight_through | projected | clamp | tanh: how |u| <= env.action_bound is kept (projected: straight-through, never stepping a saturated action further out)
scale_inputs: true          # divide states by env.actor_scale
lr_warmup: 0                # learning steps over which the actor's rate grows linearly to actor_lr (step t: actor_lr min(1, (t + 1) / lr_warmup)); 0: off
max_grad_norm: null         # bound on each run's actor gradient norm before the step (scaled down to it); null: off
exploration_std: null       # m/s^2: Gaussian noise on the applied action while learning (the frozen tests run the actor alone); null: none, or model.excitation_std with model=learned
jacobian_at_bound: straight_through  # straight_through | zero: du/dx in the critic's D = F + G du/dx where the straight-through bound is active (zero: the clamped actor's exact derivative; the actor's own step stays straight-through)
