"""The packages depend one way: pbc_envs <- baselines <- pbc_eval <- agents (<- the scripts and CLIs on top).

Every import statement of every module is read, function-level ones included, so a lazy import that goes the
wrong way fails here too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: package -> the project packages it may import (besides itself).
ALLOWED = {
    "pbc_envs": set(),
    "baselines": {"pbc_envs"},
    "pbc_eval": {"pbc_envs", "baselines"},
    "agents": {"pbc_envs", "baselines", "pbc_eval"},
}


def imported_packages(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names & set(ALLOWED)


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_lower_layers(package: str) -> None:
    wrong = {
        str(path.relative_to(ROOT)): sorted(imported_packages(path) - ALLOWED[package] - {package})
        for path in sorted((ROOT / package).rglob("*.py"))
    }
    assert {module: names for module, names in wrong.items() if names} == {}


def test_the_check_sees_lazy_imports(tmp_path: Path) -> None:
    module = tmp_path / "module.py"
    module.write_text("def f():\n    from agents.residual import load_agent\n    import baselines.policy\n")
    assert imported_packages(module) == {"agents", "baselines"}
