# @package _global_
# algo=kdhp on the single link: RLS-TD(0.8) with bounded forgetting 0.999, a bounded, projected actor step.
# Hydra picks this file for algo=kdhp env=cartpole (config.yaml's `optional algo_env: ${algo}_${env}`);
# command-line overrides still win. Chosen on seeds no table uses (docs/results/critic_trace.md):
# against the paper's lambda = 0.6 (the previous default, algo=kdhp_v1), 4.0 average trials instead of 6.0
# in 20 runs (seeds 20100-20119) and 4.3 instead of 6.5 in 6 (20000-20005), the same J / J_lqr (1.049
# against 1.050); against RLS-TD(0) without forgetting (algo=kdhp_v0) 12.7 trials.
# Since then each run's actor gradient bounded to norm 0.03 with the projected straight-through step (the double
# link's; learning runs' gradient norms stay below 0.03, so it only stops runaway steps): on 200 runs (seeds
# 21000-21199, docs/results/critic_trace.md, "A bound on each run's actor step") 199 learn, 4.7 and 4.4 trials
# on the two sets of 100, against 197, 4.5 and 4.3 without it (the previous default, algo=kdhp_v3; one of its
# failures stopped non-finite); the bound without the projection gave the same runs but one.
# Since then the forgetting bounded (trace(P) at most p0 per dictionary element: constant-trace RLS): a run that
# learns on past its first success (success_trials=3) no longer winds P up over a balanced 10,000-step trial and
# diverges at the next transient (without it, on 40 runs, seeds 21000-21039, 11 critics diverged and 28 runs used
# all 200 trials; with it every run balanced its 3 trials in 6.6 on average), and the protocol's runs learn as
# before (the same trials in every run; docs/results/critic_trace.md, "Learning on past the first success").
algo:
  critic:
    trace_decay: 0.8
    forgetting: 0.999
    bounded_forgetting: true
  actor:
    bound_mode: projected
    max_grad_norm: 0.03
