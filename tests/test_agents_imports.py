"""Inside ``agents/`` the modules import one way: the import graph is acyclic, each subpackage imports only the
ones below it (:data:`LAYERS`), and no module takes another's private names (tests/test_architecture.py checks the
layers between the packages).

Every import statement of every module is read, function-level ones included: ``import a.b``, ``from a.b import c``
(``c`` a module or a name) and relative imports. Importing ``a.b.c`` runs the packages ``a`` and ``a.b`` first, so
an import also depends on the packages above its module (those that are not above the importer itself).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "agents"
#: unit of ``agents`` (a subpackage or a top-level module) -> the other units it may import.
LAYERS = {
    "agents.saved": set(),
    "agents.scoring": set(),
    "agents.legacy": set(),
    "agents.registry": {"agents.saved"},
    "agents": {"agents.registry"},  # the package registers its kinds (by module name: it imports none of them)
    "agents.residual": {"agents.saved"},
    "agents.certified": {"agents.residual", "agents.saved", "agents.scoring"},
    "agents.formation": {"agents.residual", "agents.certified"},
    "agents.training": {"agents.residual", "agents.certified", "agents.saved", "agents.scoring", "agents.legacy"},
    "agents.pretrained": {"agents.registry", "agents.saved", "agents.certified", "agents.formation"},
    "agents.protocol": {"agents.training", "agents.registry", "agents.residual", "agents.scoring", "agents.pretrained"},
    "agents.zoo": {"agents.residual", "agents.saved"},
}


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(root: Path = ROOT, package: str = PACKAGE) -> dict[str, Path]:
    """Dotted name -> file of every module of ``package`` under ``root``."""
    return {module_name(path, root): path for path in sorted((root / package).rglob("*.py"))}


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _absolute(importer: str, path: Path, node: ast.ImportFrom) -> str:
    """The module a ``from … import`` names, relative ones resolved against the importer's package."""
    if node.level == 0:
        return node.module or ""
    parts = importer.split(".") if _is_package(path) else importer.split(".")[:-1]
    base = parts[: len(parts) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _with_packages(target: str, importer: str, known: set[str]) -> set[str]:
    """``target`` and the packages above it (those the import runs first), less the importer's own ancestors."""
    parts = target.split(".")
    prefixes = {".".join(parts[:i]) for i in range(1, len(parts) + 1)}
    ancestors = {".".join(importer.split(".")[:i]) for i in range(1, importer.count(".") + 2)}
    return {name for name in prefixes if name in known and name not in ancestors}


def imports(importer: str, path: Path, known: set[str]) -> tuple[set[str], list[str]]:
    """``(the project modules ``importer`` imports, the private names it imports from other modules)``."""
    edges: set[str] = set()
    private: list[str] = []
    module_aliases: dict[str, str] = {}  # a local name bound to a project module -> that module
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                edges |= _with_packages(alias.name, importer, known)
                if alias.asname:  # import a.b as c
                    module_aliases[alias.asname] = alias.name
                elif "." not in alias.name:  # import a
                    module_aliases[alias.name] = alias.name
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(importer, path, node)
            edges |= _with_packages(source, importer, known)
            for alias in node.names:
                submodule = f"{source}.{alias.name}"
                if submodule in known:  # from a.b import c, c a module
                    edges |= _with_packages(submodule, importer, known)
                    module_aliases[alias.asname or alias.name] = submodule
                elif alias.name.startswith("_") and source in known and source != importer:
                    private.append(f"from {source} import {alias.name}")
    for node in ast.walk(tree):  # module._name on a project module bound by an import
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.attr.startswith("_"):
            target = module_aliases.get(node.value.id)
            if target and not node.attr.startswith("__") and target != importer:
                private.append(f"{target}.{node.attr}")
    return edges - {importer}, private


def graph(root: Path = ROOT, package: str = PACKAGE) -> dict[str, set[str]]:
    found = modules(root, package)
    return {name: imports(name, path, set(found))[0] for name, path in found.items()}


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as ``[a, b, …, a]``, or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)) is not None:
                return cycle
        path.pop()
        state[node] = 2
        return None

    for start in sorted(edges):
        if start not in state and (cycle := visit(start)) is not None:
            return cycle
    return None


def test_the_agents_import_graph_has_no_cycle():
    cycle = find_cycle(graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def unit(module: str) -> str:
    return ".".join(module.split(".")[:2])


def test_each_subpackage_imports_only_the_layers_below_it():
    edges = graph()
    assert set(map(unit, edges)) == set(LAYERS), "a new unit of agents/: give it its row in LAYERS"
    wrong = {
        module: sorted(target for target in targets if unit(target) not in LAYERS[unit(module)] | {unit(module)})
        for module, targets in edges.items()
    }
    assert {module: targets for module, targets in wrong.items() if targets} == {}


def test_no_module_imports_another_modules_private_names():
    found = modules()
    private = {name: imports(name, path, set(found))[1] for name, path in found.items()}
    assert {name: names for name, names in private.items() if names} == {}


def test_the_graph_sees_every_kind_of_import(tmp_path):
    """Module- and function-level, ``import``, ``from … import`` of a module or a name, relative, the packages an
    import runs first; and the private names, imported or reached through a module."""
    root = tmp_path
    (root / "pkg" / "sub").mkdir(parents=True)
    (root / "pkg" / "__init__.py").write_text("")
    (root / "pkg" / "sub" / "__init__.py").write_text("from pkg.sub import leaf\n")
    (root / "pkg" / "sub" / "leaf.py").write_text("def f():\n    from ..top import _hidden\n")
    (root / "pkg" / "top.py").write_text("import pkg.other\n\ndef g():\n    from pkg.sub.leaf import f\n")
    (root / "pkg" / "other.py").write_text("from . import top\n\ntop._secret\n")
    (root / "pkg" / "plain.py").write_text("from pkg import other\n")
    edges = graph(root, "pkg")
    assert edges == {
        "pkg": set(),
        "pkg.sub": {"pkg.sub.leaf"},
        "pkg.sub.leaf": {"pkg.top"},
        "pkg.top": {"pkg.other", "pkg.sub", "pkg.sub.leaf"},
        "pkg.other": {"pkg.top"},
        "pkg.plain": {"pkg.other"},
    }
    cycle = find_cycle(edges)
    assert cycle is not None and cycle[0] == cycle[-1] and len(cycle) >= 3
    found = modules(root, "pkg")
    assert imports("pkg.sub.leaf", found["pkg.sub.leaf"], set(found))[1] == ["from pkg.top import _hidden"]
    assert imports("pkg.other", found["pkg.other"], set(found))[1] == ["pkg.top._secret"]


def test_a_graph_without_cycles_passes():
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


@pytest.mark.parametrize("name", ["agents.registry", "agents.saved", "agents.scoring", "agents.legacy"])
def test_the_shared_modules_import_no_learner(name):
    """The modules below the learners import none of them (the registry finds a kind's loader by name)."""
    found = modules()
    learners = {n for n in found if n.split(".")[1:2] in (["residual"], ["certified"], ["formation"], ["training"],
                                                          ["protocol"], ["zoo"])}  # fmt: skip
    assert imports(name, found[name], set(found))[0] & learners == set()
