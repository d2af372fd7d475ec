"""One experiment: its config checked, its algorithm's runs in a run directory, the summary."""
from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import DictConfig

from torchrl_kdhp.algorithms import get_algorithm
from torchrl_kdhp.kernels import check_kernel_config
from torchrl_kdhp.training.config import check_experiment
from torchrl_kdhp.training.results import ResultsFile, summarize, summary_markdown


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
