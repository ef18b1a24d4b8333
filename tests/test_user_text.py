"""What users read speaks of the product: no development history or developers' folders in the README, the package
(docstrings, help, messages) or the method configs, and a README short enough to read top to bottom."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HISTORY = re.compile(r"stop [0-9]|issue [0-9]|\.\./shared|blender-dev")
"""Words of the project's history: its work items, and the folders of its development scenes."""


def test_user_text_names_no_development_history() -> None:
    files = [ROOT / "README.md", *sorted((ROOT / "cropnerf_ns").rglob("*.py")), *sorted((ROOT / "method_configs").rglob("*"))]
    found = [
        f"{path.relative_to(ROOT)}:{number}: {line.strip()}"
        for path in files
        if path.is_file()
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1)
        if HISTORY.search(line)
    ]
    assert not found, "\n".join(found)


def test_the_readme_is_at_most_300_lines() -> None:
    assert len((ROOT / "README.md").read_text().splitlines()) <= 300
