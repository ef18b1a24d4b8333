"""``ns-cropcount``: count the crops of a scene and write the instances.

Two modes:

- ``--load-config CONFIG`` (a CropNeRF run's config.yml): load the trained
  model (GPU if there is one, else CPU) from any working directory, export its
  environment and crop clouds aimed at the plant (:mod:`cropnerf_ns.export`),
  and count them with all the scene's masked views, held-out ones included.
  The scene is ``--data`` or the config's data path resolved against the
  folder training ran in. ``--output-dir`` defaults to ``<run folder>/cropcount``.
- Points mode (``--data SCENE --crop-cloud CROP.ply --env-cloud ENV.ply``): the
  clouds are PLY files in the frame of the scene's ``transforms.json``.

Writes ``--output-dir`` as a whole (the previous count there is replaced in one step, never mixed with the new):

- ``count.json``: ``count``, ``count_interval`` [lo, hi] at ``interval_level`` (0.9), ``instances`` (id,
  centroid, num_points, bbox_min, bbox_max, diameter; scene frame and units; ``confidence``, the share of view
  resamples the instance survives as one, ``views_seen`` and ``mean_reliability``), and the parameters used;
- ``instances.ply``: the crop points coloured by instance, with an int32 ``instance``
  vertex property (-1 = outlier);
- ``instances.csv``: one row per instance;
- with ``--load-config`` also ``env.ply`` and ``crop.ply`` (colour and a float
  ``crop_probability`` per point) and ``instances.png`` (the instances from three
  viewpoints, the count in the title, doubtful instances numbered in red);
- ``report.html`` (unless ``--no-report``): one page that opens from disk, the count, its interval and
  parameters, and the photos of the views that see the most instances with every counted instance outlined
  and numbered beside the view's mask (:mod:`cropnerf_ns.outputs.report`).

Every bad input stops with one ``error:`` line and exit code 1 before anything is written.
"""

from __future__ import annotations

import shlex
import sys
import warnings
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Optional

import numpy as np
import open3d as o3d
import tyro
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from cropnerf_ns.counting import CountingConfig, CountingError, CountingResult, check_points, count_instances
from cropnerf_ns.data.normalisation import normalisation_scale
from cropnerf_ns.data.ply import ply_is_complete, ply_layout
from cropnerf_ns.data.scene import Scene, SceneError, load_scene
from cropnerf_ns.export.config import ExportConfig
from cropnerf_ns.export.loading import ExportError, RunInfo, TrainedModel, inspect_run, load_trained, training_folder
from cropnerf_ns.export.scene_check import (
    alignment_problem, crop_alignment, empty_crop_problem, environment_problem, frame_problem,
)
from cropnerf_ns.outputs.atomic import FolderReplacement, OutputError
from cropnerf_ns.outputs.count_folder import (
    COUNT_FILE, COUNT_FILES, CROP_FILE, CSV_FILE, DEFAULT_OUTPUT, ENV_FILE, PICTURE_FILE, PLY_FILE, REPORT_FILE,
    estimated_bytes, interval_line, write_cloud, write_count_files,
)
from cropnerf_ns.outputs.picture import write_picture
from cropnerf_ns.outputs.report import write_report

if TYPE_CHECKING:
    from cropnerf_ns.export.clouds import Clouds  # torch and nerfstudio: only --load-config loads them

CONSOLE = Console(stderr=False)
MIN_MASKED_SHARE = 0.25
MIN_MASKED_VIEWS = 20
"""``--load-config`` warns when fewer than :func:`masks_wanted` views have masks: a quarter of the views, at most
20 (the paper's 15 to 30 of 150). The fewest that counted well from a trained CPU model: 15 of 60 and 20 of 60
or 147 views; 10 of 60 did not (``benchmarks/results/sparse_masks_nerf.md`` and ``sparse_masks_export.md``). The
warning changes no count; points mode needs fewer masks (``benchmarks/results/sparse_masks.md``)."""
LANDING_WARNING_SHARE = 0.8
"""``--load-config`` warns when the partition's size check kept a diameter below this share of the first one (the
masks' estimate, or ``--instance-diameter``): on NeRF clouds such landings have cut crops in pieces
(``benchmarks/results/nerf_accuracy.md``), while points-mode clouds land correctly from a size too large. Landings
stop at the masks' estimate over ``1 + size_tolerance`` (:func:`cropnerf_ns.counting.size.bounded_landing`), so
from the estimate only a probe that was kept goes below this share. The warning changes no count."""

