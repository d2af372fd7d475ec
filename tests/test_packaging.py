"""The layout of the design: the configs at the top level, ``conf/``, shipped inside the wheel as
``torchrl_kdhp.conf``, so that ``kdhp-train`` works after a non-editable install, from any directory."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_package_list_names_every_package_of_the_source_tree():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "torchrl_kdhp").rglob("__init__.py")}
    assert listed == on_disk | {"torchrl_kdhp.conf"}
    assert (ROOT / "conf" / "__init__.py").exists() and not (ROOT / "torchrl_kdhp" / "conf").exists()


def test_an_installed_wheel_carries_the_configs_and_trains_from_another_directory(tmp_path):
    src = tmp_path / "src"  # a copy of the tracked tree: building writes build/ and *.egg-info where it runs
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    for name in files:
        if name.startswith("docs/results/"):
            continue  # run records: not part of the package
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, src / name)
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(src)],
                   check=True, capture_output=True)  # fmt: skip
    (wheel,) = wheels.glob("torchrl_kdhp-*.whl")
    shipped = {n for n in zipfile.ZipFile(wheel).namelist() if n.startswith("torchrl_kdhp/conf/")}
    configs = {"torchrl_kdhp/conf/" + p.relative_to(ROOT / "conf").as_posix() for p in (ROOT / "conf").rglob("*.yaml")}
    assert configs and configs <= shipped and "torchrl_kdhp/conf/__init__.py" in shipped

    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
                   check=True, capture_output=True)  # fmt: skip
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": str(target)}  # ahead of the editable install's finder
    where = subprocess.run([sys.executable, "-c", "import torchrl_kdhp.conf as c; print(c.__file__)"], cwd=elsewhere,
                           env=env, capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    assert Path(where).is_relative_to(target)
    run = subprocess.run(
        [sys.executable, "-m", "torchrl_kdhp", "algo=lqr", "runs=1", "max_trials=1", "env.max_steps=200", "eval.states=2",
         "eval.balance_steps=300", "threads=1", "progress=false", "hydra.run.dir=run"],
        cwd=elsewhere, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    assert (elsewhere / "run" / "results.jsonl").read_text().strip()
