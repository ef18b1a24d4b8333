"""Held-out crop IoU of a trained run, against the scene's masks and against exact masks.

``ns-eval`` scores the crop field against the scene's own masks. When those
are noisy (moderate or severe presets, a real segmenter), the masks' noise
weighs on that score: a model that rendered the true crops exactly would
score only the IoU of the exact masks against the noisy ones.
This loads a run (from any folder, as ``ns-cropcount --load-config`` does),
renders every held-out view of nerfstudio's split and reports, pooled as
``ns-eval`` pools them (the model's own ``crop_overlap`` / ``crop_union``,
probability > 0.5):

- ``iou_masks``: against the scene's masks (what ``ns-eval`` reports);
- ``iou_exact``: against exact masks of the same views;
- ``iou_perfect``: the exact masks against the scene's masks, what a model
  that rendered the true crops exactly would score as ``iou_masks`` (not a
  strict bound: a model that learnt a bias the noisy masks share, such as a
  dilation, could score higher);
- ``psnr``; and ``views_exact``, how many of the masked held-out views have
  an exact mask (the two exact scores pool those views only).

Exact masks come from ``--exact-masks DIR`` (``<stem>.png``, label > 0 is
crop), else from the scene's ``ground_truth/instances`` (``cropnerf-synth``
writes them). For blender-dev scenes, render proxies with
``benchmarks/exact_masks.py``.

    python benchmarks/heldout_iou.py --load-config outputs/scene/cropnerf-cpu/run/config.yml [--json OUT]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Dict, Optional

import numpy as np
import torch

from cropnerf_ns.outputs.atomic import write_json_atomic
from cropnerf_ns.data.dataset import UNKNOWN, semantic_mask
from cropnerf_ns.export.loading import ExportError, inspect_run, load_trained


def heldout_iou(config: Path, exact_masks: Optional[Path] = None, data: Optional[Path] = None) -> Dict[str, object]:
    """Load the run of ``config`` and score its held-out views (:func:`score_heldout`)."""
    trained = load_trained(inspect_run(config, data))
    folder = exact_masks or trained.scene.root / "ground_truth" / "instances"
    return {"config": str(trained.config_path), "step": trained.step, **score_heldout(trained.pipeline, folder)}


def score_heldout(pipeline, exact_masks: Path) -> Dict[str, object]:
    """Pooled held-out crop IoU and PSNR of a loaded pipeline; exact masks from ``exact_masks/<stem>.png`` where
    present (views with a mask of the scene only); one row per view in ``views``. The pipeline is left in eval
    mode."""
    pipeline.eval()
    dataset = pipeline.datamanager.eval_dataset
    sums = {"masks": [0.0, 0.0], "exact": [0.0, 0.0], "perfect": [0.0, 0.0]}
    views, psnr, masked = [], [], 0
    for i in range(len(dataset)):
        stem = Path(dataset.image_filenames[i]).stem
        batch = dataset[i]
        with torch.no_grad():  # the dataset's cameras, scaled to its images, as ns-eval renders them
            outputs = pipeline.model.get_outputs_for_camera(dataset.cameras[i : i + 1].to(pipeline.device))
        metrics, _ = pipeline.model.get_image_metrics_and_images(outputs, batch)
        row = {"view": stem, "psnr": metrics["psnr"], "iou_masks": _ratio(metrics)}
        psnr.append(metrics["psnr"])
        _add(sums["masks"], metrics)
        exact_path = exact_masks / f"{stem}.png"
        has_mask = "crop_mask" in batch and bool((batch["crop_mask"] != UNKNOWN).any())
        masked += has_mask
        if has_mask and exact_path.is_file():
            shape = batch["crop_mask"].shape
            exact = semantic_mask(exact_path, "instance", (shape[1], shape[0]))  # resized as the dataset resizes
            exact_metrics, _ = pipeline.model.get_image_metrics_and_images(
                outputs, {**batch, "crop_mask": torch.from_numpy(exact)[..., None]}
            )
            exact, scene_mask = exact > 0, batch["crop_mask"][..., 0].numpy() == 1
            perfect = {"crop_overlap": float((exact & scene_mask).mean()), "crop_union": float((exact | scene_mask).mean())}
            row.update(iou_exact=_ratio(exact_metrics), iou_perfect=_ratio(perfect))
            _add(sums["exact"], exact_metrics)
            _add(sums["perfect"], perfect)
        views.append(row)
    pooled = {f"iou_{k}": (o / u if u > 0 else None) for k, (o, u) in sums.items()}
    views_exact = sum("iou_exact" in row for row in views)
    return {"exact_masks": str(exact_masks), "psnr": float(np.mean(psnr)) if psnr else None, **pooled,
            "views_masked": masked, "views_exact": views_exact, "views": views}


def score_text(value: Optional[float]) -> str:
    """A pooled score as printed: three decimals, ``n/a`` where no view scored it (None)."""
    return "n/a" if value is None else f"{value:.3f}"


def _ratio(metrics: Dict[str, float]) -> Optional[float]:
    union = metrics.get("crop_union", 0.0)
    return metrics["crop_overlap"] / union if union > 0 else None


def _add(total: list, metrics: Dict[str, float]) -> None:
    total[0] += metrics.get("crop_overlap", 0.0)
    total[1] += metrics.get("crop_union", 0.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--load-config", type=Path, required=True, help="config.yml of a CropNeRF run")
    parser.add_argument("--exact-masks", type=Path, help="exact masks (<stem>.png); default: SCENE/ground_truth/instances")
    parser.add_argument("--data", type=Path, help="the scene, where config.yml's path no longer finds it")
    parser.add_argument("--json", type=Path, help="write the results here")
    args = parser.parse_args()
    try:
        result = heldout_iou(args.load_config, args.exact_masks, args.data)
        for row in result["views"]:
            print("  ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()))
    except ExportError as err:
        raise SystemExit(f"error: {err}") from None
    print(f"held-out views {len(result['views'])} ({result['views_masked']} masked, {result['views_exact']} with an"
          f" exact mask in {result['exact_masks']}): IoU against the scene's masks {score_text(result['iou_masks'])},"
          f" against exact masks {score_text(result['iou_exact'])} (a perfect model: {score_text(result['iou_perfect'])}),"
          f" PSNR {score_text(result['psnr'])} dB")
    if args.json is not None:
        write_json_atomic(args.json, result)


if __name__ == "__main__":
    main()
