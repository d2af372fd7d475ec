"""``kdhp-train`` (also ``python -m torchrl_kdhp``): the Hydra entry point (its configs: the top-level ``conf/``,
installed as the package ``torchrl_kdhp.conf``). ``kdhp-train --help-keys [overrides]`` lists every key of the
composed config with its value and meaning."""
from __future__ import annotations

import re
import shutil
import sys
from importlib.resources import files
from pathlib import Path

import hydra
from hydra import compose, initialize_config_module
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from torchrl_kdhp.experiment import run_experiment, validate

# ``${or_else:a,b}``: a, or b where a is empty (the default run directory of a command with no overrides)
OmegaConf.register_new_resolver("or_else", lambda value, default: value if value else default, replace=True)

_KEY_LINE = re.compile(r"^(?P<indent> *)(?P<key>[A-Za-z_]\w*):(?P<value>[^#]*)(#\s*(?P<comment>.*))?$")


def yaml_comments(text: str, prefix: str = "") -> dict[str, str]:
    """``{dotted key: its end-of-line comment}`` of a config file's ``key: value  # comment`` lines (the
    ``defaults`` list and the ``hydra`` block left out), nested by indentation under ``prefix``.

    Examples:
        >>> yaml_comments("a: 1  # one\\nb:\\n  c: 2   # two\\n", prefix="x.")
        {'x.a': 'one', 'x.b.c': 'two'}
    """
    comments, stack = {}, []  # stack: (indent, key) of the mappings above the current line
    for line in text.splitlines():
        m = _KEY_LINE.match(line)
        if m is None:
            continue
        indent = len(m["indent"])
        while stack and stack[-1][0] >= indent:
            stack.pop()
        path = [k for _, k in stack] + [m["key"]]
        if path[0] in ("defaults", "hydra"):
            continue
        if m["comment"]:
            comments[prefix + ".".join(path)] = m["comment"].strip()
        if not m["value"].strip():  # a mapping: its keys follow, indented
            stack.append((indent, m["key"]))
    return comments


def key_help(overrides: list[str]) -> str:
    """Every key of the config ``kdhp-train overrides`` would run, ``key = value  # meaning``, the meanings read
    from the config files' comments (each algorithm's, plant's, kernel's and model's own file for ``algo.``, ``env.``,
    ``kernel.`` and ``model.``)."""
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        cfg = compose(config_name="config", overrides=overrides, return_hydra_config=True)
    choices = cfg.hydra.runtime.choices
    conf = files("torchrl_kdhp.conf")
    groups = (("env", "env."), ("algo", "algo."), ("kernel", "kernel."), ("model", "model."))
    sources = [("config.yaml", "")]  # later sources win: the chosen files over the parts they inherit
    for group, prefix in groups:  # a group's other files first: a file may inherit another's keys
        chosen = f"{choices[group]}.yaml"
        sources += [(f"{group}/{p.name}", prefix) for p in sorted(conf.joinpath(group).iterdir(), key=lambda p: p.name)
                    if p.name.endswith(".yaml") and p.name != chosen]  # fmt: skip
    sources += [("algo_parts/actor.yaml", "algo.actor."), ("algo_parts/offpolicy.yaml", "algo.")]
    sources += [(f"{group}/{choices[group]}.yaml", prefix) for group, prefix in groups]
    pair = f"{choices['algo']}_{choices['env']}"  # the per-plant files set keys of the whole config (@package _global_)
    sources += [(f"algo_env/{pair}.yaml", ""), (f"algo_env_kernel/{pair}_{choices['kernel']}.yaml", "")]
    comments = {}
    for name, prefix in sources:  # later sources win
        path = conf.joinpath(name)
        if path.is_file():
            comments |= yaml_comments(path.read_text(), prefix)
    lines = [f"kdhp-train's keys for {' '.join(overrides) or 'the defaults'} (algo={choices['algo']}, env={choices['env']}, "
             f"kernel={choices['kernel']}); override any as key=value:", ""]  # fmt: skip

    def walk(node, prefix):
        for key, value in node.items():
            dotted = f"{prefix}{key}"
            if isinstance(value, dict):
                walk(value, dotted + ".")
                continue
            text = f"{dotted} = {value!r}" if not isinstance(value, list) else f"{dotted} = {value}"
            lines.append(f"{text:<48}  # {comments[dotted]}" if dotted in comments else text)

    walk({k: v for k, v in OmegaConf.to_container(cfg, resolve=False).items() if k != "hydra"}, "")
    lines += ["", "The rules each key must meet: torchrl_kdhp.training.config.ExperimentConfig, each algorithm's schema in "
              "torchrl_kdhp/algorithms/, each kernel's in torchrl_kdhp/kernels.py; README.md defines the records' fields."]  # fmt: skip
    return "\n".join(lines)


@hydra.main(version_base=None, config_path="pkg://torchrl_kdhp.conf", config_name="config")
def _hydra_main(cfg: DictConfig) -> None:
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        validate(cfg)
    except (ValueError, TypeError) as err:
        print(f"kdhp-train: {err}", file=sys.stderr)
        if {p.name for p in out_dir.iterdir()} <= {".hydra", "cli.log"}:  # only what Hydra wrote: remove it
            shutil.rmtree(out_dir, ignore_errors=True)
        sys.exit(2)
    run_experiment(cfg, out_dir)


def main() -> None:
    """Train ``cfg.algo`` on ``cfg.env`` under the paper's protocol; results go to Hydra's run directory.

    A config error is one line on stderr (exit status 2), before any work, and leaves no run directory.
    ``--help-keys`` (with any overrides) prints every key, its value and its meaning instead.
    """
    if "--help-keys" in sys.argv[1:]:
        print(key_help([a for a in sys.argv[1:] if a != "--help-keys"]))
        return
    _hydra_main()


if __name__ == "__main__":
    main()
