# kdhp-train: the paper's online protocol (Sec. IV) over `runs` independent runs, batched.
defaults:
  - env: cartpole
  - kernel: gaussian          # before algo: an algorithm's config may override it (algo/khdp.yaml)
  - algo: kdhp
  - model: nominal          # the learner's plant model: nominal (the plant's equations) | learned (identified online, conf/model/learned.yaml)
  - optional algo_env: ${algo}_${env}   # an algorithm's settings for one plant (algo_env/kdhp_cartpole.yaml, ...)
  - optional algo_env_kernel: ${algo}_${env}_${kernel}   # ... and for one kernel on it
  - _self_

runs: 10                 # independent runs; run i is seeded seed + i
seed: 0                     # run i is seeded seed + i (the tables use 5000, tuning used others)
max_trials: 200          # trials per run (Sec. IV)
success_trials: 1        # successful trials a run learns through before it finishes (1: Sec. IV, a run stops at its first; more: it learns on from fresh initial states; the record's trials and steps stay the first success's, learned_trials and learned_steps count all)
max_total_steps: null    # optional cap on control periods for the whole batch
shrink: 0.1              # finished runs leave the learner's batch when the runs still learning are at most this fraction of it (the others learn exactly as before; two runs stay at least; with compile=true one graph serves every batch: docs/benchmarks.md; null: never)
gamma: 0.95              # discount (Sec. IV-A)
dtype: float64              # float64 | float32 (float32 measured: docs/results/float32.md)
threads: null            # torch.set_num_threads; null: torch's default, at most the CPUs this process may use
compile: false           # torch.compile the learning step (critic + actor, KDHP and DHP), acting and env dynamics; ~1 min of compiling, then 2x (100 runs) to 6x (1 run) faster (docs/benchmarks.md)
resume: true             # skip runs already in this directory's results.jsonl
log_every: 500           # steps between log rows
logger: csv              # TorchRL's logger of the learning metrics, in <run dir>/<logger>/attempt_<k>/: csv | tensorboard (pip install 'torchrl-kdhp[tensorboard]') | wandb (offline; [wandb]) | none
progress: true           # tqdm bar over the runs' trials (a finished run counts its whole max_trials), with an ETA
checkpoint: true         # save the final actor and critic of every run (TorchRL Checkpoint)

eval:                    # frozen-policy test of each finished run (J, as the README defines it)
  states: 20             # test initial states, drawn once from the paper's distribution
  seed: 20140101         # their seed (no training run uses it: runs use seed + i from `seed`)
  balance_steps: 2000    # frozen steps from each test state for "balanced" and cart drift (>= 270, gamma^T < 1e-6)
  batch_runs: 10         # finished runs wait to be tested together (a test costs the same for 1 or 100 runs) ...
  max_wait_s: 60.0       # ... until this many wait, or this long after the first; all at the end
  deploy: null           # scheme 1: also test each frozen policy on this env (e.g. cartpole_real, its preset)
  deploy_estimator: null # scheme 1 on a rig: the controller's state estimator there, an env.estimator block ({kind: kalman, process_std: 0.3, joint_std: 0.0}); null: the rig's measurement
  check_every: null      # while learning, every N interaction steps (and at a run's end): the baselines' success check (every test state balanced for env.max_steps frozen steps); records steps_to_frozen_success. null: off. Off-policy baselines check every algo.eval_every (this must be null or equal)
  validate_impulses:     # scheme 1's acceptance also needs every test state balanced under these impulses
    rate: 0.5            # impulses per s on the nominal model
    std: 0.05            # rad/s jump of each pole's angular velocity per impulse (std)

hydra:
  run:
    # one directory per command line (the settings that change results): the same command again resumes there,
    # more runs (runs=20 after runs=10) add to it, and other settings get a directory of their own
    dir: outputs/${algo.name}_${env.name}/${or_else:${hydra.job.override_dirname},defaults}   # or_else: cli.py's
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}   # a sweep resumes with the same hydra.sweep.dir=...
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:  # the keys that do not change a run's results (training.config.NEUTRAL_KEYS) name no directory
        exclude_keys: [runs, threads, progress, resume, log_every, logger, checkpoint, compile, eval.check_every, shrink, algo, env]
