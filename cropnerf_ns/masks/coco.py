"""COCO instance segmentation JSON: polygons and RLE (CVAT, Label Studio, Roboflow, SAM tools).

Each annotation is one instance of its image, whatever its ``iscrowd`` flag (CVAT writes every brush
mask as an ``iscrowd`` RLE). ``segmentation`` is a list of polygons (flat ``[x1, y1, x2, y2, ...]`` in
continuous pixel coordinates; several polygons are one instance's parts), an uncompressed RLE
(``counts`` a list) or a compressed RLE (``counts`` a string, pycocotools' encoding). RLE runs are
column-major (down the first column first), starting with a background run, as pycocotools defines.
Images are matched to views by the stem of ``file_name``. COCO's ``width`` x ``height`` must be the
view's size or an integer factor of it: polygons are scaled and drawn at the view's size, RLE is
resized with nearest-neighbour.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cropnerf_ns.masks.common import (
    MaskImportError,
    MaskSource,
    fit_to_image,
    paint_instances,
    rasterise_polygons,
    size_factor,
    source_stem,
)
from cropnerf_ns.masks.config import MaskImportConfig


def coco_sources(path: Path, config: MaskImportConfig) -> dict[str, MaskSource]:
    """One source per COCO image (keyed by its file stem), with the annotations of the chosen categories."""
    data = _read_json(path)
    images, annotations, categories = (_list(data, key, path) for key in ("images", "annotations", "categories"))
    keep = select_categories(categories, config.categories, path)
    by_id: dict[object, dict] = {}
    stems: dict[str, object] = {}
    for index, image in enumerate(images):
        if not isinstance(image, dict) or "id" not in image or "file_name" not in image:
            raise MaskImportError(f"{path}: images[{index}] lacks \"id\" or \"file_name\"; re-export the COCO file")
        for key in ("width", "height"):
            if not isinstance(image.get(key), int) or image[key] <= 0:
                raise MaskImportError(
                    f"{path}: image {image['file_name']!r} has no valid \"{key}\"; re-export the COCO file"
                )
        stem = source_stem(str(image["file_name"]).replace("\\", "/"))
        if stem in stems:
            raise MaskImportError(
                f"{path}: two images have the stem {stem!r} (ids {stems[stem]} and {image['id']}); keep one of them"
            )
        stems[stem] = image["id"]
        by_id[image["id"]] = {"image": image, "annotations": []}
    for index, annotation in enumerate(annotations):
        image_id = annotation.get("image_id") if isinstance(annotation, dict) else None
        if image_id not in by_id:
            raise MaskImportError(
                f"{path}: annotations[{index}] names image_id {image_id!r}, which is not in \"images\";"
                " re-export the COCO file"
            )
        if keep is None or annotation.get("category_id") in keep:
            by_id[annotation["image_id"]]["annotations"].append((index, annotation))
    return {
        stem: MaskSource(stem, path, _decoder(path, by_id[image_id]["image"], by_id[image_id]["annotations"]))
        for stem, image_id in stems.items()
    }


def select_categories(categories: list, wanted: tuple[str, ...], path: Path) -> set | None:
    """Category ids to keep for ``wanted`` names or ids (a value that is a category name is a name); None = all."""
    if not wanted:
        return None
    names = {str(c.get("name")): c.get("id") for c in categories if isinstance(c, dict)}
    ids = {c.get("id") for c in categories if isinstance(c, dict)}
    keep = set()
    for value in wanted:
        if value in names:
            keep.add(names[value])
        elif value.lstrip("-").isdigit() and int(value) in ids:
            keep.add(int(value))
        else:
            listed = ", ".join(f"{n} ({i})" for n, i in names.items()) or "none"
            raise MaskImportError(f"{path}: no category {value!r}; choose --categories from: {listed}")
    return keep


def _decoder(path: Path, image: dict, annotations: list[tuple[int, dict]]):
    def decode(image_size: tuple[int, int]) -> tuple[np.ndarray, int]:
        coco_size = (image["width"], image["height"])
        scale = size_factor(coco_size, image_size, path)
        shape = (image_size[1], image_size[0])
        masks = [_instance(path, index, ann, coco_size, image_size, scale) for index, ann in annotations]
        return paint_instances(masks, shape)

    return decode


def _instance(
    path: Path, index: int, annotation: dict, coco_size: tuple[int, int], image_size: tuple[int, int], scale: float
) -> np.ndarray:
    """One annotation as a bool mask of the view's ``image_size`` (width, height).

    Polygons are scaled by ``scale`` and drawn at the view's size; RLE is decoded at COCO's size and
    resized with nearest-neighbour.
    """
    where = f"{path}: annotations[{index}] (id {annotation.get('id')})"
    segmentation = annotation.get("segmentation")
    parts = [segmentation] if isinstance(segmentation, dict) else segmentation
    if isinstance(parts, list) and parts and all(isinstance(p, dict) for p in parts):
        mask = np.zeros((coco_size[1], coco_size[0]), bool)
        for part in parts:
            mask |= decode_rle(part, (coco_size[1], coco_size[0]), where)
        return fit_to_image(mask, image_size, path)
    if isinstance(parts, list) and parts:
        polygons = []
        for polygon in parts:
            values = np.asarray(polygon, dtype=np.float64) if isinstance(polygon, list) else np.zeros(0)
            if values.ndim != 1 or values.size < 6 or values.size % 2 or not np.all(np.isfinite(values)):
                raise MaskImportError(
                    f"{where}: a polygon needs at least 3 (x, y) vertices as a flat list; fix or delete it"
                )
            polygons.append(values.reshape(-1, 2) * scale)
        return rasterise_polygons(polygons, (image_size[1], image_size[0]))
    raise MaskImportError(
        f"{where}: no \"segmentation\" (a box-only annotation?); export masks or polygons,"
        " or leave its category out with --categories"
    )


def decode_rle(rle: dict, shape: tuple[int, int], where: str) -> np.ndarray:
    """A COCO RLE (``{"size": [h, w], "counts": ...}``) as an (h, w) bool mask; ``shape`` is the image's."""
    size = rle.get("size")
    counts = rle.get("counts")
    if not (isinstance(size, list) and len(size) == 2 and tuple(size) == tuple(shape)):
        raise MaskImportError(
            f"{where}: RLE size {size} is not its image's [height, width] {list(shape)}; re-export the COCO file"
        )
    if isinstance(counts, str):
        runs = rle_counts_from_string(counts, where)
    elif isinstance(counts, list) and all(isinstance(c, int) and c >= 0 for c in counts):
        runs = np.asarray(counts, dtype=np.int64)
    else:
        raise MaskImportError(
            f"{where}: RLE \"counts\" must be a string or a list of run lengths; re-export the COCO file"
        )
    total = shape[0] * shape[1]
    if runs.sum() != total:
        raise MaskImportError(
            f"{where}: RLE runs cover {int(runs.sum())} pixels, not the image's {total}; re-export the COCO file"
        )
    values = np.zeros(runs.size, bool)
    values[1::2] = True
    flat = np.repeat(values, runs)
    return flat.reshape(shape[1], shape[0]).T


