"""pyproject.toml declares what the code imports, and nothing it does not.

Every third-party module imported in cropnerf_ns/ (at any depth, read from the source) comes from a declared
dependency, and every declared dependency is imported there; tests/ and benchmarks/ may also import the ``test``
extra.
"""

from __future__ import annotations

import ast
import re
import sys
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = {"pytest-xdist"}
"""Declared but never imported: pytest loads it for ``-n``."""


def distribution(requirement: str) -> str:
    """``scikit-learn>=1.3`` -> ``scikit-learn`` (normalised: lower case, runs of ``-_.`` as ``-``)."""
    return re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9._-]+", requirement).group(0)).lower()


def third_party(folder: Path) -> dict[str, set[str]]:
    """Top-level module -> the files under ``folder`` that import it, for modules neither standard nor local."""
    local = {p.stem for p in folder.rglob("*.py")} | {p.name for p in folder.rglob("*") if p.is_dir()}
    found: dict[str, set[str]] = {}
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top not in local | {"cropnerf_ns", "__future__"}:
                    found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def declared() -> tuple[set[str], set[str]]:
    """The project's dependencies and its ``test`` extra, as normalised distribution names."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return ({distribution(r) for r in project["dependencies"]},
            {distribution(r) for r in project["optional-dependencies"]["test"]})


def distributions_of(modules: dict[str, set[str]]) -> dict[str, str]:
    """Imported top-level module -> the normalised name of the installed distribution that provides it."""
    provided = packages_distributions()
    missing = sorted(m for m in modules if m not in provided)
    assert not missing, f"imported but not installed: {missing} ({[sorted(modules[m]) for m in missing]})"
    return {m: distribution(provided[m][0]) for m in modules}


def test_the_package_imports_exactly_its_dependencies() -> None:
    modules = third_party(ROOT / "cropnerf_ns")
    runtime, _ = declared()
    used = distributions_of(modules)
    undeclared = {m: sorted(modules[m]) for m, d in used.items() if d not in runtime}
    assert not undeclared, f"imported by cropnerf_ns but not in pyproject.toml's dependencies: {undeclared}"
    unused = runtime - set(used.values())
    assert not unused, f"declared in pyproject.toml but imported nowhere in cropnerf_ns: {sorted(unused)}"


@pytest.mark.parametrize("folder", ["tests", "benchmarks"])
def test_tests_and_benchmarks_import_only_what_is_declared(folder: str) -> None:
    modules = third_party(ROOT / folder)
    runtime, test = declared()
    undeclared = {m: sorted(modules[m]) for m, d in distributions_of(modules).items() if d not in runtime | test}
    assert not undeclared, f"imported by {folder}/ but not in pyproject.toml: {undeclared}"
    assert not (test - PLUGINS) - set(distributions_of(third_party(ROOT / "tests")).values()), "an unused test extra"
