"""One experiment: its config checked, its algorithm's runs in a run directory, the summary."""
from __future__ import annotations

import fcntl
import logging
import os
import subprocess
from contextlib import contextmanager
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn

from torchrl_kdhp.actors import MLPActor, make_actor_policy
from torchrl_kdhp.algorithms import OnlineAlgorithm, get_algorithm
from torchrl_kdhp.algorithms.base import model_name
from torchrl_kdhp.kernels import check_kernel_config
from torchrl_kdhp.training.agents import build_env
from torchrl_kdhp.training.checkpoints import checkpoint_groups, load_checkpoint
from torchrl_kdhp.training.config import check_experiment, result_settings
from torchrl_kdhp.training.offpolicy import training_env
from torchrl_kdhp.training.results import ResultsFile, summarize, summary_markdown
from torchrl_kdhp.validation import check, integer

log = logging.getLogger(__name__)


def validate(cfg: DictConfig) -> None:
    """Raise ``TypeError`` (a value of the wrong type) or ``ValueError`` (out of range, unknown or missing)
    naming the first config key at fault; return silently otherwise. Checks the top level, ``env`` and
    ``eval`` (:func:`~torchrl_kdhp.training.config.check_experiment`), the ``algo`` block against its
    algorithm's schema and, for an algorithm with a kernel, the ``kernel`` block."""
    check_experiment(cfg)
    algorithm = get_algorithm(cfg)
    algorithm.check(cfg)
    if algorithm.uses_kernel:
        check_kernel_config(cfg.kernel)


def run_experiment(cfg: DictConfig, out_dir: str | Path) -> dict:
    """Run (or resume) the experiment of ``cfg`` in ``out_dir`` and return its summary.

    Writes ``config.yaml``, ``commit`` (the code's commit when the first run started: :func:`code_commit`),
    ``results.jsonl`` (one record per run, appended when the run ends, so an
    interrupted experiment keeps every finished run), ``summary.md``, TorchRL CSV logs under
    ``csv/attempt_<k>/`` and, as their records are written, TorchRL checkpoints of the finished runs' actors
    and critics under ``checkpoints/``. With ``cfg.resume`` the runs already in ``results.jsonl`` are
    skipped (the settings must be the directory's); without it the file starts afresh.
    """
    validate(cfg)
    algorithm = get_algorithm(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with _exclusive(out_dir):
        return _run(cfg, algorithm, out_dir)


def _run(cfg: DictConfig, algorithm, out_dir: Path) -> dict:
    results = ResultsFile(out_dir / "results.jsonl")
    if cfg.resume and results.path.exists():
        _check_same_settings(cfg, out_dir)
    elif results.path.exists():
        results.path.unlink()
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(_without_hydra(cfg), resolve=True))  # load_policy reads it
    if not (out_dir / "commit").exists():  # the code the runs start on (a resume keeps the first)
        (out_dir / "commit").write_text(code_commit() + "\n")
    done = results.done_runs()
    todo = [i for i in range(cfg.runs) if i not in done]
    torch.set_num_threads(cfg.threads if cfg.threads is not None else default_threads())
    kept = f", {len(done)} kept from an earlier attempt" if done else ""
    _say(f"{cfg.algo.name} on {cfg.env.name}: {len(todo)} of {cfg.runs} runs to do{kept}; run directory {out_dir.resolve()}")
    if todo:
        algorithm.run(cfg, out_dir, results, todo)
    records = sorted((r for r in results.read() if r["run"] < cfg.runs), key=lambda r: r["run"])
    summary = summarize(records)
    settings = {"algo": cfg.algo.name, "env": cfg.env.name, "runs": cfg.runs, "seed": cfg.seed, **algorithm.settings(cfg)}
    if model_name(cfg) != "nominal":
        settings["model"] = OmegaConf.to_container(cfg.model)
    text = summary_markdown(summary, title=f"{cfg.algo.name} on {cfg.env.name}", settings=settings)
    (out_dir / "summary.md").write_text(text)
    _say(text)
    _say(f"records: {results.path.resolve()} (README.md says each field); this summary: {(out_dir / 'summary.md').resolve()}")
    return summary


