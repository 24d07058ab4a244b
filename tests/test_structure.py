"""The package's import structure: no circle, lazy imports inside functions included, and the ground floor."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx  # a dependency of torch

import sb3_modt

PACKAGE = Path(sb3_modt.__file__).parent


def _modules(root: Path) -> dict[str, Path]:
    found = {}
    for path in root.rglob("*.py"):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        found[".".join(parts)] = path
    return found


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The module a dotted name lives in (``sb3_modt.data.load_dataset`` -> ``sb3_modt.data``)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skipped = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skipped.update(id(inner) for inner in ast.walk(node))
    return skipped


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere in its file (``TYPE_CHECKING`` blocks aside).

    ``from a.b import c`` is an edge to ``a.b.c`` where that is a module, else to ``a.b``.
    """
    modules = _modules(root)
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        tree = ast.parse(path.read_text())
        skipped = _type_checking_nodes(tree)
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        edges: set[str | None] = set()
        for node in ast.walk(tree):
            if id(node) in skipped:
                continue
            if isinstance(node, ast.Import):
                edges.update(_resolve(alias.name, modules) for alias in node.names if alias.name.startswith("sb3_modt"))
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    prefix = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*prefix, base] if base else prefix)
                if base.startswith("sb3_modt"):
                    for alias in node.names:
                        full = f"{base}.{alias.name}"
                        edges.add(full if full in modules else _resolve(base, modules))
        graph[module] = {edge for edge in edges if edge is not None and edge != module}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module."""
    digraph = nx.DiGraph([(module, imported) for module, edges in graph.items() for imported in edges])
    return sorted(sorted(component) for component in nx.strongly_connected_components(digraph) if len(component) > 1)


def test_the_detector_finds_a_circle_through_a_lazy_import(tmp_path: Path) -> None:
    package = tmp_path / "sb3_modt"
    (package / "data").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "data" / "__init__.py").write_text("from sb3_modt.data.loading import load\n")
    (package / "data" / "loading.py").write_text("def load():\n    from sb3_modt.data import registry\n")
    (package / "data" / "registry.py").write_text("from sb3_modt.data.loading import load\n")
    assert circles(import_graph(package)) == [["sb3_modt.data.loading", "sb3_modt.data.registry"]]
    (package / "data" / "registry.py").write_text("import json\n")
    assert circles(import_graph(package)) == []


def test_the_package_imports_form_no_circle() -> None:
    graph = import_graph()
    assert "sb3_modt.data.loading" in graph["sb3_modt.data"]  # the graph sees the package's real imports
    assert circles(graph) == []


def test_the_atomic_writer_is_the_ground_floor() -> None:
    assert import_graph()["sb3_modt.files"] == set()
