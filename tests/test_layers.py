"""The package's layers point down: every import of cropnerf_ns, module-level and inside functions, read from the
source (AST), never imported.

data, masks -> model -> export -> counting, with outputs below the viewer and the CLI, batch (a field's manifest
and tables) below the CLI, and cli on top: nothing outside ``cli/`` imports it, no two packages import each other
(directly or round a longer loop), and the counting, outputs and batch packages stay free of torch and nerfstudio
(they count and write any point cloud, and a field's tables, without them).
"""

from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "cropnerf_ns"
PACKAGES = ("data", "masks", "model", "export", "counting", "outputs", "synthetic", "batch", "cli", "method_configs")
"""The sub-packages whose imports form the layer graph."""
LIGHT = ("counting", "outputs", "batch")
"""Sub-packages that must not import torch or nerfstudio."""
HEAVY = ("torch", "nerfstudio")


def imported_modules(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``source`` (module ``module``), at any depth; relative
    imports resolved, ``from a import b`` counted as ``a.b`` (b may be a sub-module) and as ``a``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = module.split(".")
                anchor = parts if is_package else parts[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            found.append((node.lineno, base))
            found += [(node.lineno, f"{base}.{alias.name}") for alias in node.names if alias.name != "*"]
    return found


def package_imports(root: Path = PACKAGE) -> list[tuple[str, int, str]]:
    """(file relative to the package's parent, line, imported module) for every import under ``root``."""
    rows = []
    files = [Path(folder) / name for folder, _, names in os.walk(root, followlinks=True) for name in names]
    for path in sorted(p for p in files if p.suffix == ".py"):
        relative = path.relative_to(root.parent).with_suffix("")
        is_package = relative.name == "__init__"
        module = ".".join(relative.parts[:-1] if is_package else relative.parts)
        for line, name in imported_modules(path.read_text(), module, is_package):
            rows.append((str(path.relative_to(root.parent)), line, name))
    return rows


def sub_package(name: str) -> str | None:
    """The sub-package of PACKAGES a ``cropnerf_ns.x...`` module (or file path) belongs to, else None."""
    parts = name.replace("/", ".").split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "cropnerf_ns" and parts[1] in PACKAGES else None


def package_graph(rows: list[tuple[str, int, str]]) -> dict[str, set[str]]:
    """Sub-package -> the other sub-packages it imports."""
    graph: dict[str, set[str]] = {p: set() for p in PACKAGES}
    for file, _, name in rows:
        source, target = sub_package(file), sub_package(name)
        if source and target and source != target:
            graph[source].add(target)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One import loop per strongly connected group of two or more sub-packages (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = []
            while True:
                member = stack.pop()
                group.append(member)
                if member == node:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return groups


def layer_problems(rows: list[tuple[str, int, str]]) -> list[str]:
    """Every breach of the layers, one line each (file:line and what it imports)."""
    problems = []
    for file, line, name in rows:
        source = sub_package(file)
        if sub_package(name) == "cli" and source != "cli":
            problems.append(f"{file}:{line}: imports {name}, but only cli/ may import the CLI")
        if source in LIGHT and name.split(".")[0] in HEAVY:
            problems.append(f"{file}:{line}: imports {name}; {source}/ stays free of torch and nerfstudio")
    for group in cycles(package_graph(rows)):
        edges = sorted(
            f"{file}:{line} -> {name}" for file, line, name in rows
            if sub_package(file) in group and sub_package(name) in group and sub_package(file) != sub_package(name)
        )
        problems.append(f"import cycle between {', '.join(group)}: " + "; ".join(edges))
    return problems


def test_the_layers_point_down() -> None:
    rows = package_imports()
    assert len(rows) > 100, "the walk found too few imports to be reading the package"
    assert any(file.startswith("cropnerf_ns/method_configs/") for file, _, _ in rows), "method_configs (a link) unread"
    problems = layer_problems(rows)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    ("file", "source", "found"),
    [
        ("model/count_overlay.py", "def f():\n    from cropnerf_ns.cli.cropcount import main\n", "only cli/ may"),
        ("data/scene.py", "from ..export import loading\n", "import cycle between"),
        ("counting/merge.py", "import torch\n", "free of torch and nerfstudio"),
        ("outputs/report.py", "def f():\n    from nerfstudio.utils import colormaps\n", "free of torch and nerfstudio"),
    ],
)
def test_a_bad_import_is_found(tmp_path: Path, file: str, source: str, found: str) -> None:
    """The same walk on a copy of the package with one bad import added (in a function or at the top)."""
    import shutil

    copy = tmp_path / "cropnerf_ns"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert not layer_problems(package_imports(copy))
    target = copy / file
    target.write_text(target.read_text() + "\n" + source)
    problems = layer_problems(package_imports(copy))
    assert any(found in problem and file in problem for problem in problems), problems
