"""The paper's experiment configs (conf/experiment): every row composes, validates and matches its sweep."""
from __future__ import annotations

import itertools
from importlib.resources import files

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from torchrl_kdhp.experiment import validate

from script_loader import SCRIPTS, load_script

EXPERIMENTS = sorted(p.name[:-5] for p in files("torchrl_kdhp.conf").joinpath("experiment").iterdir() if p.name.endswith(".yaml"))


def _compose(overrides):
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        return compose(config_name="config", overrides=overrides)


def test_every_table_has_a_config():
    assert EXPERIMENTS == ["kernels", "table1", "table2", "table3", "table4", "table5"]


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_rows_compose_validate_and_match_the_hydra_sweep(name):
    raw = OmegaConf.load(files("torchrl_kdhp.conf").joinpath(f"experiment/{name}.yaml"))
    spec = raw.experiment
    assert spec.name == name and spec.title
    rows = []
    for cell in spec.cells:
        cfg = _compose([f"+experiment={name}", *cell.overrides])
        validate(cfg)
        assert set(cell.paper) <= set(spec.paper_columns)  # each paper number has a column
        rows.append(cfg)
    assert len({OmegaConf.to_yaml(c) for c in rows}) == len(rows)  # no two rows are the same experiment
    params = OmegaConf.select(raw, "hydra.sweeper.params")
    if params is None:
        return
    # `kdhp-train -m +experiment=<name>` sweeps rows of the table (a row with overrides of its own may
    # need its own command, which the config names)
    grid = [[f"{k}={v.strip()}" for v in str(vals).split(",")] for k, vals in params.items()]
    swept = {OmegaConf.to_yaml(_compose([f"+experiment={name}", *combo])) for combo in itertools.product(*grid)}
    assert swept <= {OmegaConf.to_yaml(c) for c in rows}
    # every row the sweep leaves out is one with overrides of its own, beyond the algorithm's choice
    left_out = [cell for cell, c in zip(spec.cells, rows, strict=True) if OmegaConf.to_yaml(c) not in swept]
    assert all(len(cell.overrides) > 1 for cell in left_out), [cell.name for cell in left_out]


def test_the_run_directory_name_leaves_out_the_neutral_keys():
    """conf/config.yaml's override_dirname.exclude_keys and training.config.NEUTRAL_KEYS name the same keys
    (``experiment`` aside: ``+experiment=...`` sets the seeds and runs of a table, so it names the directory),
    so the same settings resume in the same directory whatever the neutral keys say."""
    from torchrl_kdhp.training.config import NEUTRAL_KEYS

    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", return_hydra_config=True)
    excluded = set(cfg.hydra.job.config.override_dirname.exclude_keys)
    assert set(NEUTRAL_KEYS) - {"experiment"} <= excluded and excluded - set(NEUTRAL_KEYS) == {"algo", "env"}


def test_every_committed_table_row_is_found_under_its_settings():
    # scripts/reproduce_paper.py finds a row's records by a hash of its settings: a setting added to a config after
    # the rows were recorded must leave them out at its default (training.config.LATER_DEFAULTS), or the script
    # would find no records for the committed rows and run them all again
    script = load_script("reproduce_paper")
    missing = []
    for table in script.TABLES:
        for cell in script.experiment_spec(table).cells:
            directory = script.run_dir(SCRIPTS.parent / "docs" / "results" / "paper_runs", script.cell_config(table, list(cell.overrides), None))
            if not (directory / "results.jsonl").exists():
                missing.append(f"{table}: {cell.name} ({directory.name})")
    assert not missing, missing
