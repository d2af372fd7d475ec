# KDHP, our default: the settings that learn (see README "KDHP: our settings and the paper's"), with each
# plant's own settings on top (algo_env/kdhp_<env>.yaml: RLS-TD(0.6) everywhere, a wider kernel on the double link).
defaults:
  - /algo_parts/actor@actor
  - _self_

name: kdhp                  # this config's name (the run directory's prefix)
algorithm: kdhp             # the registered algorithm that runs it (torchrl_kdhp.algorithms)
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
  odd: false                # antisymmetrized kernel, k(x, y) - k(x, -y): lambda(-x) = -lambda(x), lambda(0) = 0
  scale_inputs: true        # divide states by env.kernel_scale before the kernel
  dictionary: online        # online (ALD on every x_t) | prebuilt (the paper's Step 1, from sampled states)
  prebuilt_samples: 2000    # for `prebuilt`: states drawn uniformly in +-env.kernel_scale
  actor_after: 0            # dictionary elements a run's critic holds before its actor learns (0: from the first step)
  actor_on_dictionary: 0.0  # weight of a second actor step, eq. (19) through the model at every dictionary state (mean over them); 0: off (the paper)
  dictionary_sweep: 0.0     # step size of a model-based sweep over the dictionary after each RLS-TD step: alpha_i += rate / d (T_i - lambda(x_i)) with T_i the one-step target at x_i through the model; 0: off (the paper)
  target_horizon: 1         # model steps in the critic's target: 1 bootstraps on lambda(x_{t+1}) (the paper's eq. 13); H > 1 expands it H - 1 steps through the model under the actor