def rle_counts_from_string(text: str, where: str) -> np.ndarray:
    """Run lengths of pycocotools' compressed RLE string (6-bit groups, offset 48, runs delta-coded from i > 2)."""
    runs: list[int] = []
    position = 0
    while position < len(text):
        value, shift, more = 0, 0, True
        while more:
            if position >= len(text):
                raise MaskImportError(f"{where}: RLE counts string ends mid-number; re-export the COCO file")
            code = ord(text[position]) - 48
            if not 0 <= code < 64:
                raise MaskImportError(
                    f"{where}: RLE counts string has the character {text[position]!r}; re-export the COCO file"
                )
            value |= (code & 0x1F) << (5 * shift)
            more = bool(code & 0x20)
            position += 1
            shift += 1
            if not more and code & 0x10:
                value |= -1 << (5 * shift)
        if len(runs) > 2:
            value += runs[-2]
        runs.append(value)
    result = np.asarray(runs, dtype=np.int64)
    if np.any(result < 0):
        raise MaskImportError(f"{where}: RLE counts string decodes to a negative run; re-export the COCO file")
    return result


def _read_json(path: Path) -> dict:
    if not path.is_file():
        what = "is a folder" if path.is_dir() else "not found"
        raise MaskImportError(f"{path}: {what}; give the COCO annotation file (e.g. instances_default.json)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise MaskImportError(
            f"{path}: not valid JSON ({err.__class__.__name__}: {err}); re-export the COCO file"
        ) from None
    if not isinstance(data, dict):
        raise MaskImportError(f"{path}: not a COCO file (no top-level object); re-export it in COCO format")
    return data


def _list(data: dict, key: str, path: Path) -> list:
    value = data.get(key, [] if key == "categories" else None)
    if not isinstance(value, list):
        raise MaskImportError(f"{path}: no \"{key}\" list; is it a COCO instance-segmentation file?")
    return value