OUTPUT_FIX = "give --output-dir a new or empty folder you can write, or a count folder to replace"


class InputError(Exception):
    """A command-line input is unusable; the message is one line naming the file and the fix."""


@dataclass(frozen=True)
class CropCountArgs:
    """Count crop instances from a trained CropNeRF model (--load-config) or from point clouds (points mode)."""

    load_config: Optional[Path] = None
    """config.yml of a CropNeRF run (outputs/<scene>/<method>/<time>/config.yml); replaces the clouds."""
    data: Optional[Path] = None
    """Scene folder (transforms.json, images/, instances/ masks); with --load-config, overrides the config's."""
    crop_cloud: Optional[Path] = None
    """Points mode: PLY of the crop points, in the transforms.json frame of --data."""
    env_cloud: Optional[Path] = None
    """Points mode: PLY of the whole scene's points (crop included), same frame."""
    output_dir: Optional[Path] = None
    """Folder for the outputs (created if needed); --load-config default: <run folder>/cropcount."""
    picture: bool = False
    """Points mode: also write instances.png (the instances from three viewpoints; seconds, longer for large
    clouds). --load-config always writes it."""
    report: bool = True
    """Write report.html: the count, its interval, and photos with every counted instance outlined and numbered
    beside the view's mask (--no-report to skip; a few seconds)."""
    counting: tyro.conf.OmitArgPrefixes[CountingConfig] = CountingConfig()
    export: ExportConfig = field(default_factory=ExportConfig)
    """With --load-config: how the clouds are sampled (cropnerf_ns.export.ExportConfig)."""


