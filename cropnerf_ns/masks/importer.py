"""Import masks from a source format into a scene's ``instances/`` folder, atomically.

Sources are matched to views by image stem (``frame_1.png``, ``frame_1.jpg.png`` and COCO's
``images/frame_1.jpg`` all match the view ``frame_1``). Each matched mask is decoded, resized to its
image with nearest-neighbour when its size is an integer factor of the image's, and written as a
single-channel PNG (8-bit, or 16-bit above 255 instances) in a staging folder beside ``instances/``,
together with ``masks.json`` (format, source, semantic-only flag, per-view counts). Only when every
mask is written does the staging folder replace ``instances/`` (two renames; the old folder is put back
if the second fails), so a refused or interrupted import leaves the scene as it was.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cropnerf_ns.data.scene import MASK_INFO_FILE, MASKS_DIR, Scene, View
from cropnerf_ns.masks.coco import coco_sources
from cropnerf_ns.masks.colour import colour_sources
from cropnerf_ns.masks.common import MaskImportError, MaskSource, fit_to_image, label_image
from cropnerf_ns.masks.config import FORMATS, SEMANTIC_ONLY_FORMATS, MaskImportConfig
from cropnerf_ns.masks.labels import label_sources
from cropnerf_ns.masks.sam import sam_sources
from cropnerf_ns.masks.semantic import semantic_sources
from cropnerf_ns.masks.yolo import yolo_sources

READERS = {
    "colour": colour_sources,
    "coco": coco_sources,
    "yolo": yolo_sources,
    "sam": sam_sources,
    "fruitnerf": semantic_sources,
    "labels": label_sources,
}
"""Format -> function (source path, config) -> {image stem: :class:`MaskSource`}."""


@dataclass
class ImportReport:
    """What an import did (or, with ``dry_run``, would do)."""

    format: str
    source: Path
    semantic_only: bool
    instances: dict[str, int] = field(default_factory=dict)
    """Image stem -> instances written for it, in scene order."""
    empty: list[str] = field(default_factory=list)
    """Matched views whose source has no instance (not imported unless ``keep_empty``)."""
    unmatched_sources: list[str] = field(default_factory=list)
    """Source stems with no view in the scene."""
    unmasked_views: list[str] = field(default_factory=list)
    """Views with no mask after the import."""
    resized: dict[str, str] = field(default_factory=dict)
    """Image stem -> ``"WxH -> WxH"`` for masks resized to their image."""
    overlapping_pixels: int = 0
    """Pixels claimed by several instances, resolved by the overlap rule."""
    replaced: int = 0
    """Masks that were in ``instances/`` before and were replaced."""


def import_masks(
    scene: Scene,
    fmt: str,
    source: Path,
    config: MaskImportConfig = MaskImportConfig(),
    overwrite: bool = False,
    dry_run: bool = False,
) -> ImportReport:
    """Write ``source``'s masks (format ``fmt``) into ``scene``'s ``instances/``; raises :class:`MaskImportError`."""
    if fmt not in READERS:
        raise MaskImportError(f"--from {fmt}: unknown format; use one of {', '.join(FORMATS)}")
    source = Path(source)
    if not source.exists():
        raise MaskImportError(f"{source}: not found; give the {fmt} masks' {'file' if fmt == 'coco' else 'folder'}")
    target = scene.root / MASKS_DIR
    _check_target(scene, target, overwrite)
    sources = READERS[fmt](source, config)
    views = {view.name: view for view in scene.views}
    matched = [view for view in scene.views if view.name in sources]
    report = ImportReport(format=fmt, source=source, semantic_only=fmt in SEMANTIC_ONLY_FORMATS)
    report.unmatched_sources = sorted(stem for stem in sources if stem not in views)
    if not matched:
        example = next(iter(sorted(sources)), None)
        found = f"masks like {example!r}, images like {scene.views[0].name!r}" if example else "no mask found"
        raise MaskImportError(
            f"{source}: no mask matches an image of {scene.root} ({found}); name each mask after its image's file stem"
        )
    report.replaced = len(list(target.glob("*.png"))) if target.is_dir() else 0

    staging = _new_folder(scene.root, f".{MASKS_DIR}-import")
    try:
        for view in matched:
            _import_view(view, sources[view.name], staging, config, report)
        if not report.instances:
            raise MaskImportError(
                f"{source}: every matched view has no instance (categories or classes filtered everything?);"
                " check --categories / --classes, or pass --keep-empty"
            )
        report.unmasked_views = [v.name for v in scene.views if v.name not in report.instances]
        info = {
            "format": fmt,
            "source": str(source.resolve()),
            "semantic_only": report.semantic_only,
            "instances": report.instances,
        }
        (staging / MASK_INFO_FILE).write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
        if not dry_run:
            _replace_folder(staging, target)
    finally:
        if staging.exists():
            shutil.rmtree(staging)
    return report


def _check_target(scene: Scene, target: Path, overwrite: bool) -> None:
    """Refuse when masks already exist (without ``overwrite``) or a frame names a mask elsewhere."""
    for index, frame in enumerate(scene.metadata["frames"]):
        named = frame.get("instance_path")
        if named and Path(named) != Path(MASKS_DIR) / f"{Path(frame['file_path']).stem}.png":
            raise MaskImportError(
                f"{scene.root / 'transforms.json'} frame {index}: \"instance_path\" {named!r} would hide the imported"
                " mask; remove the key from that frame"
            )
    if target.exists() and not target.is_dir():
        raise MaskImportError(f"{target}: is a file, not a folder; move it away")
    existing = [p for p in target.iterdir() if not p.name.startswith(".")] if target.is_dir() else []
    if existing and not overwrite:
        raise MaskImportError(f"{target}: already holds {len(existing)} files; pass --overwrite to replace the folder")


def _import_view(view: View, source: MaskSource, staging: Path, config: MaskImportConfig, report: ImportReport) -> None:
    """Decode, resize and write one view's mask into ``staging``, recording it in ``report``."""
    size = (view.camera.width, view.camera.height)
    labels, overlapping = source.decode(size)
    labels = np.asarray(labels)
    if labels.ndim != 2 or labels.size == 0:
        raise MaskImportError(f"{source.path}: decoded to shape {labels.shape}, not an image; re-export it")
    if labels.shape != (size[1], size[0]):
        report.resized[view.name] = f"{labels.shape[1]}x{labels.shape[0]} -> {size[0]}x{size[1]}"
    labels = fit_to_image(labels, size, source.path)
    count = int(np.count_nonzero(np.unique(labels)))
    report.overlapping_pixels += overlapping
    if count == 0 and not config.keep_empty:
        report.empty.append(view.name)
        return
    label_image(labels, source.path).save(staging / f"{view.name}.png")
    report.instances[view.name] = count


def _replace_folder(staging: Path, target: Path) -> None:
    """Make ``staging`` the new ``target`` (two renames; the old folder comes back if the second fails)."""
    old = None
    if target.exists():
        old = target.parent / f".{target.name}-old-{uuid.uuid4().hex[:8]}"
        os.replace(target, old)
    try:
        os.replace(staging, target)
    except BaseException:
        if old is not None:
            os.replace(old, target)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _new_folder(parent: Path, prefix: str) -> Path:
    """A new, uniquely named folder in ``parent`` (permissions from the umask, like any folder)."""
    while True:
        path = parent / f"{prefix}-{uuid.uuid4().hex[:8]}"
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
