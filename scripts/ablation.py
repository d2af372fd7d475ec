"""Settings tables: KDHP's earlier default (``algo=kdhp_v0``) against the paper's literal settings one
difference at a time (``--group kdhp``), the learning-rate grid MLP DHP was tuned on (``--group dhp``), and the kernel critic's
options with the accuracy of the costate they learn (``--group critic``, on any plant: ``--env``), and KDHP on an
emulated rig with each imperfection removed and each alone (``--group rig``, ``--env`` a rig).

Runs each setting of the group as a ``kdhp-train`` experiment (same code path, resumable: rerun to
continue) under ``--out/<group>/<setting>`` (``--out/<group>/<env>/<setting>`` with ``--env``), then writes
the table to ``docs/results/<group>_settings.md`` (``<group>_settings_<env>.md``).

    python scripts/ablation.py --group kdhp --runs 20 --seed 6000 [--only name1,name2]
    python scripts/ablation.py --group dhp --runs 20 --seed 7000
    python scripts/ablation.py --group critic --env double_cartpole --runs 6 --seed 30000
    python scripts/ablation.py --group rig --env double_cartpole_real --runs 20 --seed 46000 --compile
"""
from __future__ import annotations

import argparse
import math
import statistics
from pathlib import Path

from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from torchrl_kdhp.experiment import run_experiment

# group -> name -> (what differs from the group's default, overrides); the kdhp and critic groups' settings are
from torchrl_kdhp.training import ResultsFile, summarize