def read_cloud(path: Path, what: str) -> np.ndarray:
    """Points (N, 3) of a PLY file; :class:`InputError` naming the file if it is missing, unreadable,
    cut off (less data than its header declares) or has NaNs."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} not found; give the path of a PLY point cloud")
    layout = ply_layout(path)
    if layout is None or not {"x", "y", "z"} <= set(layout.vertex_properties):
        raise InputError(f"{path}: {what} is not a PLY file with x, y, z vertices; export the points as PLY")
    if not ply_is_complete(path, layout):
        raise InputError(f"{path}: {what} is cut off (less data than its header's {layout.vertices} vertices); copy or export it again")
    if layout.vertices == 0:
        return np.zeros((0, 3))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.t.io.read_point_cloud(str(path))
    points = cloud.point.positions.numpy().astype(np.float64).reshape(-1, 3) if "positions" in cloud.point else None
    if points is None or len(points) != layout.vertices:
        raise InputError(f"{path}: {what} cannot be read (truncated or corrupt PLY); re-export it")
    try:
        return check_points(points, what)
    except CountingError as err:
        raise InputError(f"{path}: {err}") from None


Report = Callable[[str, int, int], None]


def progress_reporter(progress: Progress | None) -> Report:
    """A ``report(stage, done, total)`` that shows one rich task per stage."""
    tasks: dict[str, int] = {}

    def report(stage: str, done: int, total: int) -> None:
        if progress is None:
            return
        if stage not in tasks:
            tasks[stage] = progress.add_task(stage, total=total)
        progress.update(tasks[stage], completed=done, total=total)

    return report


def count_scene_points(
    scene: Scene, crop: np.ndarray, env: np.ndarray, config: CountingConfig, progress: Progress | None = None
) -> tuple[CountingResult, float]:
    """Count with the scene's masked views; returns the result and nerfstudio's normalisation scale."""
    views = scene.masked_views
    if not views:
        raise InputError(f"{scene.root}: no view has an instance mask; {scene.missing_masks_fix}")
    poses = np.stack([v.camera.camera_to_world for v in scene.views])
    scale = normalisation_scale(poses, scene.metadata)
    report = progress_reporter(progress)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = count_instances(
            crop, env, [v.camera for v in views], [v.load_mask for v in views], config, scale, report,
            semantic_only=scene.semantic_only,
        )
    return result, scale


def check_output_dir(path: Path) -> None:
    """:class:`InputError` if ``path`` (or a folder above it) exists and is not a folder."""
    for folder in (path, *path.parents):
        if folder.exists():
            if not folder.is_dir():
                raise InputError(f"{folder}: is a file, not a folder; give --output-dir a folder (new or existing)")
            return


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(), console=CONSOLE, transient=True,
    )


def _print_errors(lines: list[str]) -> int:
    for line in lines:
        CONSOLE.print(f"[bold red]error:[/] {line}", highlight=False, soft_wrap=True)
    return 1


def _count_points_mode(args: CropCountArgs) -> int:
    """Points mode: read and check the clouds, count, write the count folder; returns the exit code."""
    missing = [name for name, value in (("--data", args.data), ("--crop-cloud", args.crop_cloud),
                                        ("--env-cloud", args.env_cloud), ("--output-dir", args.output_dir)) if value is None]
    if missing:
        raise InputError(
            f"missing {', '.join(missing)}; give --load-config CONFIG (a trained run), or --data SCENE"
            " --crop-cloud CROP.ply --env-cloud ENV.ply --output-dir OUT (points mode)"
        )
    check_output_dir(args.output_dir)
    with FolderReplacement(args.output_dir, COUNT_FILES, OUTPUT_FIX) as out:
        scene = load_scene(args.data)
        crop = read_cloud(args.crop_cloud, "crop cloud")
        env = read_cloud(args.env_cloud, "environment cloud")
        for path, problem in (
            (args.crop_cloud, empty_crop_problem(scene, crop) or frame_problem(scene, crop)),
            (args.env_cloud, environment_problem(crop, env)
             or frame_problem(scene, env, "environment cloud", masks=False)),
        ):
            if problem:
                raise InputError(f"{path}: {problem}")
        out.reserve(estimated_bytes(len(crop), len(env)))
        with _progress() as progress:
            result, scale = count_scene_points(scene, crop, env, args.counting, progress)
        result = _with_alignment(result, scene, crop)
        parameters = {
            **_count_parameters(args, result, scale, scene),
            "data": str(args.data),
            "crop_cloud": str(args.crop_cloud),
            "env_cloud": str(args.env_cloud),
        }
        extra = ([PICTURE_FILE] if args.picture else []) + ([REPORT_FILE] if args.report else [])

        def write(folder: Path) -> None:
            if args.picture:
                write_picture(folder / PICTURE_FILE, crop, result.labels, result)
            if args.report:
                write_report(folder / REPORT_FILE, scene, crop, env, result, parameters,
                             folder / PICTURE_FILE if args.picture else None)
            write_count_files(folder, crop, result, parameters)

        out.commit(write)
    _finish(result, args.output_dir, extra, removed=out.removed)
    return 0


def _with_alignment(result: CountingResult, scene: Scene, crop: np.ndarray) -> CountingResult:
    """``result`` with a warning when the crop cloud looks shifted off the masks (measured at the kept size)."""
    diameter = result.instance_diameter or 0.0
    note = alignment_problem(crop_alignment(scene, crop, diameter), diameter) if result.count else None
    return replace(result, warnings=(*result.warnings, note)) if note else result


def _count_parameters(args: CropCountArgs, result: CountingResult, scale: float, scene: Scene) -> dict:
    return {
        **args.counting.to_dict(),
        "normalisation_scale": scale,
        "instance_diameter_estimate": result.diameter_passes[0] if result.diameter_passes else None,
        "instance_diameter": result.instance_diameter,
        "instance_diameter_passes": list(result.diameter_passes),
        "crop_elongation": result.elongation,
        "num_superclusters": result.num_superclusters,
        "total_subclusters": result.total_subclusters,
        "num_masked_views": len(scene.masked_views),
        "semantic_only_masks": scene.semantic_only,
    }


def _count_trained(args: CropCountArgs) -> int:
    """``--load-config``: load, export, count, write the count folder; returns the exit code."""
    if args.crop_cloud is not None or args.env_cloud is not None:
        raise InputError("--load-config exports its own clouds; leave out --crop-cloud and --env-cloud")
    info = inspect_run(args.load_config, args.data)
    output_dir = args.output_dir or info.config_path.parent / DEFAULT_OUTPUT
    check_output_dir(output_dir)
    with FolderReplacement(output_dir, COUNT_FILES, OUTPUT_FIX) as out:
        out.reserve(estimated_bytes(args.export.num_rays, args.export.num_rays))
        CONSOLE.print(f"Scene: {info.scene_path} (from {info.scene_source})", highlight=False, soft_wrap=True)
        with _progress() as progress:
            task = progress.add_task("Loading the model", total=None)
            trained: TrainedModel = load_trained(info)
            progress.update(task, total=1, completed=1)
            CONSOLE.print(
                f"Model: {trained.checkpoint} (step {trained.step}) on {trained.device}", highlight=False,
                soft_wrap=True,
            )
            with warnings.catch_warnings():  # nerfstudio's camera indexing warns once per ray batch under torch 2.x
                warnings.simplefilter("ignore", UserWarning)
                clouds = args.export.setup().export(trained, progress_reporter(progress))
            CONSOLE.print(
                f"Exported {len(clouds.env_points)} environment and {len(clouds.crop_points)} crop points"
                f" (plant box from the {clouds.box_source}, {clouds.rays_rendered} rays)", highlight=False,
            )
            problem = frame_problem(trained.scene, clouds.env_points, "environment cloud", masks=False)
            if problem:
                raise InputError(f"{info.config_path}: exported {problem}")
            out.reserve(estimated_bytes(len(clouds.crop_points), len(clouds.env_points)))
            result, scale = count_scene_points(
                trained.scene, clouds.crop_points, clouds.env_points, args.counting, progress
            )
        parameters = {
            **_count_parameters(args, result, scale, trained.scene),
            "load_config": str(info.config_path),
            "checkpoint": str(trained.checkpoint),
            "data": str(info.scene_path),
            "data_source": info.scene_source,
            "export": {k: v for k, v in vars(args.export).items() if not k.startswith("_")},
            "plant_box_source": clouds.box_source,
        }
        notes = (few_masks_warning(trained.scene), landing_warning(result, output_dir, info.scene_path))
        result = replace(result, warnings=(*result.warnings, *(note for note in notes if note)))
        result = _with_alignment(result, trained.scene, clouds.crop_points)

        def write(folder: Path) -> None:
            write_cloud(folder / ENV_FILE, clouds.env_points, clouds.env_colours, clouds.env_crop_probability,
                        "environment")
            write_cloud(folder / CROP_FILE, clouds.crop_points, clouds.crop_colours, clouds.crop_probability, "crop")
            write_picture(folder / PICTURE_FILE, clouds.crop_points, result.labels, result)
            if args.report:
                write_report(folder / REPORT_FILE, trained.scene, clouds.crop_points, clouds.env_points, result,
                             parameters, folder / PICTURE_FILE)
            write_count_files(folder, clouds.crop_points, result, parameters)

        out.commit(write)
    extra = [ENV_FILE, CROP_FILE, PICTURE_FILE] + ([REPORT_FILE] if args.report else [])
    _finish(result, output_dir, extra, viewer_hint(info, output_dir), out.removed)
    return 0


def viewer_hint(info: RunInfo, output_dir: Path) -> str:
    """The command that shows the count over the scene in ``ns-viewer`` (run where training ran, as config.yml's
    paths are relative to it), and the count folder to enter there unless it is the run's default."""
    folder = training_folder(info.config, info.config_path)
    config = info.config_path.relative_to(folder) if folder is not None else info.config_path
    command = f"ns-viewer --load-config {shlex.quote(str(config))}"
    if folder is not None:
        command = f"cd {shlex.quote(str(folder))} && {command}"
    default = output_dir.absolute() == info.config_path.parent / DEFAULT_OUTPUT
    where = "" if default else f" (then enter {output_dir.absolute()} as its Count folder)"
    return f"To see the instances over the scene: {command}{where}"