def _say(text: str) -> None:
    """``text`` to the log where logging is set up to show it (``kdhp-train``: the console and the run
    directory's ``cli.log``), else to stdout."""
    if logging.getLogger().hasHandlers() and log.isEnabledFor(logging.INFO):
        log.info(text)
    else:
        print(text)


def default_threads() -> int:
    """``threads=null``: torch's default thread count, at most the CPUs this process may run on (torch counts
    the machine's cores, which a container or a CPU affinity may not give it)."""
    return max(1, min(torch.get_num_threads(), len(os.sched_getaffinity(0))))


@contextmanager
def _exclusive(out_dir: Path):
    """Hold ``out_dir/.lock`` for the experiment: a second experiment in the same directory stops at once
    (two would record every run twice)."""
    with open(out_dir / ".lock", "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "another process"
            raise RuntimeError(f"{out_dir} is in use by another experiment ({holder}); wait for it to end, or "
                               "give this one another directory") from None  # fmt: skip
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()}\n")
        f.flush()
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def code_commit() -> str:
    """The git commit of this package's source (``git describe --always --dirty``: a short hash, ``-dirty``
    with uncommitted changes), or ``unknown`` where the package is not a tracked part of a git checkout (a
    wheel install)."""
    here = Path(__file__).parent

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(here), *args], capture_output=True, text=True, check=True).stdout.strip()

    try:
        git("ls-files", "--error-unmatch", Path(__file__).name)  # a copy inside some other checkout is not its code
        return git("describe", "--always", "--dirty")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_settings(cfg: DictConfig) -> dict:
    """The config's settings that decide a run's results, flattened (``algo.critic.p0``: value): every key but
    Hydra's and ``NEUTRAL_KEYS`` (:func:`~torchrl_kdhp.training.config.result_settings`). Two run directories whose configs give the same settings hold runs of one
    experiment (a resume checks this; ``scripts/reproduce_paper.py`` finds a table's rows by it)."""
    flat = {}

    def walk(node, prefix):
        for k, v in node.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            else:
                flat[prefix + k] = v

    walk(result_settings(cfg), "")
    return flat


def _check_same_settings(cfg: DictConfig, out_dir: Path) -> None:
    """Resuming appends runs to the ones there: a ``ValueError`` naming the settings that differ from theirs
    (``config.yaml``), before any work. Directories from before ``config.yaml`` are not checked."""
    saved = out_dir / "config.yaml"
    if not saved.exists():
        return
    theirs, ours = run_settings(_named_algorithm(OmegaConf.load(saved))), run_settings(cfg)
    diff = [f"{k}: {theirs.get(k, '<absent>')!r} there, {ours.get(k, '<absent>')!r} now"
            for k in sorted(set(theirs) | set(ours)) if theirs.get(k, "<absent>") != ours.get(k, "<absent>")]  # fmt: skip
    if diff:
        raise ValueError(f"{out_dir} holds runs of other settings, so resuming there would mix them ("
                         + "; ".join(diff[:5]) + (f"; and {len(diff) - 5} more" if len(diff) > 5 else "")
                         + "): use another directory, or resume=false to start it afresh")  # fmt: skip


def _without_hydra(cfg: DictConfig) -> DictConfig:
    return OmegaConf.create({k: cfg[k] for k in cfg if k != "hydra"}) if "hydra" in cfg else cfg


def run_config(run_dir: str | Path) -> DictConfig:
    """The config an experiment's run directory was made with (its ``config.yaml``, or Hydra's
    ``.hydra/config.yaml``), checked by :func:`validate`."""
    run_dir = Path(run_dir)
    for name in ("config.yaml", ".hydra/config.yaml"):
        if (run_dir / name).exists():
            cfg = OmegaConf.load(run_dir / name)
            break
    else:
        raise FileNotFoundError(f"{run_dir} has neither config.yaml nor .hydra/config.yaml: not a run directory of "
                                "kdhp-train or run_experiment")  # fmt: skip
    cfg = _named_algorithm(cfg)
    validate(cfg)
    return cfg


