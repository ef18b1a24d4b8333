"""YOLO segmentation labels: one ``<image stem>.txt`` per image, one instance per line.

A line is ``class x1 y1 x2 y2 ...``: a class id and a polygon of at least 3 vertices in coordinates
normalised by the image's width and height (Ultralytics, Roboflow and CVAT exports). Lines of exactly
4 coordinates are detection boxes, not polygons, and are refused. Label files are found anywhere under
the source folder (Roboflow splits them into ``train/labels``, ``valid/labels``, ...). Class names for
``--classes`` come from ``data.yaml`` (``names`` as a list or a mapping) or ``classes.txt`` in the
source folder or up to two folders above it (``dataset/train/labels`` finds ``dataset/data.yaml``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from cropnerf_ns.masks.common import MaskImportError, MaskSource, index_by_stem, paint_instances, rasterise_polygons
from cropnerf_ns.masks.config import MaskImportConfig

COORDINATE_SLACK = 0.01
"""Normalised coordinates may overshoot [0, 1] by this much (exporters' rounding); more is refused."""
_NOT_LABELS = {"classes.txt", "notes.txt", "readme.txt"}


def yolo_sources(folder: Path, config: MaskImportConfig) -> dict[str, MaskSource]:
    """One source per label file under ``folder``, keyed by image stem."""
    if not folder.is_dir():
        raise MaskImportError(f"{folder}: not a folder; give the folder that holds the YOLO .txt label files")
    files = [p for p in folder.rglob("*.txt") if p.name.lower() not in _NOT_LABELS and not p.name.startswith(".")]
    keep = select_classes(config.classes, folder)
    by_stem = index_by_stem(files, "YOLO label file")
    return {stem: MaskSource(stem, path, _decoder(path, keep)) for stem, path in by_stem.items()}


def select_classes(wanted: tuple[str, ...], folder: Path) -> set[int] | None:
    """Class ids to keep for ``wanted`` ids or names; None = all."""
    if not wanted:
        return None
    names = class_names(folder)
    keep = set()
    for value in wanted:
        if value in names:
            keep.add(names[value])
        elif value.isdigit():
            keep.add(int(value))
        else:
            listed = ", ".join(f"{n} ({i})" for n, i in names.items())
            hint = f"choose from: {listed}" if names else "give class ids, or add a data.yaml with \"names\""
            raise MaskImportError(f"{folder}: no class named {value!r}; {hint}")
    return keep


def class_names(folder: Path) -> dict[str, int]:
    """Class name -> id from ``data.yaml`` or ``classes.txt`` in ``folder`` or up to two above (empty if none)."""
    for where in (folder, folder.parent, folder.parent.parent):
        data_yaml = where / "data.yaml"
        if data_yaml.is_file():
            try:
                names = (yaml.safe_load(data_yaml.read_text(encoding="utf-8")) or {}).get("names")
            except (yaml.YAMLError, AttributeError, UnicodeDecodeError):
                raise MaskImportError(
                    f"{data_yaml}: not a YOLO data.yaml with \"names\"; fix it or give class ids"
                ) from None
            if isinstance(names, list):
                return {str(name): index for index, name in enumerate(names)}
            if isinstance(names, dict):
                return {str(name): int(index) for index, name in names.items()}
            raise MaskImportError(f"{data_yaml}: \"names\" is neither a list nor a mapping; fix it or give class ids")
        classes_txt = where / "classes.txt"
        if classes_txt.is_file():
            lines = [line.strip() for line in classes_txt.read_text(encoding="utf-8").splitlines()]
            return {name: index for index, name in enumerate(lines) if name}
    return {}


def parse_label_file(path: Path) -> list[tuple[int, np.ndarray]]:
    """The (class id, (n, 2) normalised polygon) of every line of a YOLO segmentation label file."""
    instances = []
    for number, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        where = f"{path} line {number}"
        try:
            class_id = int(fields[0])
            values = np.array([float(v) for v in fields[1:]])
        except ValueError:
            raise MaskImportError(f"{where}: not \"class x1 y1 x2 y2 ...\" numbers; fix the line") from None
        if values.size == 4:
            raise MaskImportError(f"{where}: 4 coordinates is a detection box; export segmentation labels (polygons)")
        if values.size < 6 or values.size % 2:
            raise MaskImportError(f"{where}: a polygon needs an even number of coordinates, at least 6; fix the line")
        if not np.all(np.isfinite(values)) or values.min() < -COORDINATE_SLACK or values.max() > 1 + COORDINATE_SLACK:
            raise MaskImportError(
                f"{where}: coordinates outside [0, 1]; YOLO labels are normalised by the image size"
                " (pixel coordinates?)"
            )
        instances.append((class_id, np.clip(values, 0.0, 1.0).reshape(-1, 2)))
    return instances


def _decoder(path: Path, keep: set[int] | None):
    def decode(image_size: tuple[int, int]) -> tuple[np.ndarray, int]:
        width, height = image_size
        shape = (height, width)
        polygons = [poly for class_id, poly in parse_label_file(path) if keep is None or class_id in keep]
        masks = [rasterise_polygons([poly * (width, height)], shape) for poly in polygons]
        return paint_instances(masks, shape)

    return decode
