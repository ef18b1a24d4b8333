"""The model and its viewer controls use nerfstudio's public API only (read from the source, AST).

In cropnerf_ns/model/ (the model, its field, the viewer overlay and the trainer config) nothing names a private
nerfstudio name (``nerfstudio.x._y``, ``from nerfstudio.x import _y``), no class derived from a nerfstudio class
overrides or reads one of that class's private names (``_setup``, ``self._sample_locations``), and no nerfstudio
module is changed (``module.attr = ...``, ``setattr(module, ...)``, or a module handed to a helper that swaps its
attributes); the method configs do not read ``sys.argv``.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import shutil
import sys
import textwrap
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "cropnerf_ns"
CHECKED = ("model",)
"""Sub-packages held to nerfstudio's public API (the viewer overlay lives in model/)."""
CONFIGS = ("method_configs", "model/trainer_config.py")


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def _dotted(node: ast.AST) -> str | None:
    """``a.b.c`` for a chain of names and attributes, else None."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        return ".".join([node.id, *reversed(parts)])
    return None


def nerfstudio_private_names(cls: type) -> set[str]:
    """Private names (methods and ``self._x`` attributes) that the nerfstudio classes of ``cls``'s MRO define."""
    names: set[str] = set()
    for base in cls.__mro__:
        if not base.__module__.startswith("nerfstudio"):
            continue
        names |= {n for n in vars(base) if _private(n)}
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(base)))
        except (OSError, TypeError):
            continue
        names |= {
            node.attr for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "self"
            and _private(node.attr)
        }
    return names


def api_problems(path: Path, relative: str) -> list[str]:
    """One line per use of nerfstudio's internals in the file at ``path`` (shown as ``relative``)."""
    tree = ast.parse(path.read_text())
    problems = []
    aliases: dict[str, str] = {}  # local name -> what it is in nerfstudio
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "nerfstudio":
                    aliases[alias.asname or alias.name.split(".")[0]] = alias.asname and alias.name or "nerfstudio"
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "nerfstudio":
            for alias in node.names:
                aliases[alias.asname or alias.name] = f"{node.module}.{alias.name}"
                if _private(alias.name) or any(_private(p) for p in node.module.split(".")):
                    problems.append(f"{relative}:{node.lineno}: imports the private {node.module}.{alias.name}")
    modules = {local for local, full in aliases.items() if _is_module(full)}

    for node in ast.walk(tree):
        dotted = _dotted(node) if isinstance(node, ast.Attribute) else None
        if dotted and dotted.split(".")[0] in aliases and any(_private(p) for p in dotted.split(".")[1:]):
            problems.append(f"{relative}:{node.lineno}: uses the private {dotted}")
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
            node, (ast.AugAssign, ast.AnnAssign)) else []
        for target in targets:
            if isinstance(target, ast.Attribute) and _dotted(target.value) in modules:
                problems.append(
                    f"{relative}:{node.lineno}: assigns {_dotted(target)}, an attribute of a nerfstudio module")
        if isinstance(node, ast.Call):
            for arg in [*node.args, *(k.value for k in node.keywords)]:
                if isinstance(arg, (ast.Name, ast.Attribute)) and _dotted(arg) in modules:
                    problems.append(f"{relative}:{node.lineno}: hands the nerfstudio module {_dotted(arg)} to a call"
                                    " (setattr or a helper that swaps its attributes)")

    module_name = ".".join(("cropnerf_ns", *Path(relative).with_suffix("").parts[1:]))
    for node in ast.walk(tree):
        if not isinstance(node, ast.ClassDef):
            continue
        cls = getattr(importlib.import_module(module_name), node.name, None)
        if not isinstance(cls, type):
            continue
        private = nerfstudio_private_names(cls)
        for item in ast.walk(node):
            if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)) and item.name in private:
                problems.append(f"{relative}:{item.lineno}: {node.name} overrides nerfstudio's private {item.name}")
            if (isinstance(item, ast.Attribute) and isinstance(item.value, ast.Name) and item.value.id == "self"
                    and item.attr in private):
                problems.append(f"{relative}:{item.lineno}: {node.name} uses nerfstudio's private self.{item.attr}")
    return sorted(set(problems))


def argv_reads(path: Path, relative: str) -> list[str]:
    """One line per ``sys.argv`` read."""
    return [f"{relative}:{node.lineno}: reads sys.argv" for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.Attribute) and _dotted(node) == "sys.argv"]


def checked_files(root: Path) -> list[Path]:
    return sorted(p for sub in CHECKED for p in (root / sub).rglob("*.py"))


def test_the_model_and_the_viewer_use_only_nerfstudios_public_api() -> None:
    files = checked_files(PACKAGE)
    assert any(p.name == "count_overlay.py" for p in files) and any(p.name == "model.py" for p in files)
    problems = [line for path in files for line in api_problems(path, str(path.relative_to(PACKAGE.parent)))]
    assert not problems, "\n".join(problems)


def test_the_method_configs_do_not_read_the_command_line() -> None:
    files = sorted((PACKAGE / "method_configs").resolve().rglob("*.py"))
    assert files
    reads = [line for path in files for line in argv_reads(path, path.name)]
    assert not reads, "\n".join(reads)


BREACHES = [
    ("model/model.py", "from nerfstudio.models import nerfacto\n\ndef _swap():\n    nerfacto.NerfactoField = object\n",
     "assigns nerfacto.NerfactoField"),
    ("model/model.py", "import nerfstudio.models.nerfacto as nf\n\ndef _swap(f):\n    f(nf, 'NerfactoField', object)\n",
     "hands the nerfstudio module nf"),
    ("model/count_overlay.py", "from nerfstudio.viewer.viewer_elements import ViewerControl as _VC\n\n\n"
     "class Hooked(_VC):\n    def _setup(self, viewer):\n        pass\n", "Hooked overrides nerfstudio's private _setup"),
    ("model/field.py", "\ndef _peek(field):\n    import nerfstudio.fields.nerfacto_field as m\n    return m._private\n",
     "uses the private m._private"),
]


@pytest.mark.parametrize(("file", "source", "found"), BREACHES)
def test_a_use_of_nerfstudios_internals_is_found(
    tmp_path: Path, monkeypatch, file: str, source: str, found: str
) -> None:
    """The same walk on a copy of the package with one breach added; ``CropField`` reading ``_sample_locations``
    is found by the class check."""
    copy = tmp_path / "cropnerf_ns"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    target = copy / file
    target.write_text(target.read_text() + "\n" + source)
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in [m for m in list(sys.modules) if m == "cropnerf_ns" or m.startswith("cropnerf_ns.")]:
        monkeypatch.delitem(sys.modules, name)
    problems = api_problems(target, f"cropnerf_ns/{file}")
    assert any(found in line for line in problems), problems


def test_reading_an_inherited_private_attribute_is_found(tmp_path: Path, monkeypatch) -> None:
    copy = tmp_path / "cropnerf_ns"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    field = copy / "model" / "field.py"
    text = field.read_text()
    assert "self.grid_positions(ray_samples)" in text
    field.write_text(text.replace("self.grid_positions(ray_samples)", "self._sample_locations"))
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in [m for m in list(sys.modules) if m == "cropnerf_ns" or m.startswith("cropnerf_ns.")]:
        monkeypatch.delitem(sys.modules, name)
    assert any("CropField uses nerfstudio's private self._sample_locations" in line
               for line in api_problems(field, "cropnerf_ns/model/field.py"))
