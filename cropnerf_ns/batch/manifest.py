"""The manifest of a field: one row per plant, read from CSV or YAML and checked as a whole.

Columns: ``scene`` (the scene folder) and ``plant_id`` (required), ``plot``, ``genotype``, ``date`` (labels for
the tables), and what to count: nothing (train with the preset, then count), ``config`` (a trained run's
config.yml: count only) or ``crop_cloud`` and ``env_cloud`` (PLY files: points mode). Relative paths are relative
to the manifest's folder. :func:`read_manifest` lists every problem of the file at once (:class:`ManifestError`).
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

import yaml

MANIFEST_COLUMNS = ("scene", "plant_id", "plot", "genotype", "date", "config", "crop_cloud", "env_cloud")
"""Every column a manifest may have."""
REQUIRED = ("scene", "plant_id")
PLANT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
"""A plant id names its results folder: letters, digits, ``.``, ``_`` and ``-``, starting with a letter or digit."""
TRANSFORMS = "transforms.json"

Mode = Literal["train", "count", "points"]


class ManifestError(Exception):
    """A manifest cannot be used; :attr:`problems` holds one line per problem, each naming the file and the fix."""

    def __init__(self, problems: list[str]) -> None:
        super().__init__(problems[0])
        self.problems = problems


@dataclass(frozen=True)
class Plant:
    """One plant of the manifest, its paths absolute."""

    plant_id: str
    scene: Path
    plot: str = ""
    genotype: str = ""
    date: str = ""
    config: Optional[Path] = None
    """A trained run's config.yml (count only)."""
    crop_cloud: Optional[Path] = None
    env_cloud: Optional[Path] = None

    @property
    def mode(self) -> Mode:
        """``points`` (clouds given), ``count`` (a trained run given) or ``train`` (train, then count)."""
        if self.crop_cloud is not None:
            return "points"
        return "count" if self.config is not None else "train"

    def inputs(self) -> dict[str, str]:
        """The row as strings (paths absolute): a plant's results are current while this is unchanged."""
        values = {"plant_id": self.plant_id, "scene": str(self.scene), "plot": self.plot, "genotype": self.genotype,
                  "date": self.date}
        for name in ("config", "crop_cloud", "env_cloud"):
            value = getattr(self, name)
            values[name] = "" if value is None else str(value)
        return values


def read_manifest(path: Path) -> list[Plant]:
    """The plants of a CSV (``.csv``) or YAML (``.yaml``/``.yml``: a list of rows, or ``plants:`` holding one)
    manifest; :class:`ManifestError` with every problem (unknown column, missing value, folder or file, duplicate
    plant id, mixed modes) before anything is done."""
    path = Path(path)
    if not path.is_file():
        raise ManifestError([f"{path}: no such manifest; give a CSV or YAML file with a row per plant"])
    rows, columns, problems = _csv_rows(path) if path.suffix.lower() == ".csv" else _yaml_rows(path)
    if not rows and not problems:
        raise ManifestError([f"{path}: lists no plants; add a row per plant (columns {', '.join(REQUIRED)})"])
    unknown = [name for name in columns if name not in MANIFEST_COLUMNS]
    problems[:0] = [f"{path}: unknown column {name!r}; use only {', '.join(MANIFEST_COLUMNS)}" for name in unknown]
    first_row: dict[str, str] = {}
    for where, row in rows:
        plant_id = row.get("plant_id")
        if plant_id in first_row:
            problems.append(f"{path} {where}: plant id {plant_id!r} is also on {first_row[plant_id]}; give every"
                            " plant its own id")
        elif plant_id is not None:
            first_row[plant_id] = where
    plants = []
    for where, row in rows:
        plant, row_problems = _plant(path, where, row)
        problems += row_problems
        if plant is not None:
            plants.append(plant)
    if problems:
        raise ManifestError(problems)
    return plants


def select_plants(plants: list[Plant], ids: tuple[str, ...] = (), shard: Optional[str] = None,
                  source: str = "--plants") -> list[Plant]:
    """The plants named in ``ids`` (all if none), then shard ``K/N``'s share of them (every N-th plant in
    manifest order from the K-th, K counted from 0); :class:`ManifestError` for unknown ids or a bad shard."""
    problems = []
    known = {plant.plant_id for plant in plants}
    unknown = [plant_id for plant_id in ids if plant_id not in known]
    if unknown:
        problems.append(f"{source}: {', '.join(unknown)} not in the manifest; give plant ids of its plant_id column")
    chosen = [plant for plant in plants if not ids or plant.plant_id in ids]
    if shard is not None:
        found = re.fullmatch(r"(\d+)/(\d+)", shard.strip())
        if found is None or int(found.group(2)) == 0 or int(found.group(1)) >= int(found.group(2)):
            problems.append(f"--shard {shard}: give K/N with 0 <= K < N, e.g. --shard $SLURM_ARRAY_TASK_ID/4")
        else:
            k, n = int(found.group(1)), int(found.group(2))
            chosen = chosen[k::n]
    if problems:
        raise ManifestError(problems)
    return chosen


