"""A count folder of ``ns-cropcount``: its file names, the writers of its files, and :func:`read_count`.

A count folder holds ``count.json`` (the count, its interval and each instance's id, centroid, diameter and
confidence), ``instances.ply`` (the crop points coloured by instance, ``instance`` -1 for outliers) and
``instances.csv``, all in the frame and units of the scene's ``transforms.json``; with ``--load-config`` also
``env.ply``, ``crop.ply`` and ``instances.png``, and ``report.html`` unless it was skipped. The folder is written
as a whole (:class:`~cropnerf_ns.outputs.atomic.FolderReplacement`). Numpy and open3d only: the viewer's overlay
reads it too.
"""

from __future__ import annotations

import colorsys
import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cropnerf_ns.counting import CountingResult
from cropnerf_ns.counting.confidence import INTERVAL_LEVEL
from cropnerf_ns.data.ply import ply_is_complete, ply_layout, write_points_ply

DEFAULT_OUTPUT = "cropcount"
"""``ns-cropcount --load-config``'s output folder unless ``--output-dir`` is given, inside the run folder."""
COUNT_FILE = "count.json"
PLY_FILE = "instances.ply"
CSV_FILE = "instances.csv"
ENV_FILE = "env.ply"
CROP_FILE = "crop.ply"
PICTURE_FILE = "instances.png"
REPORT_FILE = "report.html"
COUNT_FILES = frozenset({COUNT_FILE, PLY_FILE, CSV_FILE, ENV_FILE, CROP_FILE, PICTURE_FILE, REPORT_FILE})
"""Every file a count folder may hold: a folder with any other file is not replaced by a count."""
DOUBTFUL = 0.8
"""An instance whose confidence (the share of view resamples it survives as one instance) is below this is marked
doubtful in the outputs: it came apart, joined a neighbour or vanished in more than one resample in five. Marks
only; no count changes."""


class CountError(Exception):
    """A count folder cannot be read; the message is one line naming the file and the fix."""


@dataclass(frozen=True)
class CountedInstances:
    """One count, in the transforms.json frame (scene units)."""

    folder: Path
    count: int
    points: np.ndarray
    """(N, 3) crop points of the instances (outliers left out)."""
    colours: np.ndarray
    """(N, 3) uint8 colour of each point's instance, as ``instances.ply`` holds them."""
    ids: np.ndarray
    """(K,) instance ids."""
    centroids: np.ndarray
    """(K, 3) instance centroids."""
    diameters: np.ndarray
    """(K,) equivalent diameters, scene units."""
    confidences: np.ndarray
    """(K,) confidences (0..1; 1 for a count.json written before they were)."""
    interval: tuple[int, int] | None = None
    """The count's interval, or None (written before intervals, or an empty count)."""
    interval_level: float = INTERVAL_LEVEL
    """The share of counts the interval is meant to hold the truth for."""


def read_count(folder: Path) -> CountedInstances:
    """The instances of the count in ``folder``; :class:`CountError` if it holds no complete count."""
    folder = Path(folder)
    summary_path, cloud_path = folder / COUNT_FILE, folder / PLY_FILE
    fix = "run ns-cropcount --load-config CONFIG (it writes <run folder>/cropcount) or give its --output-dir"
    if not summary_path.is_file():
        raise CountError(f"{summary_path}: no count there; {fix}")
    try:
        summary = json.loads(summary_path.read_text())
        instances = summary["instances"]
        count = int(summary["count"])
        ids = np.array([int(inst["id"]) for inst in instances], dtype=np.int64)
        centroids = np.array([inst["centroid"] for inst in instances], dtype=np.float64).reshape(-1, 3)
        diameters = np.array([float(inst["diameter"]) for inst in instances], dtype=np.float64)
        confidences = np.array([float(inst.get("confidence", 1.0)) for inst in instances], dtype=np.float64)
        interval = summary.get("count_interval")
        interval = None if interval is None else (int(interval[0]), int(interval[1]))
        level = float(summary.get("interval_level", INTERVAL_LEVEL))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError):
        raise CountError(f"{summary_path}: not a count.json of ns-cropcount; count again into this folder") from None
    layout = ply_layout(cloud_path) if cloud_path.is_file() else None
    if layout is None or "instance" not in layout.vertex_properties or not ply_is_complete(cloud_path, layout):
        raise CountError(f"{cloud_path}: missing, cut off or without an instance property; count again into {folder}")
    points, colours, labels = _instance_cloud(cloud_path, layout.vertices)
    if len(ids) != count or not set(np.unique(labels[labels >= 0]).tolist()) <= set(ids.tolist()):
        raise CountError(f"{cloud_path}: its instances are not those of {summary_path}; count again into {folder}")
    keep = labels >= 0
    return CountedInstances(
        folder, count, points[keep], colours[keep], ids, centroids, diameters, confidences, interval, level
    )