# group -> name -> (what differs from the group's default, overrides); the kdhp and critic groups' settings are
# differences from algo=kdhp_v0 (the same settings on every plant) unless they name an algo themselves
# "@<algo>" in an override list: that named algo config's settings under algo=kdhp's name on the setting's plant
# (the overrides that turn today's algo=kdhp into it: how the runs made while they were algo=kdhp's default are
# named; see as_kdhp)
BASE = {"kdhp": ["algo=kdhp_v0"], "critic": ["algo=kdhp_v0"], "dhp": [], "rig": ["@kdhp_v3"]}
KDHP = {
    "default": ("our earlier default (algo=kdhp_v0)", []),
    "paper": ("all of the paper's literal settings (algo=kdhp_paper)", ["algo=kdhp_paper"]),
    "actor_lr_0.3": ("actor learning rate 0.3 (paper) instead of 30", ["algo.actor_lr=0.3"]),
    "raw_actor_inputs": ("raw states into the actor", ["algo.actor.scale_inputs=false"]),
    "raw_kernel_inputs": ("raw states into the kernel", ["algo.critic.scale_inputs=false"]),
    "plain_actor": ("a plain (not odd) actor with an output bias", ["algo.actor.odd=false"]),
    "ald_1e-3": ("ALD threshold 1e-3 instead of 1e-2", ["algo.critic.ald_threshold=0.001"]),
    "lstd_critic": ("the exact vector LSTD critic (capacity 100)", ["algo.critic.td_mode=lstd", "algo.critic.capacity=100"]),
    "prebuilt_dictionary": ("a dictionary prebuilt from 2,000 sampled states (Step 1)", ["algo.critic.dictionary=prebuilt"]),
}
DHP = {
    f"actor_{a}_critic_{c}": (
        f"actor rate {a}, critic rate {c}" + (" (the default, algo=dhp)" if (a, c) == (3, 0.1) else ""),
        ["algo=dhp", f"algo.actor_lr={a}", f"algo.critic_lr={c}"],
    )
    for a in (1, 3, 10)
    for c in (0.03, 0.1, 0.3)
}
ODD_LG = ["kernel=linear_gaussian", "algo.critic.odd=true"]
# algo=kdhp_v2's settings under algo=kdhp's name, as the runs made with them before it had its own name (the
# double link's settings before its odd critic, 10-unit actor and exact du/dx; elsewhere algo=kdhp's): the base of
# the kdhp_* settings below, each measured as a difference from that default
KDHP_V2 = ["@kdhp_v2"]
# the actor's options at its action bound, by the name they give a setting: (what they are, their overrides)
BOUND_OPTIONS = {
    "jacobian_zero": ("the clamped actor's exact du/dx in D", ["algo.actor.jacobian_at_bound=zero"]),
    "projected": ("the projected straight-through step", ["algo.actor.bound_mode=projected"]),
    "projected_jacobian_zero": ("the projected step and the exact du/dx in D",
                                ["algo.actor.bound_mode=projected", "algo.actor.jacobian_at_bound=zero"]),
    "clamp": ("a plain clamp at the action bound", ["algo.actor.bound_mode=clamp"]),
}
LSTD = ["algo.critic.td_mode=lstd", "algo.critic.capacity=100"]
TABLE5 = ["kernel.sigma=3.6", "algo.critic.p0=100", "algo.critic.ald_threshold=0.05"]
CRITIC = {
    "default": ("our earlier default (algo=kdhp_v0)", []),
    "kdhp": ("our default (algo=kdhp: the plant's own settings)", ["algo=kdhp"]),
    "kdhp_v2": ("the previous default (algo=kdhp_v2: on the double link without the odd critic, the 10-unit actor and the exact du/dx)",
                KDHP_V2),
    **{f"kdhp_trace_{lam}": (f"the previous default (algo=kdhp_v2) with RLS-TD({lam})", [*KDHP_V2, f"algo.critic.trace_decay={lam}"])
       for lam in (0.6, 0.7, 0.8, 0.85, 0.9, 0.95)},
    **{f"kdhp_trace_{lam}_forgetting_0.999": (f"the previous default (algo=kdhp_v2) with RLS-TD({lam}), forgetting 0.999",
                                              [*KDHP_V2, f"algo.critic.trace_decay={lam}", "algo.critic.forgetting=0.999"])
       for lam in (0.8,)},
    "kdhp_trace_0.8_forgetting_0.999_bounded": ("the previous default (algo=kdhp_v2) with RLS-TD(0.8), forgetting 0.999, bounded",
                                                [*KDHP_V2, "algo.critic.trace_decay=0.8", "algo.critic.forgetting=0.999",
                                                 "algo.critic.bounded_forgetting=true"]),
    **{f"kdhp_actor_lr_{a}": (f"the previous default (algo=kdhp_v2) with actor rate {a}", [*KDHP_V2, f"algo.actor_lr={a}"]) for a in (10, 20, 45)},
    **{f"kdhp_exploration_{e}": (f"the previous default (algo=kdhp_v2) with exploration noise {e} m/s^2 while learning",
                                 [*KDHP_V2, f"algo.actor.exploration_std={e}"]) for e in (0.2, 0.5)},
    **{f"kdhp_actor_max_grad_norm_{g}": (f"the previous default (algo=kdhp_v2) with each run's actor gradient norm at most {g}",
                                         [*KDHP_V2, f"algo.actor.max_grad_norm={g}"]) for g in (0.01, 0.03)},
    "kdhp_v3": ("the previous default (algo=kdhp_v3: no bound on the actor's step)", ["@kdhp_v3"]),
    **{f"kdhp_max_grad_norm_{g}": (f"the previous default (algo=kdhp_v3) with each run's actor gradient norm at most {g}",
                                   ["@kdhp_v3", f"algo.actor.max_grad_norm={g}"]) for g in (0.03,)},
    **{f"kdhp_projected_max_grad_norm_{g}": (
        f"the previous default (algo=kdhp_v3) with the projected straight-through step, the straight-through du/dx in D "
        f"and each run's actor gradient norm at most {g}" + (" (algo=kdhp_v4: algo=kdhp's until its bounded forgetting)" if g == 0.03 else ""),
        ["@kdhp_v3", "algo.actor.bound_mode=projected", "algo.actor.jacobian_at_bound=straight_through",
         f"algo.actor.max_grad_norm={g}"]) for g in (0.03,)},
    "kdhp_bounded_trace": ("the previous default (algo=kdhp_v2) with a trace that cannot grow", [*KDHP_V2, "algo.critic.bounded_trace=true"]),
    # learning on past the first success (success_trials): what a balanced 10,000-step trial does to the critic
    "kdhp_v4": ("the previous default (algo=kdhp_v4: on the single link the forgetting unbounded)", ["algo=kdhp_v4"]),
    **{f"kdhp_v4_forgetting_1.0{s}": (f"the previous default (algo=kdhp_v4) without forgetting{w}", ["algo=kdhp_v4", "algo.critic.forgetting=1.0", *o])
       for s, w, o in (("", "", []), ("_success_trials_3", ", learning on to its third successful trial", ["success_trials=3"]))},
    **{f"{a}_success_trials_{k}": (f"{what} learning on to its {nth} successful trial", [*base, f"success_trials={k}"])
       for a, what, base in (("kdhp", "our default (algo=kdhp)", ["algo=kdhp"]), ("kdhp_v4", "the previous default (algo=kdhp_v4)", ["algo=kdhp_v4"]))
       for k, nth in ((3, "third"), (10, "tenth"))},
    **{f"kdhp_actor_lr_{lr}{s}": (f"our default (algo=kdhp) with the actor's rate {lr}{w}", ["algo=kdhp", f"algo.actor_lr={lr}", *o])
       for lr in (60, 100)
       for s, w, o in (("", "", []), ("_success_trials_10", ", learning on to its tenth successful trial", ["success_trials=10"]))},
    **{f"kdhp_actor_on_dictionary_{w}": (f"our default (algo=kdhp) with the actor's second step on the dictionary's states, weight {w}",
                                         ["algo=kdhp", f"algo.critic.actor_on_dictionary={w}"]) for w in (0.3, 1.0, 3.0)},
    **{f"kdhp_target_horizon_{h}": (f"our default (algo=kdhp) with the critic's target expanded {h - 1} steps through the model",
                                    ["algo=kdhp", f"algo.critic.target_horizon={h}"]) for h in (3, 5, 10, 20)},
    **{f"kdhp_dictionary_sweep_{r}": (f"our default (algo=kdhp) with the critic's model-based sweep over its dictionary, step size {r}",
                                      ["algo=kdhp", f"algo.critic.dictionary_sweep={r}"]) for r in (0.1, 0.25, 0.5, 1.0)},
    **{f"kdhp_today_exploration_0.5{s}": (f"our default (algo=kdhp) with exploration noise 0.5 m/s^2 while learning{w}",
                                          ["algo=kdhp", "algo.actor.exploration_std=0.5", *o])
       for s, w, o in (("", "", []), ("_success_trials_10", ", learning on to its tenth successful trial", ["success_trials=10"]))},
    "kdhp_actor_clamp": ("the previous default (algo=kdhp_v2) with a plain clamp at the action bound (no gradient beyond it)",
                         [*KDHP_V2, "algo.actor.bound_mode=clamp"]),
    "kdhp_actor_jacobian_zero": ("the previous default (algo=kdhp_v2) with the clamped actor's exact du/dx in the critic's D",
                                 [*KDHP_V2, "algo.actor.jacobian_at_bound=zero"]),
    "kdhp_actor_projected": ("the previous default (algo=kdhp_v2) with the projected straight-through step",
                             [*KDHP_V2, "algo.actor.bound_mode=projected"]),
    "kdhp_actor_projected_jacobian_zero": (
        "the previous default (algo=kdhp_v2) with the projected straight-through step and the exact du/dx in D",
        [*KDHP_V2, "algo.actor.bound_mode=projected", "algo.actor.jacobian_at_bound=zero"]),
    **{f"kdhp_actor_init_{r}": (f"the previous default (algo=kdhp_v2) with the actor's weights drawn in +-{r}",
                                [*KDHP_V2, f"algo.actor.init_range={r}"]) for r in (1.0,)},
    **{f"kdhp_actor_lr_warmup_{n}": (f"the previous default (algo=kdhp_v2) with the actor's rate ramped up over the first {n} steps",
                                     [*KDHP_V2, f"algo.actor.lr_warmup={n}"]) for n in (300, 1000)},
    "kdhp_actor_hidden_10": ("the previous default (algo=kdhp_v2) with 10 hidden units in the actor", [*KDHP_V2, "algo.actor.hidden=10"]),
    "kdhp_actor_tanh": ("the previous default (algo=kdhp_v2) with a tanh actor", [*KDHP_V2, "algo.actor.activation=tanh"]),
    "kdhp_odd": ("the previous default (algo=kdhp_v2) with an odd critic (antisymmetrized Gaussian)", [*KDHP_V2, "algo.critic.odd=true"]),
    "kdhp_odd_actor_hidden_10": ("the previous default (algo=kdhp_v2) with an odd critic and 10 hidden units in the actor",
                                 [*KDHP_V2, "algo.critic.odd=true", "algo.actor.hidden=10"]),
    **{f"kdhp_odd_actor_{k}": (f"the previous default (algo=kdhp_v2) with an odd critic and {BOUND_OPTIONS[k][0]}",
                               [*KDHP_V2, "algo.critic.odd=true", *BOUND_OPTIONS[k][1]]) for k in ("jacobian_zero", "clamp")},
    **{f"kdhp_odd_actor_hidden_10_{k}": (f"the previous default (algo=kdhp_v2) with an odd critic, 10 hidden units in the actor and {what}",
                                         [*KDHP_V2, "algo.critic.odd=true", "algo.actor.hidden=10", *o])
       for k, (what, o) in BOUND_OPTIONS.items()},
    "kdhp_linear_gaussian_3.6": ("the previous default (algo=kdhp_v2) with a linear + Gaussian kernel, sigma 3.6",
                                 [*KDHP_V2, "kernel=linear_gaussian", "kernel.sigma=3.6"]),
    "forgetting_0.999": ("forgetting 0.999", ["algo.critic.forgetting=0.999"]),
    "forgetting_0.995_bounded": ("forgetting 0.995, bounded (constant-trace P)",
                                 ["algo.critic.forgetting=0.995", "algo.critic.bounded_forgetting=true"]),
    "p0_100": ("P0 = 100 I", ["algo.critic.p0=100"]),
    "trace_0.6": ("RLS-TD(0.6), the paper's lambda", ["algo.critic.trace_decay=0.6"]),
    "trace_0.6_forgetting_0.999": ("RLS-TD(0.6), forgetting 0.999",
                                   ["algo.critic.trace_decay=0.6", "algo.critic.forgetting=0.999"]),
    "trace_0.6_forgetting_0.999_bounded_trace": (
        "RLS-TD(0.6), forgetting 0.999, a trace that cannot grow",
        ["algo.critic.trace_decay=0.6", "algo.critic.forgetting=0.999", "algo.critic.bounded_trace=true"]),
    "krls": ("Engel's exact KRLS growth", ["algo.critic.growth=krls"]),
    "lstd": ("the exact vector LSTD critic (capacity 100)", LSTD),
    "lstd_trace_0.6": ("the exact vector LSTD(0.6) critic (capacity 100)", [*LSTD, "algo.critic.trace_decay=0.6"]),
    "lstd_krls": ("the exact vector LSTD critic (capacity 100), KRLS growth", [*LSTD, "algo.critic.growth=krls"]),
    "lstd_krls_trace_0.6": ("the exact vector LSTD(0.6) critic (capacity 100), KRLS growth",
                            [*LSTD, "algo.critic.growth=krls", "algo.critic.trace_decay=0.6"]),
    "odd": ("an odd critic (antisymmetrized Gaussian)", ["algo.critic.odd=true"]),
    "linear_gaussian": ("a linear + Gaussian kernel", ["kernel=linear_gaussian"]),
    "odd_linear_gaussian": ("odd linear + Gaussian", ODD_LG),
    "odd_linear_gaussian_p0_100": ("odd linear + Gaussian, P0 = 100 I", [*ODD_LG, "algo.critic.p0=100"]),
    "odd_linear_gaussian_krls": ("odd linear + Gaussian, KRLS growth", [*ODD_LG, "algo.critic.growth=krls"]),
    "odd_linear_gaussian_actor_lr_10": ("odd linear + Gaussian, actor rate 10", [*ODD_LG, "algo.actor_lr=10"]),
    "odd_linear_gaussian_trace_0.6": ("odd linear + Gaussian, RLS-TD(0.6)", [*ODD_LG, "algo.critic.trace_decay=0.6"]),
    "odd_linear_gaussian_trace_0.6_actor_lr_10": ("odd linear + Gaussian, RLS-TD(0.6), actor rate 10",
                                                  [*ODD_LG, "algo.critic.trace_decay=0.6", "algo.actor_lr=10"]),
    "table5": ("Table V's row (sigma 3.6, P0 = 100 I, ALD threshold 0.05)", TABLE5),
    "table5_trace_0.6": ("Table V's row, RLS-TD(0.6)", [*TABLE5, "algo.critic.trace_decay=0.6"]),
    "table5_trace_0.6_forgetting_0.999": ("Table V's row, RLS-TD(0.6), forgetting 0.999",
                                          [*TABLE5, "algo.critic.trace_decay=0.6", "algo.critic.forgetting=0.999"]),
    "table5_trace_0.6_forgetting_0.999_bounded": (
        "Table V's row, RLS-TD(0.6), forgetting 0.999, bounded",
        [*TABLE5, "algo.critic.trace_decay=0.6", "algo.critic.forgetting=0.999", "algo.critic.bounded_forgetting=true"]),
    "table5_trace_0.6_forgetting_0.999_bounded_trace": (
        "Table V's row, RLS-TD(0.6), forgetting 0.999, a trace that cannot grow",
        [*TABLE5, "algo.critic.trace_decay=0.6", "algo.critic.forgetting=0.999", "algo.critic.bounded_trace=true"]),
    "table5_odd": ("Table V's row, an odd critic", [*TABLE5, "algo.critic.odd=true"]),
    "table5_odd_linear_gaussian": ("Table V's row, odd linear + Gaussian", [*TABLE5, *ODD_LG]),
    "table5_actor_lr_10": ("Table V's row, actor rate 10", [*TABLE5, "algo.actor_lr=10"]),
}
# The emulated rig's imperfections (conf/env/<plant>_real.yaml's `real` block), each with the overrides that turn
# it off; the rig group learns with algo=kdhp on the preset, with each one removed, and with each one alone
RIG_PARTS = {
    "mismatch": ("the model mismatch", ["~env.real.mismatch"]),
    "cart_friction": ("cart friction", ["env.real.cart_viscous=0", "env.real.cart_coulomb=0"]),
    "joint_friction": ("joint friction", ["env.real.joint_viscous=0", "env.real.joint_coulomb=0"]),
    "servo_lag": ("the servo's lag", ["env.real.actuator_tau=null"]),
    "action_noise": ("actuator noise", ["env.real.action_noise_std=0"]),
    "sensor_noise": ("sensor noise", ["env.real.sensor_noise_std=null"]),
    "encoders": ("the encoders' quantization", ["env.real.angle_resolution=0", "env.real.position_resolution=0"]),
    "velocity_differences": ("velocities from finite differences", ["env.real.velocity_from_differences=false"]),
    "impulses": ("impulses", ["env.real.impulse_rate=0"]),
}
ALL_OFF = [o for _, off in RIG_PARTS.values() for o in off]
RIG = {
    "preset": ("the rig's preset (algo=kdhp on the rig's measurement)", []),
    "none": ("every imperfection off (the nominal plant)", ALL_OFF),
    **{f"without_{k}": (f"the preset without {what}", off) for k, (what, off) in RIG_PARTS.items()},
    **{f"only_{k}": (f"{what} alone", [o for j, (_, off) in RIG_PARTS.items() if j != k for o in off])
       for k, (what, _) in RIG_PARTS.items()},
    **{f"kalman_process_{q}" + (f"_joint_{j}" if j else ""): (
        f"on a Kalman estimate (env.estimator.kind=kalman), process_std {q} m/s^2" + (f", joint_std {j} rad/s^2" if j else ""),
        ["env.estimator.kind=kalman", f"env.estimator.process_std={q}", f"env.estimator.joint_std={j or 0.0}"])
       for q, j in ((0.1, 0), (0.3, 0), (1.0, 0), (3.0, 0), (0.1, 1.0), (0.3, 1.0), (1.0, 1.0))},
    "kalman_servo_model": ("on the Kalman estimate (the rig's estimator settings), the estimator modelling the rig's servo lag",
                           ["env.estimator.kind=kalman", "env.estimator.actuator_tau=${env.real.actuator_tau}"]),
    **{f"kalman_max_grad_norm_{g}": (f"on the Kalman estimate (the rig's estimator settings), each run's actor gradient norm at most {g}",
                                     ["env.estimator.kind=kalman", f"algo.actor.max_grad_norm={g}"]) for g in (0.03,)},
    **{f"kalman_projected_max_grad_norm_{g}": (
        f"on the Kalman estimate (the rig's estimator settings), the projected straight-through step, the straight-through "
        f"du/dx in D and each run's actor gradient norm at most {g}",
        ["env.estimator.kind=kalman", "algo.actor.bound_mode=projected", "algo.actor.jacobian_at_bound=straight_through",
         f"algo.actor.max_grad_norm={g}"]) for g in (0.03,)},
    "kalman_projected_max_grad_norm_0.03_success_trials_3": (
        "on the Kalman estimate (the rig's estimator settings), the projected straight-through step, the straight-through "
        "du/dx in D and each run's actor gradient norm at most 0.03 (algo=kdhp on the rig), learning on to its third successful trial",
        ["env.estimator.kind=kalman", "algo.actor.bound_mode=projected", "algo.actor.jacobian_at_bound=straight_through",
         "algo.actor.max_grad_norm=0.03", "success_trials=3"]),
    "kalman_without_servo_lag": ("on the Kalman estimate (the rig's estimator settings), the preset without the servo's lag",
                                 ["env.estimator.kind=kalman", *RIG_PARTS["servo_lag"][1]]),
}
GROUPS = {"kdhp": (KDHP, "KDHP settings: ours against the paper's, one difference at a time"),
          "dhp": (DHP, "MLP DHP: the learning-rate grid its default was chosen on"),
          "critic": (CRITIC, "The kernel critic's options: learning and the costate they learn"),
          "rig": (RIG, "KDHP on an emulated rig: which imperfection stops it learning")}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--group", choices=sorted(GROUPS), default="kdhp")
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=6000)
    parser.add_argument("--out", type=Path, default=Path("outputs/ablation"))
    parser.add_argument("--env", type=str, default=None, help="the plant (an env config name); default the group's")
    parser.add_argument("--only", type=str, default=None, help="comma-separated setting names")
    parser.add_argument("--compile", action="store_true", help="compile=true (KDHP: the eager results to rounding)")
    parser.add_argument("--table", type=Path, default=None, help="default docs/results/<group>_settings.md")
    args = parser.parse_args()
    settings, title = GROUPS[args.group]
    out = args.out / args.group if args.env is None else args.out / args.group / args.env
    suffix = "" if args.env is None else f"_{args.env}"
    table = args.table or Path(f"docs/results/{args.group}_settings{suffix}.md")
    env_override = [] if args.env is None else [f"env={args.env}"]
    rig = args.env in ("cartpole_real", "double_cartpole_real")
    if args.group == "rig" and not rig:
        raise ValueError(f"--group rig needs --env cartpole_real or double_cartpole_real (a rig), got {args.env}")
    if rig:  # on the rig's measurement, as every setting's records were made, unless the setting names an estimator
        env_override.append("env.estimator.kind=null")
    unknown = set(args.only.split(",")) - set(settings) if args.only else set()
    if unknown:
        raise ValueError(f"--only names must be among {sorted(settings)}, got {sorted(unknown)}")
    names = [n for n in settings if args.only is None or n in args.only.split(",")]
    for name in names:
        with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
            own = expand(settings[name][1], args.env)
            base = [] if any(o.startswith("algo=") for o in own) else expand(BASE[args.group], args.env)
            overrides = [f"runs={args.runs}", f"seed={args.seed}", "threads=1", "progress=false", *env_override,
                         *(["compile=true"] if args.compile else []), *base, *own]
            cfg = compose(config_name="config", overrides=last_wins(overrides))
        run_experiment(cfg, out / name)
    costate = args.group in ("critic", "rig")
    # a setting that learns on past its first success: the trials it learned in all, and the runs stopped non-finite
    learn_on = any(o.startswith("success_trials=") for n in names for o in settings[n][1])
    rows = [
        "| setting | differs from the default | success | avg trials (min-max) | J / J_lqr (finite J) | diverged | dictionary | wall (s) |"
        + (" balanced | costate slope, median | costate slope, smallest | costate corr., smallest |" if costate else "")
        + (" trials learned in all, mean | runs stopped non-finite |" if learn_on else ""),
        "| --- | --- | --- | --- | --- | --- | --- | --- |" + (" --- | --- | --- | --- |" if costate else "")
        + (" --- | --- |" if learn_on else ""),
    ]
    for name in names:  # the settings asked for (--only), in the group's order
        what = settings[name][0]
        path = out / name / "results.jsonl"
        records = ResultsFile(path).read() if path.exists() else []
        if len(records) < args.runs:
            rows.append(f"| {name} | {what} | not run | | | | | |" + (" | | | |" if costate else "") + (" | |" if learn_on else ""))
            continue
        s = summarize(records)
        trials = "-" if not s["trials_min"] else f"{s['trials_mean']:.1f} ({s['trials_min']}-{s['trials_max']})"
        ratio = "-" if math.isnan(s["J_over_J_lqr"]) else format(s["J_over_J_lqr"], ".3f" if s["J_over_J_lqr"] < 1e3 else ".3g")
        row = (
            f"| {name} | {what} | {100 * s['success_rate']:.0f}% | {trials} | {ratio} | {s['diverged']} | "
            f"{'-' if math.isnan(s['dict_size_mean']) else round(s['dict_size_mean'])} | {s['wall_s_max']:.0f} |"
        )
        if costate:  # per state component, over the successful runs' final critics
            ok = [r for r in records if r["success"] and r.get("costate_slope") is not None]
            balanced = "-" if math.isnan(s["balanced_mean"]) else f"{s['balanced_mean']:.3f}"
            row += f" {balanced} | {_components(s['costate_slope_median'])} | "
            row += f"{_components(_smallest(ok, 'costate_slope'))} | {_components(_smallest(ok, 'costate_corr'))} |"
        if learn_on:
            learned = statistics.mean(r.get("learned_trials") or r["trials"] for r in records)
            row += f" {learned:.1f} | {s['nonfinite_runs']} |"
        rows.append(row)
    plant = "Single-link pendulum" if args.env is None else f"`env={args.env}`"
    env_arg = "" if args.env is None else f" --env {args.env}"
    if args.out != parser.get_default("out"):
        env_arg += f" --out {args.out}"
    if args.table is not None:
        env_arg += f" --table {args.table}"
    if args.compile:
        env_arg += " --compile"
    if args.only is not None:
        env_arg += f" --only {','.join(names)}"
    header = (
        f"# {title}\n\n"
        f"{plant}, {args.runs} runs per setting, seeds {args.seed} to {args.seed + args.runs - 1} "
        f"(no test uses them). Command: `python scripts/ablation.py --group {args.group}{env_arg} --runs {args.runs} "
        f"--seed {args.seed}`. Wall time is the batched experiment's, on a shared 2-core machine. \"diverged\": "
        f"successful runs whose frozen policy drives some test state to a non-finite value or a cost over 1e6 "
        f"times LQR's (no meaningful J; left out of "
        f"J / J_lqr).\n\n"
    )
    if rig:
        header += ("On a rig every setting runs on the rig's measurement (`env.estimator.kind=null`) unless it names an "
                   "estimator.\n\n")
    if learn_on:
        header += ("A setting with `success_trials=k` learns on past its first success until it has balanced k trials "
                   "(or used `max_trials`): success and trials are the first success's, the protocol's measure; J, "
                   "balanced and the costate are the final policy's and critic's. \"trials learned in all\": every "
                   "trial a run learned in, mean over the runs; \"runs stopped non-finite\": runs whose learned "
                   "weights diverged (stopped there) or are inf or NaN at the end.\n\n")
    if costate:
        header += (
            "The costate columns compare each successful run's final critic with the exact costate 2 P x of its "
            "actor's linearized closed loop on the 20 test states (`torchrl_kdhp.control.costate_accuracy`): the "
            "least-squares slope of the learned lambda on the exact one, and their correlation, per state "
            "component (in the env's state order); 1 is exact. \"balanced\": the mean fraction of test states "
            "the frozen policy keeps within the limits for 2,000 steps.\n\n"
        )
    table.parent.mkdir(parents=True, exist_ok=True)
    table.write_text(header + "\n".join(rows) + "\n")
    print(table.read_text())


