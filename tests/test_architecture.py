"""The layering of docs/architecture.md, checked on every module's imports, and no name dispatch below the registry."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

import torchrl_kdhp
from torchrl_kdhp.algorithms import ALGORITHMS

PACKAGE = Path(torchrl_kdhp.__file__).parent

CHECKS = {"validation", "_compile"}  # the bottom layer: every other part may use it
CORE = {"plants", "kernels", "nets", "actors", "critics", "envs", "control", "models"}
# what each part may import of ours beside CHECKS (a module may always import from its own part)
ALLOWED = {
    "validation": set(),
    "_compile": set(),
    "plants": set(),
    "kernels": set(),
    "nets": set(),
    "actors": {"nets"},
    "critics": {"kernels", "nets"},
    "envs": {"plants"},
    "models": {"plants", "nets"},
    "control": {"plants", "envs", "actors", "critics", "kernels", "nets"},
    "objectives": {"actors", "critics", "kernels", "nets", "plants"},
    "baselines": set(),
    "training": CORE | {"objectives"},
    "algorithms": CORE | {"objectives", "baselines", "training"},
    "experiment": {"algorithms", "training", "kernels", "actors"},
    "cli": {"experiment"},
    "__main__": {"cli"},
}


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def _part(path: Path) -> str:
    return path.relative_to(PACKAGE).parts[0].removesuffix(".py")


def _imports_of_ours(path: Path) -> set[str]:
    parts = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        for name in names:
            if name.startswith("torchrl_kdhp."):
                parts.add(name.split(".")[1])
    return parts


@pytest.mark.parametrize("path", [p for p in _modules() if p.name != "__init__.py" or p.parent != PACKAGE],
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_each_module_imports_only_the_layers_below_it(path):
    part = _part(path)
    assert part in ALLOWED, f"{path}: a new part of the package; add it to docs/architecture.md and to ALLOWED"
    allowed = ALLOWED[part] | {part} | (CHECKS if part not in CHECKS else set())
    wrong = _imports_of_ours(path) - allowed
    assert not wrong, f"{path.relative_to(PACKAGE)} imports {sorted(wrong)}, which {part} must not"


@pytest.mark.parametrize("part", ["training", "baselines", "objectives", "experiment", "cli"])
def test_no_module_below_the_registry_tests_an_algorithm_name(part):
    # the loops, the losses and the experiment get an agent or ask the Algorithm; none compares cfg.algo.name
    names = set(ALGORITHMS) | {"kdhp_v0", "kdhp_v1", "kdhp_v2", "kdhp_v3", "kdhp_v4", "kdhp_paper", "dhp_paper"}
    paths = [PACKAGE / f"{part}.py"] if (PACKAGE / f"{part}.py").exists() else sorted((PACKAGE / part).rglob("*.py"))
    for path in paths:
        found = {n.value for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Constant) and n.value in names}
        assert not found, f"{path.relative_to(PACKAGE)} names the algorithms {sorted(found)}"
