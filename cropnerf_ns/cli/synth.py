"""``cropnerf-synth --output-dir DIR``: generate a synthetic plant scene with exact ground truth."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import tyro
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from cropnerf_ns.synthetic import SceneConfig, generate_scene

CONSOLE = Console()


@dataclass(frozen=True)
class SynthArgs:
    """Generate a procedural plant with crops, rendered views, instance masks and ground truth."""

    output_dir: Path
    """Scene folder to write (must be absent or empty unless --overwrite)."""
    scene: tyro.conf.OmitArgPrefixes[SceneConfig] = SceneConfig()
    overwrite: bool = False
    """Replace a non-empty output folder."""


def main(args: SynthArgs) -> None:
    """Generate the scene and print one summary line (views, instances, time)."""
    start = time.perf_counter()
    columns = (TextColumn("Rendering"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    try:
        with Progress(*columns, console=CONSOLE, transient=True) as bar:
            task = bar.add_task("render", total=args.scene.num_views)
            truth = generate_scene(
                args.output_dir, args.scene, overwrite=args.overwrite,
                progress=lambda done, total: bar.update(task, completed=done),
            )
    except (ValueError, FileExistsError) as err:
        CONSOLE.print(f"[bold red]error:[/] {err}", highlight=False, soft_wrap=True)
        sys.exit(1)
    seconds = time.perf_counter() - start
    CONSOLE.print(
        f"{args.output_dir}: {args.scene.num_views} views {args.scene.width}x{args.scene.height}, "
        f"{truth.count} {args.scene.crop} instances visible ({args.scene.shape} shape, {truth.placed} placed, "
        f"{truth.config['num_instances']} asked), "
        f"masks {args.scene.mask_noise}, {seconds:.1f} s",
        highlight=False,
        soft_wrap=True,
    )


def entrypoint() -> None:
    """Console-script entry point."""
    main(tyro.cli(SynthArgs))


if __name__ == "__main__":
    entrypoint()
