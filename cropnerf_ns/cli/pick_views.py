"""``cropnerf-pick-views SCENE -n 20``: which views to label, spread over the capture path.

Prints the picked images' paths (as ``transforms.json`` names them, in its order) on stdout, one
per line, and their spread around the plant on stderr. Needs the poses only: the images may not exist
yet (then ``w`` and ``h`` must be in ``transforms.json``), except with ``--copy-to``.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Annotated

import tyro
from rich.console import Console

from cropnerf_ns.outputs.atomic import write_text_atomic
from cropnerf_ns.data.scene import Scene, SceneError, load_scene
from cropnerf_ns.masks.coverage import (
    azimuths_and_elevations,
    coverage,
    farthest_point_views,
    plant_frame,
    view_features,
)

CONSOLE = Console(stderr=True)


def pick_views(scene: Scene, count: int, extend: bool = False) -> list[int]:
    """Indices (in scene order) of ``count`` views to label; with ``extend``, added to the masked ones."""
    frame = plant_frame(scene.cameras)
    start = [i for i, v in enumerate(scene.views) if v.mask_path is not None] if extend else []
    return sorted(farthest_point_views(view_features(scene.cameras, frame), count, start))


def main(
    scene: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="SCENE")],
    n: Annotated[int, tyro.conf.arg(aliases=["-n"])] = 20,
    extend: bool = False,
    output: Path | None = None,
    copy_to: Path | None = None,
) -> None:
    """Pick N views of SCENE to label, spread around the plant (farthest-point sampling on camera poses).

    Args:
        scene: The scene folder (or its transforms.json).
        n: How many views to pick: counting a trained model wants a quarter of the views masked or 20, whichever
            is fewer; points mode 15 to 30 of 150 (the paper).
        extend: Keep the views that already have a mask and pick N more, spread around them.
        output: Also write the list (one path per line, relative to SCENE) to this file.
        copy_to: Copy the picked images into this new or empty folder (for uploading to a labelling tool).
    """
    try:
        if n < 1:
            raise SceneError([f"-n {n}: pick at least one view"])
        loaded = load_scene(scene, require_images=copy_to is not None)
        picked = pick_views(loaded, n, extend)
        if copy_to is not None:
            _copy_images(loaded, picked, copy_to)
    except SceneError as err:
        for problem in err.problems:
            CONSOLE.print(f"[bold red]error:[/] {problem}", highlight=False, soft_wrap=True)
        sys.exit(1)
    names = [loaded.metadata["frames"][i]["file_path"] for i in picked]
    if output is not None:
        write_text_atomic(output, "".join(f"{name}\n" for name in names))
    if not picked:
        CONSOLE.print(f"every view of {loaded.root} already has a mask; nothing to pick")
    masked = {i for i, v in enumerate(loaded.views) if v.mask_path is not None} if extend else set()
    frame = plant_frame(loaded.cameras)
    if frame is not None and picked:
        azimuth, elevation = azimuths_and_elevations(loaded.cameras, frame)
        chosen = sorted(masked | set(picked))
        spread = coverage(azimuth[chosen], elevation[chosen])
        low, high = spread.elevation_range_deg
        CONSOLE.print(
            f"picked {len(picked)} of {len(loaded.views)} views" + (f" (plus {len(masked)} masked)" if masked else "")
            + f": largest azimuth gap {spread.largest_gap_deg:.0f} deg, elevations {low:.0f} to {high:.0f} deg",
            highlight=False,
        )
    for name in names:
        print(name)


def _copy_images(scene: Scene, picked: list[int], folder: Path) -> None:
    """Copy the picked views' images into ``folder`` (new or empty), atomically as a whole."""
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise SceneError([f"{folder}: exists and is not an empty folder; give a new folder to --copy-to"])
    staging = folder.parent / f".{folder.name}.partial"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        for index in picked:
            image = scene.views[index].image_path
            shutil.copy2(image, staging / image.name)
        if folder.exists():
            folder.rmdir()
        staging.rename(folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def entrypoint() -> None:
    """Console-script entry point."""
    tyro.cli(main)


if __name__ == "__main__":
    entrypoint()
