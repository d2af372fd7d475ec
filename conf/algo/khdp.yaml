# Kernel HDP (Xu, Hou, Lian & He, IEEE TNNLS 2013): KDHP's kernel critic in its scalar value mode V(x), learned
# by kernel RLS-TD on the cost, and the same actor, trained through the model with the critic's dV/dx.
# Its kernel is the degree-2 polynomial: a Gaussian value critic is 0 wherever nothing was seen, so its dV/dx
# leads the actor out of the visited states (on tuning seeds 9100-9103, p0 = 100: its trials shortened from
# about 30 steps to 8 over 60 trials, 0 of 4 learned; with the polynomial kernel, quadratic like the value near
# the origin, p0 = 1: 2 of 4 within 60 trials; docs/results/family.md).
defaults:
  - /algo_parts/actor@actor
  - override /kernel@_global_.kernel: polynomial   # (1 + x . y)^2; kernel=... still wins
  - _self_

name: khdp                  # this config's name (the run directory's prefix)
algorithm: khdp             # the registered algorithm that runs it (torchrl_kdhp.algorithms)
actor_lr: 30.0              # SGD on the actor, one step per control period
critic:
  capacity: 300             # dictionary budget per run; when full it stops growing
  ald_threshold: 0.01       # a state enters the dictionary when its ALD residual (eq. 12) exceeds this
  forgetting: 1.0           # the RLS forgetting factor mu, in (0, 1] (eqs. 15-17)
  bounded_forgetting: false # with forgetting < 1: trace(P) capped at p0 per dictionary element (no wind-up)
  trace_decay: 0.0          # lambda of RLS-TD(lambda) (the paper's Sec. IV-A: 0.6); 0 is eqs. (15)-(17)
  growth: zero              # zero (a new element at alpha = 0, a fresh p0 block) | krls (Engel's exact growth; with trace_decay > 0: lstd)
  bounded_trace: false      # with trace_decay > 0: D may turn the trace but not grow it
  p0: 1.0                   # P0 = p0 I, the RLS prior (eqs. 15-17)
  td_mode: bootstrap        # bootstrap | lstd
  odd: false                # must be false: an odd kernel would make V odd (V(-x) = -V(x))
  scale_inputs: true        # divide states by env.kernel_scale before the kernel
  dictionary: online        # online (ALD on every x_t) | prebuilt (the paper's Step 1, from sampled states)
  prebuilt_samples: 2000    # for `prebuilt`: states drawn uniformly in +-env.kernel_scale
