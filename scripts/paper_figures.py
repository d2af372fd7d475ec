"""The paper's figures from the runs of ``scripts/reproduce_paper.py`` (run it first), as PNG under docs/results/figures.

- learning process (Figs. 3, 4 and 6, 7): the pole angle over every trial of one run, DHP above KDHP. The
  run is the successful one whose trial count is the median; it is learned again alone from its seed
  and the figure says whether it took the same trials as in its batch (on the nominal plant it does; on
  the rig the encoders' quantization can turn the last-bit differences of batched arithmetic into other
  counts, and the relearned run then takes its own course).
- frozen responses (Figs. 5, 9, 10): DHP's, KDHP's (the same runs' final policies, from the checkpoints)
  and LQR's response from the first test state: on the rig (Fig. 5: learned in simulation, deployed),
  the double link in simulation (Fig. 9) and on its rig (Fig. 10).
- learning curves: trial length against trial index, median and quartiles over all runs (a run that
  succeeded counts its successful trial's length from then on).

    python scripts/paper_figures.py [--out outputs/paper] [--figures docs/results/figures] [--only learning_curves,...]
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import reproduce_paper as rp  # noqa: E402  (scripts/ is on sys.path when this file runs)
from torchrl_kdhp.algorithms import build_agent, get_algorithm  # noqa: E402
from torchrl_kdhp.control import LQRPolicy  # noqa: E402
from torchrl_kdhp.training import ResultsFile, build_env  # noqa: E402
from torchrl_kdhp.training.checkpoints import load_checkpoint  # noqa: E402
from torchrl_kdhp.training.evaluate import rollout_cost, test_states  # noqa: E402
from torchrl_kdhp.training.protocol import run_protocol  # noqa: E402
from torchrl_kdhp.training.results import frozen_policy_diverged  # noqa: E402

DEG = 180.0 / math.pi
COLORS = {"DHP": "tab:orange", "KDHP": "tab:blue", "LQR": "tab:gray"}


def _cells(table: str, out: Path) -> dict:
    """Row name -> (config, records sorted by run) for the rows the figures show (DHP, KDHP, LQR)."""
    rows = {}
    for cell in rp.experiment_spec(table).cells:
        if cell.name not in COLORS:  # e.g. Table III's LSTD variant: the figures compare the paper's rows
            continue
        cfg = rp.cell_config(table, list(cell.overrides), None)
        records = sorted(ResultsFile(rp.run_dir(out, cfg) / "results.jsonl").read(), key=lambda r: r["run"])
        rows[cell.name] = (cfg, [r for r in records if r["run"] < cfg.runs])
    return rows


def median_run(records: list[dict]) -> dict | None:
    """The successful run whose trial count is the median of the successful runs (None if none succeeded)."""
    ok = sorted((r for r in records if r["success"] and not frozen_policy_diverged(r)), key=lambda r: (r["trials"], r["run"]))
    return ok[(len(ok) - 1) // 2] if ok else None


def learning_curves(table: str, out: Path, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    for name, (cfg, records) in _cells(table, out).items():
        if not get_algorithm(cfg).learns or not records:
            continue
        longest = max(len(r["trial_lengths"]) for r in records)
        # a finished run keeps its last trial's length (10,000 once it has succeeded)
        grid = np.array([r["trial_lengths"] + [r["trial_lengths"][-1]] * (longest - len(r["trial_lengths"])) for r in records])
        k = np.arange(1, longest + 1)
        q25, q50, q75 = np.percentile(grid, [25, 50, 75], axis=0)
        ax.plot(k, q50, color=COLORS[name], label=f"{name}: median over {len(records)} runs")
        ax.fill_between(k, q25, q75, color=COLORS[name], alpha=0.25, label=f"{name}: quartiles")
    ax.set(xscale="log", yscale="log", xlabel="trial", ylabel="trial length (control periods)",
           title=f"Learning curves, {rp.experiment_spec(table).title.split(':')[0]} ({cfg.env.name})")  # fmt: skip
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def learning_process(table: str, out: Path, path: Path, show_s: float = 20.0) -> None:
    rows = {n: v for n, v in _cells(table, out).items() if v[0].algo.name != "lqr"}
    fig, axes = plt.subplots(len(rows), 1, figsize=(10, 2.8 * len(rows)), squeeze=False)
    for ax, (name, (cfg, records)) in zip(axes[:, 0], rows.items()):
        record = median_run(records)
        if record is None:
            ax.set_title(f"{name} on {cfg.env.name}: no successful run")
            continue
        env = build_env(cfg, [record["seed"]])
        agent = build_agent(cfg, env, [record["seed"]])
        key = "true_state" if hasattr(env, "true_plant") else "observation"
        angles = []

        def recording(td, policy=agent.policy):
            angles.append(float(td[key][0, env.plant.angle_indices[0]]))
            return policy(td)

        state = run_protocol(env, recording, agent.learner, max_trials=cfg.max_trials)
        lengths = state.trial_lengths[0]
        same = lengths == record["trial_lengths"]
        keep = sum(lengths[:-1]) + min(lengths[-1], int(show_s / env.plant.dt))
        t = np.arange(keep) * env.plant.dt
        ax.plot(t, np.array(angles[:keep]) * DEG, color=COLORS[name], lw=0.6)
        for start in np.cumsum([0] + lengths[:-1])[1:]:
            ax.axvline(start * env.plant.dt, color="k", lw=0.3, alpha=0.3)
        ax.axvline(sum(lengths[:-1]) * env.plant.dt, color="k", lw=1.0)
        ax.text(sum(lengths[:-1]) * env.plant.dt, ax.get_ylim()[1] * 0.8, f" trial {len(lengths)}: balanced", fontsize=8)
        batch = "the same trials as" if same else f"{record['trials']} trials"
        ax.set_ylabel("pole angle (deg)")
        ax.set_title(
            f"{name} on {cfg.env.name}: seed {record['seed']} learned alone, {len(lengths)} trials "
            f"({batch} in the {len(records)}-run batch); the last trial's first {show_s:.0f} s", fontsize=9,
        )
    axes[-1, 0].set_xlabel("time over the run's trials (s); thin lines: a trial starts after a failure")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def frozen_actor(cfg, record: dict, out: Path):
    """The final actor of ``record``'s run, from its experiment's checkpoint."""
    directory = rp.run_dir(out, cfg) / "checkpoints"
    for ckpt in sorted(directory.iterdir()):
        values = load_checkpoint(ckpt, runs=None, seeds=None).values
        if record["run"] in values["runs"]:
            env = build_env(cfg, values["seeds"])
            agent = build_agent(cfg, env, values["seeds"])
            load_checkpoint(ckpt, actor=agent.actor)
            return agent.actor.select_runs(torch.tensor([values["runs"].index(record["run"])]))
    raise FileNotFoundError(f"no checkpoint in {directory} holds run {record['run']}")


def responses(table: str, on: str | None, out: Path, path: Path, seconds: float = 10.0) -> None:
    rows = _cells(table, out)
    cfg = next(iter(rows.values()))[0]
    env = build_env(cfg, [cfg.eval.seed], name=on)
    x0 = test_states(env, 1, seed=cfg.eval.seed)
    steps = int(seconds / env.plant.dt)
    plant = env.plant
    panels = [(i, f"pole angle {k + 1} (deg)" if len(plant.angle_indices) > 1 else "pole angle (deg)", DEG)
              for k, i in enumerate(plant.angle_indices)] + [(plant.position_index, "cart position (m)", 1.0)]  # fmt: skip
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.3 * len(panels)), sharex=True)
    t = np.arange(steps + 1) * plant.dt
    for name, (cfg_row, records) in rows.items():
        if not get_algorithm(cfg_row).learns:
            policy, shape = LQRPolicy(plant, R=cfg.env.lqr_R, action_bound=env.action_bound).module, (1,)
            label = "LQR"
        else:
            record = median_run(records)
            if record is None:
                continue
            policy, shape = frozen_actor(cfg_row, record, out), (1, 1)
            label = f"{name} (run {record['run']}, frozen)"
        roll = rollout_cost(env, policy, x0.reshape(*shape, -1), gamma=cfg.gamma, steps=steps, seed=cfg.eval.seed, return_states=True)
        traj = roll["states"].reshape(steps + 1, -1).numpy()
        for ax, (i, ylabel, scale) in zip(axes, panels):
            ax.plot(t, traj[:, i] * scale, color=COLORS[name], lw=1.0, label=f"{label}, J = {float(roll['J'].flatten()[0]):.4g}")
            ax.set_ylabel(ylabel)
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"Learned on {cfg.env.name}, frozen, from the first test state\non {env_name(env, on, cfg)}", fontsize=10)
    axes[-1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def env_name(env, on: str | None, cfg) -> str:
    return (on or cfg.env.name) + (" (the emulated rig)" if hasattr(env, "true_plant") else " (simulation)")


FIGURES = {
    "learning_curves_table3": lambda o, p: learning_curves("table3", o, p),
    "learning_curves_table4": lambda o, p: learning_curves("table4", o, p),
    "learning_curves_table5": lambda o, p: learning_curves("table5", o, p),
    "fig3_4_learning_process_single_link": lambda o, p: learning_process("table3", o, p),
    "fig6_7_learning_process_real_plant": lambda o, p: learning_process("table4", o, p),
    "fig5_responses_single_link_rig": lambda o, p: responses("table3", "cartpole_real", o, p),
    "fig9_responses_double_link_simulation": lambda o, p: responses("table5", None, o, p),
    "fig10_responses_double_link_rig": lambda o, p: responses("table5", "double_cartpole_real", o, p),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("outputs/paper"))
    parser.add_argument("--figures", type=Path, default=Path("docs/results/figures"))
    parser.add_argument("--only", type=str, default=None, help=f"comma-separated, among {list(FIGURES)}")
    args = parser.parse_args()
    names = list(FIGURES) if args.only is None else args.only.split(",")
    unknown = sorted(set(names) - set(FIGURES))
    if unknown:
        raise ValueError(f"--only must be among {list(FIGURES)}, got {unknown}")
    torch.set_num_threads(1)
    args.figures.mkdir(parents=True, exist_ok=True)
    for name in names:
        path = args.figures / f"{name}.png"
        FIGURES[name](args.out, path)
        print(f"wrote {path}", flush=True)


if __name__ == "__main__":
    main()
