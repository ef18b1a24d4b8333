"""Held-out crop IoU and PSNR of a CropNeRF preset against training iterations.

Trains the preset (default ``cropnerf-cpu``) once per scene with nerfstudio's
own training loop and, at each checkpoint iteration, renders every held-out
view (nerfstudio's train/eval split) and prints what ``ns-eval`` would report,
the pooled crop IoU against the scene's masks (mean ``crop_overlap`` / mean
``crop_union``) and PSNR, beside the pooled IoU against exact masks
(``heldout_iou.py``: the scene's ``ground_truth/instances``, or the folder of
``--exact-masks``) and the training time so far (evaluation excluded).

    OMP_NUM_THREADS=1 python benchmarks/crop_iou.py [--scenes SCENE ...] [--exact-masks DIR ...]
        [--checkpoints 250 500 1000 2000] [--mask-noise moderate]
        [--output benchmarks/results/crop_iou.md] [--method.pipeline.model.crop-loss-mult 2 ...]

With no ``--scenes`` the default scene of ``cropnerf-synth`` is generated in a
temporary folder, its masks of ``--mask-noise`` (its exact masks are its
``ground_truth/instances``). Every ``ns-train`` option of the preset can be changed with
``--method.*`` (e.g. ``--method.pipeline.datamanager.pixel-sampler.crop-fraction 0``
for uniform ray sampling), so alternatives are measured with the same script.
``--output`` writes the table as Markdown (atomically), with the command line.
"""

from __future__ import annotations

import copy
import shlex
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import tyro

from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackLocation
from nerfstudio.engine.trainer import Trainer, TrainerConfig
from nerfstudio.scripts.train import _set_random_seed

from cropnerf_ns.outputs.atomic import write_text_atomic
from cropnerf_ns.method_configs import METHODS
from cropnerf_ns.synthetic import SceneConfig, generate_scene
from heldout_iou import score_heldout, score_text

Row = Dict[str, Optional[float]]


@dataclass
class Benchmark:
    """Train a preset on each scene and report held-out crop IoU and PSNR at checkpoint iterations."""

    scenes: Tuple[Path, ...] = ()
    """Scene folders (dataset convention); default: generate ``cropnerf-synth``'s default cotton scene."""
    exact_masks: Tuple[Path, ...] = ()
    """Exact masks (``<stem>.png``), one folder per scene in ``scenes`` order; default: each scene's
    ``ground_truth/instances`` (blender-dev scenes: render them with ``benchmarks/exact_masks.py``)."""
    mask_noise: str = "clean"
    """Mask noise preset of the generated default scene (``cropnerf-synth --mask-noise``)."""
    checkpoints: Tuple[int, ...] = (250, 500, 1000, 1500, 2000)
    """Iterations after which the held-out views are evaluated; training runs to the largest."""
    method: TrainerConfig = field(default_factory=lambda: copy.deepcopy(METHODS["cropnerf-cpu"][0]))
    """The preset to train (every ``ns-train`` option under ``--method.``)."""
    output: Optional[Path] = None
    """Write the tables as Markdown to this file."""
    title: str = "cropnerf-cpu"
    """Heading of the Markdown section."""


def evaluate(trainer: Trainer, exact_masks: Path) -> Row:
    """Held-out metrics of the trainer's current model, pooled as ``ns-eval`` pools them."""
    scores = score_heldout(trainer.pipeline, exact_masks)
    trainer.pipeline.train()
    return {"iou": scores["iou_masks"], "iou_exact": scores["iou_exact"], "psnr": scores["psnr"]}


def run_scene(scene: Path, exact_masks: Path, args: Benchmark, output_dir: Path) -> List[Row]:
    """Train on ``scene`` and evaluate at ``args.checkpoints``; one row per checkpoint."""
    config = copy.deepcopy(args.method)
    config.pipeline.datamanager.data = scene
    config.output_dir = output_dir
    config.vis = "tensorboard"
    config.max_num_iterations = max(args.checkpoints)
    config.set_timestamp()
    _set_random_seed(config.machine.seed)
    trainer = config.setup(local_rank=0, world_size=1)
    assert isinstance(trainer, Trainer)
    trainer.setup()
    rows: List[Row] = []
    clock = {"start": time.perf_counter(), "paused": 0.0}

    def checkpoint(step: int) -> None:
        paused = time.perf_counter()
        row = {"iterations": step + 1, "seconds": paused - clock["start"] - clock["paused"],
               **evaluate(trainer, exact_masks)}
        rows.append(row)
        print(f"{scene.name}: {row['iterations']:6d} it  IoU {score_text(row['iou'])} (exact masks {score_text(row['iou_exact'])})"
              f"  PSNR {row['psnr']:.2f} dB"
              f"  ({row['seconds']:.0f} s training)", flush=True)  # fmt: skip
        clock["paused"] += time.perf_counter() - paused

    trainer.callbacks.append(
        TrainingCallback([TrainingCallbackLocation.AFTER_TRAIN_ITERATION], checkpoint, iters=tuple(c - 1 for c in args.checkpoints))
    )
    try:
        trainer.train()
    finally:
        for process in getattr(trainer.pipeline.datamanager, "data_procs", []):
            process.terminate()
            process.join(timeout=30)
    return rows


def markdown(args: Benchmark, results: Dict[str, List[Row]]) -> str:
    """The results as a Markdown section: the command, then one table per scene."""
    command = " ".join(shlex.quote(a) for a in ["python", "benchmarks/crop_iou.py", *sys.argv[1:]])
    lines = [f"## {args.title}", "", f"`OMP_NUM_THREADS=1 {command}`", ""]
    for scene, rows in results.items():
        lines += [f"{scene}:", "", "| iterations | held-out crop IoU | against exact masks | PSNR (dB) | training time (s) |",
                  "|---:|---:|---:|---:|---:|"]
        lines += [f"| {r['iterations']:.0f} | {score_text(r['iou'])} | {score_text(r['iou_exact'])} | {r['psnr']:.2f} | {r['seconds']:.0f} |"
                  for r in rows]
        lines.append("")
    return "\n".join(lines)


def main(args: Benchmark) -> None:
    if not args.checkpoints or min(args.checkpoints) < 1:
        raise SystemExit("error: --checkpoints needs at least one iteration count >= 1")
    if args.exact_masks and len(args.exact_masks) != len(args.scenes):
        raise SystemExit("error: --exact-masks needs one folder per --scenes entry, in the same order")
    with tempfile.TemporaryDirectory() as tmp:
        scenes = {str(scene): scene for scene in args.scenes}
        if not scenes:
            name = f"`cropnerf-synth` default scene (cotton, 60 views 320x240, {args.mask_noise} masks)"
            scenes = {name: Path(tmp) / "cotton_default"}
            generate_scene(scenes[name], SceneConfig(mask_noise=args.mask_noise))
        missing = [s for s in scenes.values() if not (s / "transforms.json").is_file()]
        if missing:
            raise SystemExit(f"error: {missing[0]} has no transforms.json; pass scene folders to --scenes")
        exact = args.exact_masks or tuple(s / "ground_truth" / "instances" for s in scenes.values())
        for scene, masks in zip(scenes.values(), exact):
            if not masks.is_dir():
                print(f"warning: {masks} not found: no IoU against exact masks for {scene} (see --exact-masks)")
        results = {name: run_scene(scene, masks, args, Path(tmp) / "outputs")
                   for (name, scene), masks in zip(scenes.items(), exact)}
    text = markdown(args, results)
    print(text)
    if args.output is not None:
        write_text_atomic(args.output, text + "\n")


if __name__ == "__main__":
    main(tyro.cli(Benchmark))
