"""``ns-cropcount``: count the crops of a scene and write the instances.

Points mode: the crop and environment clouds are PLY files in the frame of the
scene's ``transforms.json`` (scene units); cameras and instance masks come from
the scene folder. Writes, atomically, into ``--output-dir``:

- ``count.json``: ``count``, ``instances`` (id, centroid, num_points, bbox_min, bbox_max,
  diameter; scene frame and units), and the parameters used;
- ``instances.ply``: the crop points coloured by instance, with an int32 ``instance``
  vertex property (-1 = outlier);
- ``instances.csv``: one row per instance.
"""

from __future__ import annotations

import colorsys
import csv
import io
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
import tyro
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from cropnerf_ns.cli._output import atomic_path, write_json_atomic, write_text_atomic
from cropnerf_ns.counting import CountingConfig, CountingError, CountingResult, check_points, count_instances
from cropnerf_ns.data.normalisation import normalisation_scale
from cropnerf_ns.data.scene import Scene, SceneError, load_scene

CONSOLE = Console(stderr=False)
COUNT_FILE = "count.json"
PLY_FILE = "instances.ply"
CSV_FILE = "instances.csv"


class InputError(Exception):
    """A command-line input is unusable; the message is one line naming the file and the fix."""


@dataclass(frozen=True)
class CropCountArgs:
    """Count crop instances in a crop point cloud, using the scene's cameras and instance masks."""

    data: Path
    """Scene folder (transforms.json, images/, instances/ masks)."""
    crop_cloud: Path
    """PLY of the crop points, in the transforms.json frame of --data."""
    env_cloud: Path
    """PLY of the whole scene's points (crop included), same frame."""
    output_dir: Path
    """Folder for count.json, instances.ply and instances.csv (created if needed)."""
    counting: tyro.conf.OmitArgPrefixes[CountingConfig] = CountingConfig()