def as_kdhp(named: str, env: str | None) -> list[str]:
    """The overrides that turn ``algo=kdhp`` into ``algo=<named>`` on ``env`` (None: the config's default plant)
    under algo=kdhp's name: ``algo=kdhp`` and each ``algo.*`` key whose value differs. Runs made while those
    settings were algo=kdhp's default have that name in their records, so their directories keep matching.
    Composes inside an initialized Hydra config module."""
    plant = [] if env is None else [f"env={env}"]
    flat = lambda cfg: _flatten(OmegaConf.to_container(cfg.algo, resolve=True), "algo.")  # noqa: E731
    now, then = flat(compose("config", overrides=["algo=kdhp", *plant])), flat(compose("config", overrides=[f"algo={named}", *plant]))
    if set(now) != set(then):
        raise ValueError(f"algo={named} has other keys than algo=kdhp: {sorted(set(now) ^ set(then))}")
    return ["algo=kdhp"] + [f"{k}={_yaml(v)}" for k, v in then.items() if k != "algo.name" and v != now[k]]


def expand(overrides: list[str], env: str | None) -> list[str]:
    """``overrides`` with each ``@<algo>`` replaced by :func:`as_kdhp`'s overrides on ``env``."""
    return [o for item in overrides for o in (as_kdhp(item[1:], env) if item.startswith("@") else [item])]


def last_wins(overrides: list[str]) -> list[str]:
    """One override per key, the last one's value (a setting's own overrides after its base's), in first-seen order."""
    keyed: dict[str, str] = {}
    for o in overrides:
        keyed[o.split("=", 1)[0]] = o
    return list(keyed.values())


def _flatten(tree: dict, prefix: str) -> dict:
    out = {}
    for k, v in tree.items():
        out.update(_flatten(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k: v})
    return out


def _yaml(value) -> str:
    """A value as a Hydra override writes it."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list):
        return "[" + ",".join(_yaml(v) for v in value) + "]"
    return str(value)


def _smallest(records: list[dict], key: str) -> list[float] | None:
    """Per-component minimum of the records' ``key`` lists, or None."""
    return [min(c) for c in zip(*(r[key] for r in records), strict=True)] if records else None


def _components(values: list[float] | None) -> str:
    return "-" if values is None else " / ".join(f"{v:.2f}" if abs(v) < 1e3 else f"{v:.1e}" for v in values)


if __name__ == "__main__":
    main()
