"""``cropnerf-import-masks SCENE --from FORMAT SOURCE``: write a scene's instance masks from another tool's format."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro
from rich.console import Console

from cropnerf_ns.cli.check import report_coverage
from cropnerf_ns.data.scene import SceneError, load_scene
from cropnerf_ns.masks import ImportReport, MaskImportConfig, MaskImportError, import_masks
from cropnerf_ns.masks.config import Format

CONSOLE = Console()
_LISTED = 8
"""Names listed before "and N more"."""


def main(
    scene: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="SCENE")],
    source: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="SOURCE")],
    from_: Annotated[Format, tyro.conf.arg(name="from")],
    config: Annotated[MaskImportConfig, tyro.conf.OmitArgPrefixes] = MaskImportConfig(),
    overwrite: bool = False,
    dry_run: bool = False,
) -> None:
    """Import instance masks into SCENE/instances/ (one PNG per image stem) from SOURCE in the format --from.

    colour: folder of colour-coded instance images (PNG/JPEG); coco: a COCO JSON file (polygons, RLE);
    yolo: folder of YOLO segmentation .txt labels; sam: folder of SAM automatic-mask folders
    (SOURCE/<stem>/<k>.png); fruitnerf: folder of binary semantic masks (instances = connected components,
    marked semantic-only); labels: folder of single-channel label images. Masks are matched to images by
    file stem; the import is atomic (on any error the scene is left as it was).

    Args:
        scene: The scene folder (transforms.json, images/).
        source: The masks: a folder, or the COCO JSON file.
        from_: The source format.
        config: How sources become masks.
        overwrite: Replace an existing instances/ folder.
        dry_run: Read and convert everything, report, write nothing.
    """
    try:
        loaded = load_scene(scene)
        report = import_masks(loaded, from_, source, config, overwrite=overwrite, dry_run=dry_run)
    except SceneError as err:
        for problem in err.problems:
            CONSOLE.print(f"[bold red]error:[/] {problem}", highlight=False, soft_wrap=True)
        sys.exit(1)
    except MaskImportError as err:
        CONSOLE.print(f"[bold red]error:[/] {err}", highlight=False, soft_wrap=True)
        sys.exit(1)
    _print_report(report, loaded.root, dry_run)
    if not dry_run:
        report_coverage(load_scene(scene), CONSOLE)


def _print_report(report: ImportReport, root: Path, dry_run: bool) -> None:
    lines = []
    counts = np.array(list(report.instances.values()))
    lines.append(
        f"{'would write' if dry_run else 'wrote'} {len(report.instances)} masks to {root / 'instances'}"
        f" from {report.format} {report.source}: instances per view min {counts.min()},"
        f" median {np.median(counts):g}, max {counts.max()}"
    )
    if report.replaced and not dry_run:
        lines.append(f"replaced the {report.replaced} masks that were in {root / 'instances'}")
    if report.resized:
        sizes = ", ".join(sorted(set(report.resized.values())))
        lines.append(f"resized {len(report.resized)} masks with nearest-neighbour ({sizes})")
    if report.overlapping_pixels:
        lines.append(f"{report.overlapping_pixels} pixels claimed by several instances went to the smallest")
    if report.empty:
        lines.append(
            f"[yellow]skipped[/] {len(report.empty)} views with no instance in the source ({_names(report.empty)});"
            " --keep-empty imports them as all-background masks"
        )
    if report.unmatched_sources:
        lines.append(
            f"[yellow]unmatched:[/] {len(report.unmatched_sources)} masks name no image of the scene"
            f" ({_names(report.unmatched_sources)})"
        )
    if report.unmasked_views:
        lines.append(
            f"{len(report.unmasked_views)} views have no mask ({_names(report.unmasked_views)});"
            " they train colour and density only"
        )
    if report.semantic_only:
        lines.append(
            "[yellow]semantic-only:[/] instances are connected components of binary masks, so touching crops"
            " share a label (recorded in instances/masks.json)"
        )
    for line in lines:
        CONSOLE.print(line, highlight=False, soft_wrap=True)


def _names(names: list[str]) -> str:
    shown = ", ".join(names[:_LISTED])
    return shown + (f" and {len(names) - _LISTED} more" if len(names) > _LISTED else "")


def entrypoint() -> None:
    """Console-script entry point (tyro reports bad option values, exit status 2)."""
    tyro.cli(main)


if __name__ == "__main__":
    entrypoint()
