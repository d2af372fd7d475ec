# @package _global_
# algo=kdhp on the double link: a looser RLS prior, a sparser dictionary, RLS-TD(0.8), an odd critic, a
# 10-unit actor and a bounded, projected actor step; with the Gaussian kernel also a wider one (algo_env_kernel/kdhp_double_cartpole_gaussian.yaml).
# Sigma, p0 and the ALD threshold were chosen on seeds 11000-11019 (9 of 20 succeeded, against 1 of 10 with
# the single link's settings; docs/results/double_link_tuning.md), RLS-TD(lambda) on seeds 30000-30011
# (docs/results/critic_trace.md: lambda = 0.8 10 of 12, 46.2 average trials; the paper's
# 0.6, the default before that, algo=kdhp_v1, 7 of 12: 4 of 6 in 52.5 trials on 30000-30005, 3 of 6 in 76.7 on 30006-30011),
# the odd critic and the 10-unit actor on seeds 30000-30079 (docs/results/critic_trace.md, "The critic's and the
# actor's structure on the double link": 71 of 80 in about 14 trials, against 60 of 80 in about 54 without them,
# the previous default, algo=kdhp_v2), and the clamped actor's exact du/dx in the critic's D on the same seeds
# (72 of 80 in about 12 trials and no run's weights non-finite, against 71 of 80 and 5 non-finite without it;
# same doc).
# Since then each run's actor gradient bounded to norm 0.03 (learning runs' gradient norms are about 1e-5 to
# 1e-2: the bound stops runaway steps) with the projected straight-through step and the straight-through du/dx, on the
# same seeds (docs/results/critic_trace.md, "A bound on each run's actor step"): 80 of 80 in 12.2 and 11.8
# trials, against 72 of 80 in 12.6 and 11.6 without the bound (the previous default, algo=kdhp_v3; its
# failures stall at 200 short trials) and 79 of 80 with the bound and the exact du/dx; on the double-link rig
# 40 of 40 tuning runs (46000-46039) against 27 of 40.
algo:
  critic:
    p0: 100.0
    ald_threshold: 0.05
    trace_decay: 0.8
    odd: true
  actor:
    hidden: 10
    bound_mode: projected
    jacobian_at_bound: straight_through
    max_grad_norm: 0.03
