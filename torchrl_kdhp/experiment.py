"""One experiment: its config checked, its algorithm's runs in a run directory, the summary."""
from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.checkpoint import Checkpoint

from torchrl_kdhp.actors import MLPActor, make_actor_policy
from torchrl_kdhp.algorithms import OnlineAlgorithm, get_algorithm
from torchrl_kdhp.kernels import check_kernel_config
from torchrl_kdhp.training.agents import build_env
from torchrl_kdhp.training.config import check_experiment
from torchrl_kdhp.training.offpolicy import training_env
from torchrl_kdhp.training.results import ResultsFile, summarize, summary_markdown
from torchrl_kdhp.validation import check, integer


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

    Writes ``results.jsonl`` (one record per run, appended when the run ends, so an interrupted experiment
    keeps every finished run), ``summary.md``, TorchRL CSV logs under ``csv/`` and a TorchRL checkpoint of the
    final actor and critic of every run under ``checkpoints/``. With ``cfg.resume`` the runs already in
    ``results.jsonl`` are skipped; without it the file starts afresh.
    """
    validate(cfg)
    algorithm = get_algorithm(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(_without_hydra(cfg), resolve=True))  # load_policy reads it
    results = ResultsFile(out_dir / "results.jsonl")
    if not cfg.resume and results.path.exists():
        results.path.unlink()
    done = results.done_runs()
    todo = [i for i in range(cfg.runs) if i not in done]
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    if todo:
        algorithm.run(cfg, out_dir, results, todo)
    records = sorted((r for r in results.read() if r["run"] < cfg.runs), key=lambda r: r["run"])
    summary = summarize(records)
    settings = {"algo": cfg.algo.name, "env": cfg.env.name, "runs": cfg.runs, "seed": cfg.seed, **algorithm.settings(cfg)}
    text = summary_markdown(summary, title=f"{cfg.algo.name} on {cfg.env.name}", settings=settings)
    (out_dir / "summary.md").write_text(text)
    print(text)
    return summary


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
    if "algorithm" not in cfg.algo:  # written before configs named their algorithm: kdhp_v0 -> kdhp, ...
        cfg.algo.algorithm = str(cfg.algo.name).split("_")[0]
    validate(cfg)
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
        Checkpoint(loss=agent.loss, seed=None).load(path, components=["loss"])
        critic = getattr(agent.loss, "qvalue_network", None) or getattr(agent.loss, "value_network", None)
        return agent.actor, critic
    saved = {}
    for path in sorted(checkpoints.iterdir()) if checkpoints.is_dir() else []:
        values = Checkpoint(runs=None, seeds=None).load(path, components=["runs", "seeds"]).values
        runs, seeds = [int(r) for r in values["runs"]], [int(s) for s in values["seeds"]]
        saved[path] = runs
        if run in runs:
            env = build_env(cfg, seeds)
            agent = algorithm.build(cfg, env, seeds)
            parts = {"actor": agent.actor} | ({} if agent.critic is None else {"critic": agent.critic})
            Checkpoint(**parts).load(path, components=list(parts))
            j = runs.index(run)
            return agent.actor[j], None if agent.critic is None else agent.critic[j]
    raise KeyError(f"run {run} is in no checkpoint of {checkpoints}; they hold the runs "
                   f"{sorted(r for runs in saved.values() for r in runs)}")  # fmt: skip


def load_policy(run_dir: str | Path, run: int = 0) -> TensorDictModuleBase:
    """Run ``run``'s final policy as a TensorDict module (``observation`` -> ``action``), for ``env.rollout``
    and TorchRL's collectors: :func:`load_agent`'s actor, wrapped.

    Examples:
        >>> policy = load_policy("outputs/kdhp_cartpole/2026-12-17_08-00-00", run=3)  # doctest: +SKIP
        >>> make_env("cartpole", seed=0).rollout(10_000, policy)  # doctest: +SKIP
    """
    actor, _ = load_agent(run_dir, run)
    if isinstance(actor, MLPActor):
        return make_actor_policy(actor)
    if isinstance(actor, TensorDictModuleBase):  # an off-policy baseline's actor
        return actor
    return TensorDictModule(actor, in_keys=["observation"], out_keys=["action"])  # a fixed controller's gain
