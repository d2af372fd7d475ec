"""TorchRL checkpoints that load right or not at all: each saved with the SHA-256 of its files, checked on load."""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from torchrl.checkpoint import Checkpoint

SUMS = "sha256.json"


def _digests(path: Path) -> dict[str, str]:
    return {
        str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(path.rglob("*")) if p.is_file() and p.name != SUMS
    }  # fmt: skip


def save_checkpoint(path: str | Path, **components) -> None:
    """``torchrl.checkpoint.Checkpoint(**components).save(path)``, then ``path/sha256.json``: the digest of every
    file, written last (a checkpoint without it was interrupted while saving)."""
    path = Path(path)
    Checkpoint(**components).save(path)
    tmp = path / (SUMS + ".tmp")
    tmp.write_text(json.dumps(_digests(path), indent=1))
    os.replace(tmp, path / SUMS)


def verify_checkpoint(path: str | Path) -> None:
    """Raise ``ValueError`` naming the first file of the checkpoint ``path`` that is missing or differs from
    what was saved (a truncated tensor, a file edited since), or when the save never finished. A checkpoint
    from before the digests were written is not checked."""
    path = Path(path)
    sums = path / SUMS
    if not sums.exists():
        if (path / (SUMS + ".tmp")).exists():
            raise ValueError(f"checkpoint {path} was not completely saved (its {SUMS} was never written)")
        return
    saved, now = json.loads(sums.read_text()), _digests(path)
    for name, digest in saved.items():
        if name not in now:
            raise ValueError(f"checkpoint {path} is missing {name}")
        if now[name] != digest:
            raise ValueError(f"checkpoint {path}: {name} is not the file that was saved (truncated or changed)")


def load_checkpoint(path: str | Path, **components) -> Checkpoint:
    """:func:`verify_checkpoint`, then ``Checkpoint(**components).load(path, components=list(components))``:
    the components are loaded in place; plain values (``runs=None``) come back in ``.values``."""
    verify_checkpoint(path)
    return Checkpoint(**components).load(path, components=list(components))


def checkpoint_groups(directory: str | Path) -> list[tuple[Path, list[int], list[int], list[int]]]:
    """The batched checkpoints of an experiment's ``checkpoints/`` directory (``group_<k>_runs_<a>-<b>``), the newest
    first, each ``(path, runs, seeds, newest)``: ``newest`` the positions of the runs whose newest checkpoint it is (a
    run killed after its checkpoint and before its record ran again on resume, and is in a later group too)."""
    directory = Path(directory)
    groups, seen = [], set()
    for path in sorted(directory.iterdir(), reverse=True) if directory.is_dir() else []:
        values = load_checkpoint(path, runs=None, seeds=None).values
        runs, seeds = [int(r) for r in values["runs"]], [int(s) for s in values["seeds"]]
        groups.append((path, runs, seeds, [k for k, r in enumerate(runs) if r not in seen]))
        seen |= set(runs)
    return groups
