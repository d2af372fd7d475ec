"""``kdhp-train``: the Hydra entry point (configs in ``torchrl_kdhp/conf``)."""
from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from torchrl_kdhp.experiment import run_experiment


@hydra.main(version_base=None, config_path="conf", config_name="config")
def main(cfg: DictConfig) -> None:
    """Train ``cfg.algo`` on ``cfg.env`` under the paper's protocol; results go to Hydra's run directory."""
    run_experiment(cfg, HydraConfig.get().runtime.output_dir)


if __name__ == "__main__":
    main()