def masks_wanted(num_views: int) -> int:
    """Masked views below which ``--load-config`` warns: a quarter of ``num_views``, at most 20."""
    return min(MIN_MASKED_VIEWS, int(np.ceil(MIN_MASKED_SHARE * num_views)))


def few_masks_warning(scene: Scene) -> str | None:
    """With --load-config: what to do when fewer than :func:`masks_wanted` views have masks."""
    masked, total = len(scene.masked_views), len(scene.views)
    wanted = masks_wanted(total)
    if masked >= wanted:
        return None
    return (
        f"{scene.root}: only {masked} of {total} views have masks; a trained model counted well with masks on a"
        f" quarter of the views or on 20, and far too many with fewer: label {wanted - masked} more with"
        f" `cropnerf-pick-views {scene.root} -n {wanted - masked} --extend`"
    )


def landing_warning(result: CountingResult, output_dir: Path, scene_path: Path) -> str | None:
    """With --load-config: how to check a count whose size check landed below :data:`LANDING_WARNING_SHARE` of the
    first size (the masks' estimate, or ``--instance-diameter``), and the points-mode command that counts the
    exported clouds once at that size (no re-export; the other counting options as given)."""
    passes, kept = result.diameter_passes, result.instance_diameter
    if not passes or kept is None or kept >= LANDING_WARNING_SHARE * passes[0]:
        return None
    given, default = result.config, CountingConfig()
    options = [
        (f"--{f.name.replace('_', '-')}", str(getattr(given, f.name)))
        for f in fields(CountingConfig)
        if f.name not in ("instance_diameter", "size_passes") and getattr(given, f.name) != getattr(default, f.name)
    ]
    command = [
        "ns-cropcount", "--data", str(scene_path), "--crop-cloud", str(output_dir / CROP_FILE),
        "--env-cloud", str(output_dir / ENV_FILE), *(word for option in options for word in option),
        "--instance-diameter", repr(passes[0]), "--size-passes", "1", "--picture", "--output-dir",
        f"{output_dir}-first-size",
    ]
    return (
        f"the size check kept an instance diameter of {kept:.3g}, {kept / passes[0]:.2f} of the first size"
        f" ({passes[0]:.3g}); on NeRF clouds such a landing has cut crops in pieces. If {output_dir / PICTURE_FILE}"
        f" shows crops in pieces, count at the first size and compare its picture: {shlex.join(command)}"
    )


