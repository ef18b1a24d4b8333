"""End to end: ``cropnerf-cpu`` trained on a small cotton plant, then nerfstudio's own tools on the checkpoint.

The session's one training run (``trained_cotton`` in conftest.py, a few
minutes on 2 CPU cores, made in the background while other tests run) serves
every test here but the last (a 300-iteration run of its own, with masks on a quarter of the views) and is never
written to; each subprocess has a timeout, so nothing hangs.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import BIN, ENV, TRAINING_SCENE, TrainedRun, ns, train
from cropnerf_ns.export.scoring import centroid_scores
from cropnerf_ns.synthetic import generate_scene

MIN_CROP_IOU = 0.7
"""The held-out crop IoU bar of the CPU preset. Measured 0.775 on the 6 held-out views (``benchmarks/crop_iou.py``,
the same scene; bolls about 1.8% of a view); 0.741 when every pixel's crop loss reached the density at full
strength, 0.042 with the crop loss kept off the density (40 views; benchmarks/results/crop_iou.md)."""
HELD_OUT_VIEWS = TRAINING_SCENE.num_views - math.ceil(0.9 * TRAINING_SCENE.num_views)
"""Views of nerfstudio's test split (its default ``train_split_fraction`` 0.9 keeps ceil(0.9 n) for training)."""
MIN_F1 = 0.8
"""Centroid F1 (Hungarian matching within one radius of a true centre), the bar of ``test_load_config.py``."""
MIN_PSNR = 20.5
"""Measured 21.31 dB (19.91 dB with every pixel's crop loss on the density at full strength, 20.67 dB with
the crop loss off the density and uniform rays)."""


def test_the_crop_field_matches_the_true_masks_on_held_out_views(trained_cotton: TrainedRun, tmp_path: Path) -> None:
    output = tmp_path / "eval.json"
    ns("ns-eval", "--load-config", str(trained_cotton.config), "--output-path", str(output), cwd=trained_cotton.workdir, timeout=900)
    results = json.loads(output.read_text())["results"]
    iou = results["crop_overlap"] / results["crop_union"]
    print(f"held-out crop IoU {iou:.3f}, PSNR {results['psnr']:.2f} dB, SSIM {results['ssim']:.3f}")
    assert "lpips" not in results or np.isfinite(results["lpips"])
    assert iou >= MIN_CROP_IOU
    assert results["psnr"] >= MIN_PSNR


def test_ns_render_renders_the_crop_map_of_downscaled_views(trained_cotton: TrainedRun, tmp_path: Path) -> None:
    """nerfstudio's images_N convention: render the held-out views at a quarter of their size (from a copy of the scene)."""
    scene = shutil.copytree(trained_cotton.scene, tmp_path / "scene")
    (scene / "images_4").mkdir()
    for image in (scene / "images").glob("*.png"):
        Image.open(image).resize((TRAINING_SCENE.width // 4, TRAINING_SCENE.height // 4), Image.Resampling.BOX).save(scene / "images_4" / image.name)
    ns(
        "ns-render", "dataset", "--load-config", str(trained_cotton.config), "--data", str(scene),
        "--output-path", str(tmp_path / "renders"), "--split", "test",
        "--downscale-factor", "4", "--image-format", "png", "--rendered-output-names", "rgb", "crop_colormap",
        cwd=trained_cotton.workdir, timeout=600,
    )  # fmt: skip
    crop_maps = sorted((tmp_path / "renders" / "test" / "crop_colormap").glob("*.png"))
    assert len(crop_maps) == HELD_OUT_VIEWS
    image = np.asarray(Image.open(crop_maps[0]))
    assert image.shape == (TRAINING_SCENE.height // 4, TRAINING_SCENE.width // 4, 3)
    assert image.reshape(-1, 3).std(axis=0).max() > 10  # crops and background differ


def test_ns_viewer_serves_the_checkpoint_on_loopback_only(trained_cotton: TrainedRun, tmp_path: Path) -> None:
    log = tmp_path / "viewer.log"
    with log.open("w") as out:
        viewer = subprocess.Popen(
            [str(BIN / "ns-viewer"), "--load-config", str(trained_cotton.config)],
            cwd=trained_cotton.workdir, stdout=out, stderr=subprocess.STDOUT, env=ENV, start_new_session=True,
        )
    try:
        deadline = time.monotonic() + 180
        found = None
        while found is None and time.monotonic() < deadline and viewer.poll() is None:
            time.sleep(1)
            found = re.search(r"http://(\d+\.\d+\.\d+\.\d+):(\d+)", log.read_text())  # viser's banner
        assert found, f"no viewer address in the output:\n{log.read_text()[-3000:]}"
        host, port = found.group(1), int(found.group(2))
        assert host == "127.0.0.1"
        with socket.create_connection((host, port), timeout=10):
            pass
        assert _listening_addresses(port) == {"127.0.0.1"}
    finally:
        # the whole session: SIGTERM skips the viewer's exit handlers, which would stop its data workers
        os.killpg(viewer.pid, signal.SIGTERM)
        try:
            viewer.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(viewer.pid, signal.SIGKILL)
            viewer.wait(timeout=30)


def _listening_addresses(port: int) -> set[str]:
    """IPv4 addresses with a socket listening on ``port`` (from /proc/net/tcp)."""
    addresses = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, local_port = local.split(":")
        if int(local_port, 16) == port and state == "0A":
            addresses.add(socket.inet_ntoa(bytes.fromhex(address)[::-1]))
    return addresses


SPARSE_ITERATIONS = 300
"""A short run of the preset: enough for the failure below (a crop cloud in shreds) and for its fix, in about a
third of the shared training's time."""


@pytest.mark.slow
def test_a_quarter_of_the_views_masked_trains_and_counts_the_plant(tmp_path: Path) -> None:
    # The paper's setting: instance masks (moderate noise) on 15 of the 60 views. Where no masked view sees a
    # point the crop field, learnt from those 15 alone, once decided crop by itself and took leaves and shreds
    # for crops: 150 instances of 20 (F1 0.24) from this run, 104 after the full 1000 iterations. With half of
    # every batch drawn into the crop regions of those 15 views, the unmasked views lacked rays: 24 of 20 from
    # this run (floaters in front of bolls), 13 seeded 2 (the lower bolls never formed).
    sparse = tmp_path / "sparse"
    generate_scene(sparse, replace(TRAINING_SCENE, mask_noise="moderate"))
    masks = sorted((sparse / "instances").glob("*.png"))
    for index, mask in enumerate(masks):
        if index % 4:
            mask.unlink()
    config = train(sparse, tmp_path, SPARSE_ITERATIONS)
    done = subprocess.run([str(BIN / "ns-cropcount"), "--load-config", str(config), "--output-dir", "count"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=1200, env=ENV)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    result = json.loads((tmp_path / "count" / "count.json").read_text())
    truth = json.loads((sparse / "ground_truth.json").read_text())
    assert result["parameters"]["num_masked_views"] == 15
    assert result["parameters"]["plant_box_source"] in ("crop field", "crop masks"), "the export found the plant"
    centres = np.array([i["center"] for i in truth["instances"]])
    radii = np.array([i["diameter"] / 2 for i in truth["instances"]])
    predicted = np.array([i["centroid"] for i in result["instances"]]).reshape(-1, 3)
    _, _, f1 = centroid_scores(predicted, centres, radii)
    print(f"count {result['count']} of {truth['count']} with 15 of 60 views masked, centroid F1 {f1:.2f}")
    assert abs(result["count"] - truth["count"]) <= 0.15 * truth["count"]
    assert f1 >= MIN_F1
