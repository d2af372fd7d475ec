"""The recorded learning runs that tests/test_speed_equivalence.py compares the optimized learning step with.

A fingerprint is everything a short learning run leaves behind: the protocol's trial lengths, the env's
state, every actor parameter, and the critic (the kernel critic's fill, alpha and diag(P); the MLP critic's
parameters), after ``STEPS`` protocol steps of the default config of ``algo=kdhp`` and ``algo=dhp`` at the
recorded commit (today ``algo=kdhp_v0``: ``algo=kdhp`` now has per-plant settings), batched over the runs
seeded ``SEEDS``, float64, one thread.

``data/speed_reference.json`` holds the fingerprints of the implementation before the speed work (commit
948a174: plant Jacobians by ``vmap(jacrev)``, the cost gradient by a separate ``autograd.grad``, three actor
forward passes per step, no fused or compiled step). Regenerate it, from a git clone, with

    python tests/speed_reference.py

which checks that commit out into a temporary git worktree and runs ``fingerprint`` there (the function
uses only names that both that commit and today's library have). ``--commit`` records another commit.

The seeds are ones whose runs are not chaotic over the recorded horizon, so that a difference in the last
bits stays in the last bits. With the default DHP settings many runs are chaotic: seed 0's critic weights
reach 1e13 by step 100, and seed 10's weights stay below 5 but its run amplifies the 1e-17 by which compiled
and eager arithmetic differ to 1e-3 within 300 steps (about 25% a step from step 120). Measured over seeds
0 to 23 (300 steps, a relative perturbation of 1e-12 of the initial actor weights): under DHP it grew to at
most 1.5e-11 of a run's scale in seeds 5, 6, 15 and 18 and to between 4e-11 and 1e6 in the others; under
KDHP to at most 1.8e-10 in every seed. test_speed_equivalence.py checks the chosen seeds on the machine it
runs on: that perturbation must stay within the comparison's tolerance.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

SEEDS = (5, 6, 15)
STEPS = 300
ALGOS = ("kdhp", "dhp")
REFERENCE_COMMIT = "948a17458d522fae42ef1e6d02c50fad429dee7e"
# today's algo config for the settings each algorithm's reference was recorded with (then its default)
CONFIGS = {"kdhp": "kdhp_v0", "dhp": "dhp"}
PATH = Path(__file__).parent / "data" / "speed_reference.json"


def fingerprint(algo: str, *overrides: str, fused: bool = False, perturb: float = 0.0, steps: int = STEPS,
                seeds: tuple[int, ...] = SEEDS, config: str | None = None, on_step=None) -> dict:
    """The state a learning run of ``steps`` protocol steps leaves behind, as plain lists (see above).

    ``config`` is the algo config to run (default ``CONFIGS[algo]``, the recorded settings under today's
    names); ``fused=True`` runs the one-function learning step of ``compile=true`` eagerly; ``perturb``
    scales the initial actor weights by ``1 + perturb`` (the last two today's library only); ``on_step(agent)``
    is called after every protocol step.
    """
    import torch
    from hydra import compose, initialize_config_module

    from torchrl_kdhp.algorithms import build_agent
    from torchrl_kdhp.training import build_env
    from torchrl_kdhp.training.protocol import OnlineLearner, run_protocol

    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", overrides=[f"algo={config or CONFIGS[algo]}", "progress=false", *overrides])
    seeds = list(seeds)
    env = build_env(cfg, seeds)
    agent = build_agent(cfg, env, seeds)
    if fused:
        agent.learner = OnlineLearner(agent.learner.loss, agent.learner.optimizer, fused=True)
    if perturb:
        with torch.no_grad():
            for p in agent.actor.parameters():
                p.mul_(1.0 + perturb)
    hook = None if on_step is None else lambda t, metrics, state: on_step(agent)
    state = run_protocol(env, agent.policy, agent.learner, max_total_steps=steps, on_step=hook)
    per_run = lambda t: t.detach().reshape(len(seeds), -1).tolist()  # one list per run
    rec = {
        "trial_lengths": state.trial_lengths,
        "env_state": per_run(env.state),
        "actor": [per_run(p) for p in agent.actor.parameters()],
    }
    c = agent.critic
    if algo == "kdhp":
        if hasattr(c, "reserve"):  # P as a critic holding its whole capacity has it (its padding p0 I)
            c.reserve(c.capacity)
        rec["critic"] = {"count": c.count.tolist(), "alpha": per_run(c.alpha),
                         "P_diag": per_run(c.P.diagonal(dim1=-2, dim2=-1))}
    else:
        rec["critic"] = {"params": [per_run(p) for p in c.parameters()]}
    return rec


def _record_here() -> dict:
    import torch

    torch.set_num_threads(1)
    data = {algo: fingerprint(algo, config=algo) for algo in ALGOS}  # the recorded commit's defaults
    data["recorded_by"] = {"torch": torch.__version__, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
                           "threads": 1}
    return data


def _cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.machine()


def record(commit: str, out: Path) -> None:
    """Run ``fingerprint`` on ``commit``'s library (a temporary git worktree) and write ``out``."""
    root = Path(subprocess.run(["git", "rev-parse", "--show-toplevel"], check=True, capture_output=True,
                               text=True, cwd=Path(__file__).parent).stdout.strip())
    sha = subprocess.run(["git", "rev-parse", "--verify", f"{commit}^{{commit}}"], check=True,
                         capture_output=True, text=True, cwd=root).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), sha], check=True, cwd=root,
                       capture_output=True)
        try:
            env = {**os.environ, "PYTHONPATH": str(tree)}
            code = ("import json, sys, torchrl_kdhp; sys.path.insert(0, sys.argv[1]); import speed_reference as s; "
                    "assert torchrl_kdhp.__file__.startswith(sys.argv[2]), torchrl_kdhp.__file__; "
                    "print(json.dumps(s._record_here()))")
            proc = subprocess.run([sys.executable, "-c", code, str(Path(__file__).parent), str(tree)], env=env,
                                  check=True, capture_output=True, text=True, cwd=tmp)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], check=True, cwd=root)
    data = json.loads(proc.stdout.strip().splitlines()[-1])
    data["recorded_by"].update(commit=sha, seeds=list(SEEDS), steps=STEPS, cpu=_cpu_model())
    out.write_text(json.dumps(data) + "\n")
    print(f"wrote {out} (commit {sha[:7]}, seeds {list(SEEDS)}, {STEPS} steps)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--commit", default=REFERENCE_COMMIT, help="the implementation to record (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=PATH, help="where to write (default: %(default)s)")
    args = parser.parse_args()
    record(args.commit, args.out)
