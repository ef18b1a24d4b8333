"""A plant's results folder, ``FIELD/<plant_id>/``: what ``ns-cropcount-batch`` writes for one plant.

- ``run/``: the trained run (config.yml and checkpoint) of a plant the batch trained; it appears in one rename
  when training has finished (``.training/`` holds a training under way, ``train.log`` its output), then
  ``training.json`` (scene, preset, iterations): a run is reused while these are unchanged;
- ``count/``: the count folder of ``ns-cropcount`` (written as a whole);
- ``plant.json``: written last, in one step: the plant's manifest row, the settings, the count, its interval,
  the warnings and the folders. A plant is done when it holds the row and settings of this run;
- ``failed.json``: the stage and the error line of a plant whose last try failed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

from cropnerf_ns.batch.manifest import Plant
from cropnerf_ns.outputs.atomic import write_json_atomic

PLANT_FILE = "plant.json"
FAILED_FILE = "failed.json"
RUN_DIR = "run"
COUNT_DIR = "count"
TRAINING_DIR = ".training"
TRAIN_LOG = "train.log"
TRAINING_FILE = "training.json"
RUN_CONFIG = "config.yml"


def plant_folder(field: Path, plant: Plant) -> Path:
    """``FIELD/<plant_id>``."""
    return Path(field).absolute() / plant.plant_id


def _read_json(path: Path) -> Optional[dict]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def finished(field: Path, plant: Plant, settings: dict) -> Optional[dict]:
    """The plant's ``plant.json`` if it was written for this manifest row and these settings, else None."""
    record = _read_json(plant_folder(field, plant) / PLANT_FILE)
    if record is None or record.get("inputs") != plant.inputs() or record.get("settings") != settings:
        return None
    return record


def failure(field: Path, plant: Plant) -> Optional[dict]:
    """The plant's ``failed.json`` (``stage``, ``error``), or None."""
    return _read_json(plant_folder(field, plant) / FAILED_FILE)


def trained_config(field: Path, plant: Plant, training: dict) -> Optional[Path]:
    """``run/config.yml`` of a training the batch finished for this plant with ``training`` (scene, preset,
    iterations), or None."""
    folder = plant_folder(field, plant)
    config = folder / RUN_DIR / RUN_CONFIG
    return config if config.is_file() and _read_json(folder / TRAINING_FILE) == training else None


def record_training(field: Path, plant: Plant, training: dict) -> None:
    """Write ``training.json`` beside a run just finished with ``training`` (scene, preset, iterations)."""
    write_json_atomic(plant_folder(field, plant) / TRAINING_FILE, training)


def start(field: Path, plant: Plant, redo: bool) -> None:
    """Before a plant's stages: forget its last result and failure (and with ``redo`` its training too)."""
    folder = plant_folder(field, plant)
    folder.mkdir(parents=True, exist_ok=True)
    for name in (PLANT_FILE, FAILED_FILE) + ((TRAINING_FILE,) if redo else ()):
        (folder / name).unlink(missing_ok=True)


def record_done(field: Path, plant: Plant, settings: dict, count: dict, run_config: Optional[Path]) -> dict:
    """Write ``plant.json`` from the count folder's ``count.json`` (``count``, dict) and return it."""
    folder = plant_folder(field, plant)
    record = {
        "inputs": plant.inputs(),
        "settings": settings,
        "count": count["count"],
        "count_interval": count.get("count_interval"),
        "interval_level": count.get("interval_level"),
        "warnings": list(count.get("warnings", [])),
        "run_folder": "" if run_config is None else str(run_config.parent),
        "count_folder": str(folder / COUNT_DIR),
    }
    write_json_atomic(folder / PLANT_FILE, record)
    return record


def record_failure(field: Path, plant: Plant, stage: str, error: str) -> None:
    """Write ``failed.json``: the stage (``train`` or ``count``) and its error line."""
    write_json_atomic(plant_folder(field, plant) / FAILED_FILE, {"stage": stage, "error": error})
