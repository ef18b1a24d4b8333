"""``cropnerf-check SCENE``: validate a scene folder and summarise it."""

from __future__ import annotations

import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro
from rich.console import Console
from rich.progress import track
from rich.table import Table

from cropnerf_ns.data.scene import Scene, SceneError, load_scene
from cropnerf_ns.masks.coverage import SURROUND_GAP_DEG, azimuths_and_elevations, coverage, plant_frame

CONSOLE = Console()
_LISTED = 40
"""Masked views named in the summary table; more are listed with ``--per-view``."""


@dataclass(frozen=True)
class SceneSummary:
    """What ``cropnerf-check`` reports about a scene."""

    num_views: int
    num_masked_views: int
    image_sizes: dict[tuple[int, int], int]
    """(width, height) in pixels -> number of views of that size."""
    instances_per_view: dict[str, int]
    """Image stem -> number of instance labels in its mask (masked views only)."""


def summarise_scene(scene: Scene, progress: bool = False) -> SceneSummary:
    """Count views, masked views, image sizes and the instances in every mask (decodes each mask once)."""
    views = scene.masked_views
    if progress:
        views = track(views, description="Reading masks", console=CONSOLE, transient=True)
    instances = {view.name: int(np.count_nonzero(np.unique(view.load_mask()))) for view in views}
    sizes = Counter((v.camera.width, v.camera.height) for v in scene.views)
    return SceneSummary(
        num_views=len(scene.views),
        num_masked_views=len(instances),
        image_sizes=dict(sizes),
        instances_per_view=instances,
    )


def main(scene: tyro.conf.Positional[Path], per_view: bool = False) -> None:
    """Validate SCENE (a folder with transforms.json, images/ and instance masks) and print a summary.

    Args:
        scene: The scene folder (or its transforms.json).
        per_view: Also list the number of instances in every masked view.
    """
    try:
        loaded = load_scene(scene)
        summary = summarise_scene(loaded, progress=True)
    except SceneError as err:
        for problem in err.problems:
            CONSOLE.print(f"[bold red]error:[/] {problem}", highlight=False, soft_wrap=True)
        sys.exit(1)

    table = Table(title=f"Scene {loaded.root}", show_header=False)
    table.add_row("views", str(summary.num_views))
    table.add_row("views with an instance mask", str(summary.num_masked_views))
    masked = list(summary.instances_per_view)
    if 0 < len(masked) < summary.num_views:
        more = f" and {len(masked) - _LISTED} more (--per-view)" if len(masked) > _LISTED else ""
        shown = ", ".join(masked[:_LISTED]) + more
        table.add_row("masked views", shown)
    if loaded.mask_info is not None:
        kind = "semantic-only: touching crops may share a label" if loaded.semantic_only else "instances"
        table.add_row("masks imported from", f"{loaded.mask_info.get('format', '?')} ({kind})")
    sizes = ", ".join(f"{w}x{h} ({n} views)" for (w, h), n in sorted(summary.image_sizes.items()))
    table.add_row("image size", sizes)
    counts = np.array(list(summary.instances_per_view.values()))
    if counts.size:
        table.add_row(
            "instances per masked view",
            f"min {counts.min()}, median {np.median(counts):g}, max {counts.max()}",
        )
    CONSOLE.print(table)
    if per_view:
        for name, count in summary.instances_per_view.items():
            CONSOLE.print(f"{name}: {count} instances", highlight=False)
    if summary.num_masked_views == 0:
        CONSOLE.print(f"[yellow]warning:[/] no view has an instance mask; counting needs masks in some views:"
                      f" {loaded.missing_masks_fix}", highlight=False, soft_wrap=True)
    else:
        report_coverage(loaded, CONSOLE)


def report_coverage(scene: Scene, console: Console) -> None:
    """Print where the masked views are around the plant; warn when they leave a side of it unmasked.

    The warning needs the capture itself to go around the plant (no gap between all views over
    :data:`SURROUND_GAP_DEG`) and the masked views to leave a larger gap than that.
    """
    masked = [i for i, v in enumerate(scene.views) if v.mask_path is not None]
    if not masked or len(masked) == len(scene.views):
        return
    frame = plant_frame(scene.cameras)
    if frame is None:
        console.print("masked views: the cameras do not look at a common point, so their spread is not checked")
        return
    azimuth, elevation = azimuths_and_elevations(scene.cameras, frame)
    everything, labelled = coverage(azimuth, elevation), coverage(azimuth[masked], elevation[masked])
    low, high = labelled.elevation_range_deg
    console.print(
        f"masked views around the plant: largest azimuth gap {labelled.largest_gap_deg:.0f} deg"
        f" (all views: {everything.largest_gap_deg:.0f} deg), elevations {low:.0f} to {high:.0f} deg",
        highlight=False,
    )
    if round(everything.largest_gap_deg) <= SURROUND_GAP_DEG < round(labelled.largest_gap_deg):  # as printed
        first, last = (scene.views[masked[i]].name for i in labelled.gap_between)
        console.print(
            f"[yellow]warning:[/] the masked views do not surround the plant: {labelled.largest_gap_deg:.0f} deg of"
            f" azimuth between the masked views {first} and {last} has none; mask views from that side too"
            f" (cropnerf-pick-views {scene.root} -n 5 --extend lists which)",
            highlight=False,
            soft_wrap=True,
        )


def entrypoint() -> None:
    """Console-script entry point."""
    tyro.cli(main)


if __name__ == "__main__":
    entrypoint()
