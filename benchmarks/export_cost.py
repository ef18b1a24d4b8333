"""Cost of the export (``cropnerf_ns.export``): wall time and peak memory, and how both grow with views and budget.

Loads a trained run once per measurement, in a fresh process (so each peak
resident memory is its own), and exports its clouds with the default
:class:`ExportConfig` except for the varied parameter: the ray budget
(``num_rays``) at all training views, and the number of training views
(evenly spread) at the default budget. Prints one row per measurement:
export seconds, rays rendered, points out, the process's resident memory
after loading and its peak during the export.

    python benchmarks/export_cost.py --config outputs/scene/cropnerf-cpu/run/config.yml
    python benchmarks/export_cost.py --config ... --budgets 50000 100000 200000 400000 --views 15 30 0

``--views 0`` means all training views. Run it on an idle machine: the
figures are wall-clock times.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path


def measure(config: Path, num_rays: int, views: int) -> dict:
    """Load ``config``, export with ``num_rays`` over ``views`` training views (0 = all); one result row."""
    import numpy as np
    import torch

    from cropnerf_ns.export import CloudExporter, ExportConfig, inspect_run, load_trained

    trained = load_trained(inspect_run(config))
    dataset = trained.pipeline.datamanager.train_dataset
    total = len(dataset.cameras)
    if 0 < views < total:
        keep = np.unique(np.linspace(0, total - 1, views).round().astype(int))
        dataset.cameras = dataset.cameras[torch.from_numpy(keep)]
    loaded_rss = _rss_mib()
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        clouds = CloudExporter(replace(ExportConfig(), num_rays=num_rays)).export(trained)
    seconds = time.perf_counter() - start
    return {
        "num_rays": num_rays, "views": len(dataset.cameras), "seconds": round(seconds, 2),
        "rays_rendered": clouds.rays_rendered, "env_points": len(clouds.env_points),
        "crop_points": len(clouds.crop_points), "rss_after_load_mib": round(loaded_rss),
        "peak_rss_mib": round(_rss_mib()), "device": trained.device,
    }  # fmt: skip


def _rss_mib() -> float:
    """Peak resident memory of this process so far (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, required=True, help="config.yml of a trained CropNeRF run")
    parser.add_argument("--budgets", type=int, nargs="+", default=[25_000, 50_000, 100_000, 200_000])
    parser.add_argument("--views", type=int, nargs="+", default=[15, 30, 0], help="training views (0 = all)")
    parser.add_argument("--worker", type=int, nargs=2, metavar=("NUM_RAYS", "VIEWS"), help=argparse.SUPPRESS)
    parser.add_argument("--json", type=Path, help="also write the rows to this file")
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(measure(args.config, *args.worker)))
        return
    from cropnerf_ns.export import ExportConfig

    default = ExportConfig().num_rays
    plan = [(b, 0) for b in args.budgets] + [(default, v) for v in args.views if v != 0]
    rows = []
    print(f"{'rays':>8} {'views':>5} {'export s':>9} {'rendered':>9} {'env pts':>8} {'crop pts':>8} {'RSS MiB':>8} {'peak MiB':>8}")
    for num_rays, views in plan:
        done = subprocess.run(
            [sys.executable, __file__, "--config", str(args.config), "--worker", str(num_rays), str(views)],
            capture_output=True, text=True, timeout=3600,
        )
        if done.returncode != 0:
            sys.exit(f"error: export with {num_rays} rays and {views} views failed:\n{done.stderr[-2000:]}")
        row = json.loads(done.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{row['num_rays']:>8} {row['views']:>5} {row['seconds']:>9.1f} {row['rays_rendered']:>9} {row['env_points']:>8}"
              f" {row['crop_points']:>8} {row['rss_after_load_mib']:>8} {row['peak_rss_mib']:>8}", flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
