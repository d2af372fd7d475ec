"""A fuzz of kdhp-train's config: every numeric key, one bad or extreme value at a time, through the config check.

For each algorithm and plant, each numeric leaf of the composed config (list entries included) takes each value
of :data:`VALUES` in turn; :func:`torchrl_kdhp.validate` must either accept it or reject it with a ``ValueError``
or ``TypeError`` whose message names the key. Anything else (another exception, a rejection that does not name
the key) is a failure. With ``--run-accepted`` every accepted value also runs a short experiment (one run, one
short trial, a two-state frozen test), which must finish without an exception.

    python scripts/config_fuzz.py                      # the check alone: counts per algorithm and plant
    python scripts/config_fuzz.py --run-accepted       # and a short run of every accepted value
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import tempfile
import traceback
from dataclasses import dataclass, field

from hydra import compose, initialize_config_module
from omegaconf import DictConfig, OmegaConf

from torchrl_kdhp import run_experiment, validate

VALUES = (-1, 0, 0.5, 3, 1e308, float("nan"), float("inf"), -float("inf"), "x", True, None)
SHORT = ["runs=1", "max_trials=1", "env.max_steps=50", "eval.states=2", "eval.balance_steps=300", "progress=false",
         "checkpoint=false", "threads=1", "algo.step_budget=200", "algo.eval_every=100", "algo.init_random_frames=50"]  # fmt: skip


@dataclass
class Outcome:
    tried: int = 0
    accepted: int = 0
    rejected: int = 0
    failures: list[str] = field(default_factory=list)  # what broke the rule, one line each
    ran: int = 0


def compose_config(*overrides: str) -> DictConfig:
    with initialize_config_module(config_module="torchrl_kdhp.conf", version_base=None):
        return compose(config_name="config", overrides=list(overrides))


def numeric_keys(cfg: DictConfig) -> list[str]:
    """The dotted keys of every int or float leaf (not bool), ``a.b[2]`` for a list's entries; the paper
    experiment's description (``experiment``) left out."""
    keys = []

    def walk(node, prefix):
        items = node.items() if isinstance(node, dict) else enumerate(node)
        for k, v in items:
            key = f"{prefix}[{k}]" if isinstance(node, list) else (f"{prefix}.{k}" if prefix else str(k))
            if isinstance(v, (dict, list)):
                walk(v, key)
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                keys.append(key)

    walk({k: v for k, v in OmegaConf.to_container(cfg, resolve=True).items() if k not in ("hydra", "experiment")}, "")
    return keys


def _set(cfg: DictConfig, key: str, value) -> DictConfig:
    new = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    if key.endswith("]"):
        head, index = key[:-1].rsplit("[", 1)
        OmegaConf.select(new, head)[int(index)] = value
    else:
        OmegaConf.update(new, key, value, merge=False)
    return new


def _names(err: Exception, key: str) -> bool:
    """Whether the error's message names ``key`` (a list entry's list is enough)."""
    text = str(err)
    return key.split("[")[0] in text


def fuzz(algo: str, env: str, *, run_accepted: bool = False, values=VALUES, keys: tuple[str, ...] | None = None) -> Outcome:
    """Fuzz one algorithm on one plant: every numeric key (or those starting with one of ``keys``) x ``values``."""
    base = compose_config(f"algo={algo}", f"env={env}")
    present = _keys_of(base)
    short = compose_config(f"algo={algo}", f"env={env}", *[o for o in SHORT if o.split("=")[0] in present])
    out = Outcome()
    for key in numeric_keys(base):
        if keys is not None and not key.startswith(keys):
            continue
        for value in values:
            out.tried += 1
            cfg = _set(base, key, value)
            try:
                validate(cfg)
            except (ValueError, TypeError) as err:
                out.rejected += 1
                if not _names(err, key):
                    out.failures.append(f"{key}={value!r}: the rejection does not name the key: {err}")
                continue
            except Exception as err:  # noqa: BLE001 - what the fuzz looks for
                out.failures.append(f"{key}={value!r}: {type(err).__name__} in the check: {err}")
                continue
            out.accepted += 1
            if run_accepted:
                out.ran += 1
                run_cfg = _set(short, key, value)
                try:
                    with tempfile.TemporaryDirectory() as d, contextlib.redirect_stdout(io.StringIO()):
                        run_experiment(run_cfg, d)
                except (ValueError, TypeError) as err:
                    if not _names(err, key):
                        out.failures.append(f"{key}={value!r}: accepted, then the run failed: {type(err).__name__}: {err}")
                except Exception as err:  # noqa: BLE001
                    tb = traceback.format_exception(err)[-1].strip()
                    out.failures.append(f"{key}={value!r}: accepted, then the run failed: {tb}")
    return out


def _keys_of(cfg: DictConfig) -> set[str]:
    """Every dotted key of ``cfg``, mappings included."""
    flat = set()

    def walk(node, prefix):
        for k, v in node.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(v, key + ".")
            flat.add(key)

    walk(OmegaConf.to_container(cfg, resolve=False), "")
    return flat


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algos", nargs="+", default=["kdhp", "khdp", "dhp", "hdp", "gdhp", "adhdp", "lqr", "mppi", "td3", "sac", "ddpg"])
    p.add_argument("--envs", nargs="+", default=["cartpole", "double_cartpole", "cartpole_real", "double_cartpole_real"])
    p.add_argument("--run-accepted", action="store_true")
    args = p.parse_args(argv)
    total = Outcome()
    for algo in args.algos:
        for env in args.envs:
            o = fuzz(algo, env, run_accepted=args.run_accepted)
            print(json.dumps({"algo": algo, "env": env, "tried": o.tried, "accepted": o.accepted, "rejected": o.rejected,
                              "ran": o.ran, "failures": o.failures}), flush=True)  # fmt: skip
            for name in ("tried", "accepted", "rejected", "ran"):
                setattr(total, name, getattr(total, name) + getattr(o, name))
            total.failures += o.failures
    print(f"total: tried {total.tried}, accepted {total.accepted}, rejected with a message naming the key "
          f"{total.rejected}, accepted and run {total.ran}, failures {len(total.failures)}")  # fmt: skip
    if total.failures:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