Rows = tuple[list[tuple[str, dict[str, str]]], list[str], list[str]]
"""(where, row) pairs (``line N`` or ``entry N``; empty values left out), the columns in order of appearance, and
the problems of the file's structure."""


def _csv_rows(path: Path) -> Rows:
    """The rows of a CSV file whose first line names the columns."""
    rows, problems = [], []
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            reader = csv.DictReader(handle)
            for row in reader:
                if None in row:
                    problems.append(f"{path} line {reader.line_num}: more cells than the header has columns; quote"
                                    " values that hold commas")
                values = {name.strip(): (value or "").strip() for name, value in row.items() if name is not None}
                if any(values.values()):
                    rows.append((f"line {reader.line_num}", {k: v for k, v in values.items() if v}))
            columns = [name.strip() for name in reader.fieldnames or ()]
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ManifestError([f"{path}: not a readable CSV file ({err}); save the manifest as UTF-8 CSV"]) from None
    missing = [name for name in REQUIRED if columns and name not in columns]
    if missing:
        raise ManifestError([f"{path}: no {' or '.join(missing)} column in the header line; the first line names"
                             f" the columns ({', '.join(MANIFEST_COLUMNS)})"])
    return rows, columns, problems


def _yaml_rows(path: Path) -> Rows:
    """The rows of a YAML list of mappings (or of a mapping's ``plants`` list); values as text (a date as ISO)."""
    if path.suffix.lower() not in (".yaml", ".yml"):
        raise ManifestError([f"{path}: not a .csv, .yaml or .yml file; write the manifest as CSV or YAML"])
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        reason = str(err).splitlines()[0] if str(err) else err.__class__.__name__
        raise ManifestError([f"{path}: not readable YAML ({reason}); fix the file's syntax"]) from None
    if isinstance(data, dict) and set(data) == {"plants"}:
        data = data["plants"]
    if data is None:
        return [], [], []
    if not isinstance(data, list):
        raise ManifestError([f"{path}: not a list of plants; write one mapping per plant (scene: ..., plant_id: ...)"])
    rows, columns, problems = [], {}, []
    for number, entry in enumerate(data, start=1):
        if not isinstance(entry, dict) or any(isinstance(v, (dict, list)) for v in entry.values()):
            problems.append(f"{path} entry {number}: not a mapping of column names to single values; write"
                            " scene: ..., plant_id: ... for each plant")
            continue
        columns.update(dict.fromkeys(map(str, entry)))
        rows.append((f"entry {number}", {str(k): str(v).strip() for k, v in entry.items()
                                          if v is not None and str(v).strip()}))
    return rows, list(columns), problems


def _plant(path: Path, where: str, row: dict[str, str]) -> tuple[Optional[Plant], list[str]]:
    """The plant of one row and the row's problems (the plant is None when it has any)."""
    here = f"{path} {where}"
    problems = [f"{here}: no {name}; give every plant a {name}" for name in REQUIRED if name not in row]
    base = path.parent.absolute()

    def resolve(name: str) -> Optional[Path]:
        return None if name not in row else (base / row[name]).absolute()

    plant_id = row.get("plant_id", "")
    if plant_id and not PLANT_ID.fullmatch(plant_id):
        problems.append(f"{here}: plant id {plant_id!r} cannot name a folder; use letters, digits, '.', '_' and '-'")
    scene, config, crop, env = (resolve(name) for name in ("scene", "config", "crop_cloud", "env_cloud"))
    if scene is not None:
        if not scene.is_dir():
            problems.append(f"{here}: scene folder {row['scene']} not found; give the scene's folder (relative to"
                            f" {base})")
        elif not (scene / TRANSFORMS).is_file():
            problems.append(f"{here}: {scene} has no {TRANSFORMS}; give a scene folder (transforms.json, images/,"
                            " instances/)")
    if (crop is None) != (env is None):
        given, absent = ("crop_cloud", "env_cloud") if crop is not None else ("env_cloud", "crop_cloud")
        problems.append(f"{here}: {given} without {absent}; points mode needs both clouds")
    if config is not None and (crop is not None or env is not None):
        problems.append(f"{here}: both config and clouds; give a trained run's config or the clouds, not both")
    for name, value in (("config", config), ("crop_cloud", crop), ("env_cloud", env)):
        if value is not None and not value.is_file():
            problems.append(f"{here}: {name} {row[name]} not found; give the path of the file (relative to {base})")
    if problems:
        return None, problems
    return Plant(plant_id=plant_id, scene=scene, plot=row.get("plot", ""), genotype=row.get("genotype", ""),
                 date=row.get("date", ""), config=config, crop_cloud=crop, env_cloud=env), []