def _finish(
    result: CountingResult, output_dir: Path, extra: list[str], hint: str = "", removed: list[Path] = ()
) -> None:
    for stale in removed:
        CONSOLE.print(f"[yellow]warning:[/] removed {stale}, left by a count that was stopped", highlight=False,
                      soft_wrap=True)
    for note in result.warnings:
        CONSOLE.print(f"[yellow]warning:[/] {note}", highlight=False, soft_wrap=True)
    names = ", ".join([PLY_FILE, CSV_FILE, *extra])
    CONSOLE.print(f"Wrote {output_dir / COUNT_FILE}, {names}", highlight=False, soft_wrap=True)
    if hint:
        CONSOLE.print(hint, highlight=False, soft_wrap=True)
    CONSOLE.print(interval_line(result), highlight=False, soft_wrap=True)
    CONSOLE.print(f"[bold]Count: {result.count}[/]", highlight=False)


def main(args: CropCountArgs) -> int:
    """Run the count; returns the exit code (errors are printed as one line each)."""
    try:
        if args.load_config is not None:
            return _count_trained(args)
        return _count_points_mode(args)
    except SceneError as err:
        return _print_errors(err.problems)
    except CountingError as err:
        return _print_errors([f"{args.crop_cloud or args.load_config}: {err}"])
    except (InputError, ExportError, OutputError) as err:
        return _print_errors([str(err)])


def entrypoint() -> None:
    """Console script ``ns-cropcount``."""
    sys.exit(main(tyro.cli(CropCountArgs)))


if __name__ == "__main__":
    entrypoint()