def read_cloud(path: Path, what: str) -> np.ndarray:
    """Points (N, 3) of a PLY file; :class:`InputError` naming the file if it is missing, unreadable or has NaNs."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} not found; give the path of a PLY point cloud")
    declared = _ply_vertices(path)
    if declared is None:
        raise InputError(f"{path}: {what} is not a PLY file with x, y, z vertices; export the points as PLY")
    if declared == 0:
        return np.zeros((0, 3))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.t.io.read_point_cloud(str(path))
    points = cloud.point.positions.numpy().astype(np.float64).reshape(-1, 3) if "positions" in cloud.point else None
    if points is None or len(points) != declared:
        raise InputError(f"{path}: {what} cannot be read (truncated or corrupt PLY); re-export it")
    try:
        return check_points(points, what)
    except CountingError as err:
        raise InputError(f"{path}: {err}") from None


def _ply_vertices(path: Path) -> int | None:
    """The vertex count a PLY header declares, or None unless it is a PLY header with x, y, z vertex properties."""
    with path.open("rb") as fh:
        if fh.readline().strip() != b"ply":
            return None
        count, props, element = None, set(), None
        for _ in range(1000):
            words = fh.readline().decode("ascii", errors="replace").split()
            if not words:
                continue
            if words[0] == "end_header":
                return count if count is not None and {"x", "y", "z"} <= props else None
            if words[0] == "element" and len(words) == 3:
                element = words[1]
                if element == "vertex":
                    count = int(words[2]) if words[2].isdigit() else None
            elif words[0] == "property" and element == "vertex":
                props.add(words[-1])
    return None


def count_scene_points(
    scene: Scene, crop: np.ndarray, env: np.ndarray, config: CountingConfig, progress: Progress | None = None
) -> tuple[CountingResult, float]:
    """Count with the scene's masked views; returns the result and nerfstudio's normalisation scale."""
    views = scene.masked_views
    if not views:
        raise InputError(f"{scene.root}: no view has an instance mask; add instances/<image stem>.png masks")
    poses = np.stack([v.camera.camera_to_world for v in scene.views])
    scale = normalisation_scale(poses, scene.metadata)
    tasks: dict[str, int] = {}

    def report(stage: str, done: int, total: int) -> None:
        if progress is None:
            return
        if stage not in tasks:
            tasks[stage] = progress.add_task(stage, total=total)
        progress.update(tasks[stage], completed=done, total=total)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = count_instances(
            crop, env, [v.camera for v in views], [v.load_mask for v in views], config, scale, report
        )
    return result, scale


def instance_colours(labels: np.ndarray) -> np.ndarray:
    """(N, 3) float colours: a distinct hue per instance id (golden-ratio steps), grey for -1."""
    ids = np.unique(labels[labels >= 0])
    table = {int(i): colorsys.hsv_to_rgb((0.618034 * i) % 1.0, 0.75, 0.95) for i in ids}
    colours = np.full((len(labels), 3), 0.5)
    for i, rgb in table.items():
        colours[labels == i] = rgb
    return colours


def write_instance_ply(path: Path, points: np.ndarray, labels: np.ndarray) -> None:
    """Binary PLY: float x, y, z, uchar red, green, blue (by instance) and int ``instance`` (-1 = outlier).

    Written directly (open3d cannot write an empty cloud); open3d and other PLY readers load it.
    """
    colours = np.round(instance_colours(labels) * 255).astype(np.uint8)
    vertex = np.empty(
        len(points),
        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
               ("instance", "<i4")],
    )
    for k, axis in enumerate("xyz"):
        vertex[axis] = points[:, k]
    for k, channel in enumerate(("red", "green", "blue")):
        vertex[channel] = colours[:, k]
    vertex["instance"] = labels
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment crop points by instance (-1 = outlier), scene frame\n"
        f"element vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty int instance\nend_header\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vertex.tobytes())


def write_outputs(output_dir: Path, crop: np.ndarray, result: CountingResult, parameters: dict) -> None:
    """Write instances.ply, instances.csv and (last) count.json, each atomically."""
    output_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(output_dir / PLY_FILE) as tmp:
        write_instance_ply(tmp, crop, result.labels)

    rows = io.StringIO()
    writer = csv.writer(rows, lineterminator="\n")
    writer.writerow(
        ["id", "num_points", "centroid_x", "centroid_y", "centroid_z", "bbox_min_x", "bbox_min_y", "bbox_min_z",
         "bbox_max_x", "bbox_max_y", "bbox_max_z", "diameter"]
    )
    for inst in result.instances:
        writer.writerow(
            [inst.id, inst.num_points, *_floats(inst.centroid), *_floats(inst.bbox_min), *_floats(inst.bbox_max),
             f"{inst.diameter:.6g}"]
        )
    write_text_atomic(output_dir / CSV_FILE, rows.getvalue())

    write_json_atomic(
        output_dir / COUNT_FILE,
        {
            "count": result.count,
            "instances": [
                {
                    "id": inst.id,
                    "centroid": [float(x) for x in inst.centroid],
                    "num_points": inst.num_points,
                    "bbox_min": [float(x) for x in inst.bbox_min],
                    "bbox_max": [float(x) for x in inst.bbox_max],
                    "diameter": inst.diameter,
                }
                for inst in result.instances
            ],
            "units": "scene units of transforms.json; diameter = equivalent diameter",
            "warnings": list(result.warnings),
            "parameters": parameters,
        },
    )


def _floats(values: np.ndarray) -> list[str]:
    return [f"{float(v):.6g}" for v in values]


def main(args: CropCountArgs) -> int:
    """Run the count; returns the exit code (errors are printed as one line each)."""
    try:
        scene = load_scene(args.data)
        crop = read_cloud(args.crop_cloud, "crop cloud")
        env = read_cloud(args.env_cloud, "environment cloud")
        with Progress(
            TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
            TimeElapsedColumn(), console=CONSOLE, transient=True,
        ) as progress:
            result, scale = count_scene_points(scene, crop, env, args.counting, progress)
        parameters = {
            **args.counting.to_dict(),
            "normalisation_scale": scale,
            "instance_diameter_estimate": result.instance_diameter,
            "num_superclusters": result.num_superclusters,
            "total_subclusters": result.total_subclusters,
            "num_masked_views": len(scene.masked_views),
            "data": str(args.data),
            "crop_cloud": str(args.crop_cloud),
            "env_cloud": str(args.env_cloud),
        }
        write_outputs(args.output_dir, crop, result, parameters)
    except SceneError as err:
        for problem in err.problems:
            CONSOLE.print(f"[bold red]error:[/] {problem}", highlight=False, soft_wrap=True)
        return 1
    except CountingError as err:
        CONSOLE.print(f"[bold red]error:[/] {args.crop_cloud}: {err}", highlight=False, soft_wrap=True)
        return 1
    except InputError as err:
        CONSOLE.print(f"[bold red]error:[/] {err}", highlight=False, soft_wrap=True)
        return 1
    for note in result.warnings:
        CONSOLE.print(f"[yellow]warning:[/] {note}", highlight=False, soft_wrap=True)
    CONSOLE.print(f"Wrote {args.output_dir / COUNT_FILE}, {PLY_FILE}, {CSV_FILE}", highlight=False)
    CONSOLE.print(f"[bold]Count: {result.count}[/]", highlight=False)
    return 0


def entrypoint() -> None:
    """Console script ``ns-cropcount``."""
    sys.exit(main(tyro.cli(CropCountArgs)))


if __name__ == "__main__":
    entrypoint()