def _named_algorithm(cfg: DictConfig) -> DictConfig:
    """A config written before configs named their algorithm gets ``algo.algorithm`` from its ``algo.name``
    (``kdhp_v0`` -> ``kdhp``: every preset then was its algorithm's name with a suffix)."""
    if "algo" in cfg and "algorithm" not in cfg.algo:
        cfg.algo.algorithm = str(cfg.algo.name).split("_")[0]
    return cfg


def load_agent(run_dir: str | Path, run: int = 0) -> tuple[nn.Module, nn.Module | None]:
    """Run ``run``'s final actor and critic, rebuilt from its run directory's config and checkpoint.

    The actor and critic are the run's alone (``batch_shape == ()``; ``actor[i]`` and ``critic[i]`` of the
    batched modules the experiment saved). A fixed controller (LQR) has no checkpoint: its policy module is
    rebuilt and the critic is None. An off-policy baseline gives its deterministic actor and its loss's
    Q-network(s) (``loss.qvalue_network`` or ``loss.value_network``).
    """
    cfg = run_config(run_dir)
    check("run", run, integer(0, cfg.runs - 1))
    cfg.compile = False  # a loaded policy acts eagerly; compile it yourself if you need speed
    algorithm, seed = get_algorithm(cfg), int(cfg.seed) + run
    if not algorithm.learns:
        return algorithm.build(cfg, build_env(cfg, [seed]), [seed]).actor, None
    checkpoints = Path(run_dir) / "checkpoints"
    if not isinstance(algorithm, OnlineAlgorithm):
        env = build_env(cfg, [seed])
        agent = algorithm.build_agent(cfg, training_env(cfg, env).action_spec[0], env.plant.state_dim)
        path = checkpoints / f"run_{run}"
        if not path.exists():
            raise FileNotFoundError(f"{path} does not exist: run {run} has no checkpoint (checkpoint=true saves one)")
        load_checkpoint(path, loss=agent.loss)
        critic = getattr(agent.loss, "qvalue_network", None) or getattr(agent.loss, "value_network", None)
        return agent.actor, critic
    groups = checkpoint_groups(checkpoints)
    for path, runs, seeds, _ in groups:  # the newest first
        if run in runs:
            env = build_env(cfg, seeds)
            agent = algorithm.build(cfg, env, seeds)
            parts = {"actor": agent.actor} | ({} if agent.critic is None else {"critic": agent.critic})
            load_checkpoint(path, **parts)
            j = runs.index(run)
            return agent.actor[j], None if agent.critic is None else agent.critic[j]
    raise KeyError(f"run {run} is in no checkpoint of {checkpoints}; they hold the runs "
                   f"{sorted(r for _, runs, _, _ in groups for r in runs)}")  # fmt: skip


def load_policy(run_dir: str | Path, run: int = 0) -> TensorDictModuleBase:
    """Run ``run``'s final policy as a TensorDict module (``observation`` -> ``action``), for ``env.rollout``
    and TorchRL's collectors: :func:`load_agent`'s actor, wrapped.

    Examples:
        >>> policy = load_policy("outputs/kdhp_cartpole/defaults", run=3)  # doctest: +SKIP
        >>> make_env("cartpole", seed=0).rollout(10_000, policy)  # doctest: +SKIP
    """
    actor, _ = load_agent(run_dir, run)
    if isinstance(actor, MLPActor):
        return make_actor_policy(actor)
    if isinstance(actor, TensorDictModuleBase):  # an off-policy baseline's actor
        return actor
    return TensorDictModule(actor, in_keys=["observation"], out_keys=["action"])  # a fixed controller's gain