def _instance_cloud(path: Path, vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (N, 3), uint8 colours (N, 3) and instance labels (N,) of an ``instances.ply``."""
    import open3d as o3d

    if vertices == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8), np.zeros(0, dtype=np.int64)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.t.io.read_point_cloud(str(path))
    points = cloud.point.positions.numpy().astype(np.float64).reshape(-1, 3)
    labels = cloud.point["instance"].numpy().astype(np.int64).reshape(-1)
    colours = cloud.point.colors.numpy() if "colors" in cloud.point else np.full((len(points), 3), 128)  # grey
    return points, colours.astype(np.uint8).reshape(-1, 3), labels


def interval_text(interval: tuple[int, int] | None, level: float = INTERVAL_LEVEL) -> str:
    """``90 % interval 76-84``, or that there is none (an empty count): the one wording of every output."""
    if interval is None:
        return "no interval (nothing counted)"
    return f"{level * 100:.0f} % interval {interval[0]}-{interval[1]}"


def doubtful_ids(result: CountingResult) -> list[int]:
    """Ids of the instances whose confidence is below :data:`DOUBTFUL`."""
    return [inst.id for inst in result.instances if inst.confidence < DOUBTFUL]


def interval_line(result: CountingResult) -> str:
    """The line printed before ``Count: N``: the interval and the doubtful instances."""
    doubtful = doubtful_ids(result)
    ids = ", ".join(map(str, doubtful[:12])) + (", ..." if len(doubtful) > 12 else "")
    which = f" (ids {ids})" if doubtful else ""
    return (
        f"{interval_text(result.count_interval).capitalize()}; {len(doubtful)} of {result.count} instances doubtful"
        f" (confidence below {DOUBTFUL}){which}"
    )


def instance_colours(labels: np.ndarray) -> np.ndarray:
    """(N, 3) float colours in 0..1: a distinct hue per instance id (golden-ratio steps), grey for -1."""
    ids = np.unique(labels[labels >= 0])
    table = {int(i): colorsys.hsv_to_rgb((0.618034 * i) % 1.0, 0.75, 0.95) for i in ids}
    colours = np.full((len(labels), 3), 0.5)
    for i, rgb in table.items():
        colours[labels == i] = rgb
    return colours


def estimated_bytes(crop_points: int, env_points: int) -> int:
    """A generous size of a count folder, bytes: three PLY copies of the points (31 bytes a point each) and 16 MB
    for the picture, the report's photos, the table and the summary."""
    return 31 * (2 * crop_points + env_points) + 16 * 2**20


def write_count_files(folder: Path, crop: np.ndarray, result: CountingResult, parameters: dict) -> None:
    """Write ``instances.ply``, ``instances.csv`` and ``count.json`` of ``result`` (a count of ``crop``, (N, 3)
    in the transforms.json frame) into ``folder``."""
    write_points_ply(
        folder / PLY_FILE, crop, instance_colours(result.labels), {"instance": np.asarray(result.labels, np.int32)},
        comment="crop points by instance (-1 = outlier), scene frame",
    )
    rows = io.StringIO()
    writer = csv.writer(rows, lineterminator="\n")
    writer.writerow(
        ["id", "num_points", "centroid_x", "centroid_y", "centroid_z", "bbox_min_x", "bbox_min_y", "bbox_min_z",
         "bbox_max_x", "bbox_max_y", "bbox_max_z", "diameter", "confidence", "views_seen", "mean_reliability"]
    )
    for inst in result.instances:
        writer.writerow(
            [inst.id, inst.num_points, *_floats(inst.centroid), *_floats(inst.bbox_min), *_floats(inst.bbox_max),
             f"{inst.diameter:.6g}", f"{inst.confidence:.3g}", inst.views_seen, f"{inst.mean_reliability:.3g}"]
        )
    (folder / CSV_FILE).write_text(rows.getvalue(), encoding="utf-8")
    summary = {
        "count": result.count,
        "count_interval": None if result.count_interval is None else list(result.count_interval),
        "interval_level": INTERVAL_LEVEL,
        "instances": [
            {
                "id": inst.id,
                "centroid": [float(x) for x in inst.centroid],
                "num_points": inst.num_points,
                "bbox_min": [float(x) for x in inst.bbox_min],
                "bbox_max": [float(x) for x in inst.bbox_max],
                "diameter": inst.diameter,
                "confidence": inst.confidence,
                "views_seen": inst.views_seen,
                "mean_reliability": inst.mean_reliability,
            }
            for inst in result.instances
        ],
        "units": "scene units of transforms.json; diameter = equivalent diameter; confidence = share of view"
        " resamples in which the instance survives as one instance",
        "warnings": list(result.warnings),
        "parameters": parameters,
    }
    (folder / COUNT_FILE).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")


def write_cloud(path: Path, points: np.ndarray, colours: np.ndarray, crop_probability: np.ndarray, what: str) -> None:
    """An exported cloud as binary PLY: (N, 3) points (transforms.json frame), (N, 3) colours in 0..1 and a float
    ``crop_probability`` per point; ``what`` names the cloud in the header."""
    write_points_ply(
        path, points, colours, {"crop_probability": np.asarray(crop_probability, dtype=np.float32)},
        comment=f"{what} cloud exported by ns-cropcount, transforms.json frame",
    )


def _floats(values: np.ndarray) -> list[str]:
    return [f"{float(v):.6g}" for v in values]
