"""``kdhp-train`` (also ``python -m torchrl_kdhp``): the Hydra entry point (its configs: the top-level ``conf/``, installed as the package ``torchrl_kdhp.conf``)."""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from torchrl_kdhp.experiment import run_experiment, validate


@hydra.main(version_base=None, config_path="pkg://torchrl_kdhp.conf", config_name="config")
def main(cfg: DictConfig) -> None:
    """Train ``cfg.algo`` on ``cfg.env`` under the paper's protocol; results go to Hydra's run directory.

    A config error is one line on stderr (exit status 2), before any work, and leaves no run directory.
    """
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        validate(cfg)
    except (ValueError, TypeError) as err:
        print(f"kdhp-train: {err}", file=sys.stderr)
        if {p.name for p in out_dir.iterdir()} <= {".hydra", "cli.log"}:  # only what Hydra wrote: remove it
            shutil.rmtree(out_dir, ignore_errors=True)
        sys.exit(2)
    run_experiment(cfg, out_dir)


if __name__ == "__main__":
    main()
