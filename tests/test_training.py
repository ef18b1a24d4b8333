"""End to end: train ``cropnerf-cpu`` on a generated plant, then nerfstudio's own tools on the checkpoint.

One training run (module fixture) serves every test here. On 2 CPU cores the
module takes a few minutes; each subprocess has a timeout, so nothing hangs.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cropnerf_ns.synthetic import SceneConfig, generate_scene

BIN = Path(sys.executable).parent
SCENE = SceneConfig(crop="apple", num_instances=10, crop_diameter=0.12, leaf_density=0.6, num_views=60, width=240, height=180, seed=0)
"""A small apple plant seen by 60 cameras along the real capture path; nerfstudio's split holds out 6 of them.
(On the default cotton plant the bolls cover under 2% of a 320x240 view, too few pixels for a CPU-sized run.)"""
ITERATIONS = 1000
MIN_CROP_IOU = 0.75
"""Measured 0.816 (PSNR 22.7 dB) on the held-out views; nerfstudio's data process is not seeded, hence the margin."""
MIN_PSNR = 21.0
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
"""One thread per process: the trainer and nerfstudio's data process then share 2 cores without thrashing."""


def ns(*args: str, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    """Run a nerfstudio command of this environment in ``cwd``; fail with its output if it fails."""
    result = subprocess.run(
        [str(BIN / args[0]), *args[1:]], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=ENV
    )
    assert result.returncode == 0, f"{' '.join(args)} failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result


def train(scene: Path, workdir: Path, iterations: int) -> Path:
    """Train the CPU preset on ``scene``; the path of the run's config.yml."""
    ns(
        "ns-train", "cropnerf-cpu", "--data", str(scene), "--vis", "tensorboard", "--output-dir", "outputs",
        "--timestamp", "run", "--max-num-iterations", str(iterations), "--machine.seed", "0",
        cwd=workdir, timeout=1200,
    )  # fmt: skip
    config = workdir / "outputs" / scene.name / "cropnerf-cpu" / "run" / "config.yml"
    assert config.is_file()
    return config


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cropnerf")


@pytest.fixture(scope="module")
def scene(workdir: Path) -> Path:
    folder = workdir / "plant"
    generate_scene(folder, SCENE)
    return folder


@pytest.fixture(scope="module")
def trained(scene: Path, workdir: Path) -> Path:
    """config.yml of the CPU preset trained on :data:`SCENE` (relative to ``workdir``, as nerfstudio writes it)."""
    return train(scene, workdir, ITERATIONS).relative_to(workdir)


def test_the_crop_field_matches_the_true_masks_on_held_out_views(trained: Path, workdir: Path) -> None:
    ns("ns-eval", "--load-config", str(trained), "--output-path", "eval.json", cwd=workdir, timeout=900)
    results = json.loads((workdir / "eval.json").read_text())["results"]
    iou = results["crop_overlap"] / results["crop_union"]
    print(f"held-out crop IoU {iou:.3f}, PSNR {results['psnr']:.2f} dB, SSIM {results['ssim']:.3f}")
    assert "lpips" not in results or np.isfinite(results["lpips"])
    assert iou >= MIN_CROP_IOU
    assert results["psnr"] >= MIN_PSNR


def test_ns_render_renders_the_crop_map_of_downscaled_views(trained: Path, scene: Path, workdir: Path) -> None:
    """nerfstudio's images_N convention: render the held-out views at a quarter of their size."""
    (scene / "images_4").mkdir(exist_ok=True)
    for image in (scene / "images").glob("*.png"):
        Image.open(image).resize((SCENE.width // 4, SCENE.height // 4), Image.Resampling.BOX).save(scene / "images_4" / image.name)
    ns(
        "ns-render", "dataset", "--load-config", str(trained), "--output-path", "renders", "--split", "test",
        "--downscale-factor", "4", "--image-format", "png", "--rendered-output-names", "rgb", "crop_colormap",
        cwd=workdir, timeout=600,
    )  # fmt: skip
    crop_maps = sorted((workdir / "renders" / "test" / "crop_colormap").glob("*.png"))
    assert len(crop_maps) == 6
    image = np.asarray(Image.open(crop_maps[0]))
    assert image.shape == (SCENE.height // 4, SCENE.width // 4, 3)
    assert image.reshape(-1, 3).std(axis=0).max() > 10  # crops and background differ


def test_ns_viewer_serves_the_checkpoint_on_loopback_only(trained: Path, workdir: Path) -> None:
    log = workdir / "viewer.log"
    with log.open("w") as out:
        viewer = subprocess.Popen(
            [str(BIN / "ns-viewer"), "--load-config", str(trained)], cwd=workdir, stdout=out, stderr=subprocess.STDOUT, env=ENV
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
        viewer.terminate()
        try:
            viewer.wait(timeout=30)
        except subprocess.TimeoutExpired:
            viewer.kill()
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


def test_a_scene_with_a_third_of_its_views_unmasked_trains(scene: Path, workdir: Path) -> None:
    sparse = workdir / "sparse"
    shutil.copytree(scene, sparse)
    masks = sorted((sparse / "instances").glob("*.png"))
    for mask in masks[::3]:
        mask.unlink()
    config = train(sparse, workdir, 30)
    assert list((config.parent / "nerfstudio_models").glob("step-*.ckpt"))
