"""cropnerf-pick-views on the real capture path (147 frames), and the coverage it reports."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cropnerf_ns.cli.pick_views import pick_views
from cropnerf_ns.data import load_scene
from cropnerf_ns.masks.coverage import azimuths_and_elevations, coverage, plant_frame, view_features

TRAJECTORY = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cotton-capture-trajectory.json"
"""The real capture (147 frames, poses only; images not included)."""

pytestmark = pytest.mark.skipif(not TRAJECTORY.is_file(), reason=f"{TRAJECTORY} not present")


@pytest.fixture(scope="module")
def capture():
    scene = load_scene(TRAJECTORY, require_images=False)
    frame = plant_frame(scene.cameras)
    azimuth, elevation = azimuths_and_elevations(scene.cameras, frame)
    return scene, view_features(scene.cameras, frame), azimuth, elevation


def min_pair_distance(features: np.ndarray) -> float:
    d = np.linalg.norm(features[:, None] - features[None], axis=-1)
    d[np.diag_indices(len(features))] = np.inf
    return float(d.min())


def test_capture_frame(capture):
    scene, _, azimuth, elevation = capture
    assert len(scene.views) == 147
    everything = coverage(azimuth, elevation)
    assert everything.largest_gap_deg < 15  # several loops around the plant
    low, high = everything.elevation_range_deg
    assert 0 < low < 10 and 60 < high < 80  # README of the data: about 5 to 78 degrees


def test_twenty_views_surround_the_plant_and_are_spread(capture):
    scene, features, azimuth, elevation = capture
    picked = pick_views(scene, 20)
    assert len(picked) == 20 == len(set(picked)) and picked == sorted(picked)
    spread = coverage(azimuth[picked], elevation[picked])
    assert spread.largest_gap_deg < 50  # 20 views evenly around would leave 18 degrees
    low, high = spread.elevation_range_deg
    assert high - low > 50  # low and high loops both labelled
    # Spread: no two picks are near-duplicates, unlike random choices or every 7th frame.
    rng = np.random.default_rng(0)
    random_gaps, random_spacing = [], []
    for _ in range(200):
        choice = rng.choice(len(scene.views), 20, replace=False)
        random_gaps.append(coverage(azimuth[choice], elevation[choice]).largest_gap_deg)
        random_spacing.append(min_pair_distance(features[choice]))
    assert spread.largest_gap_deg < np.percentile(random_gaps, 10)
    assert min_pair_distance(features[picked]) > 2 * max(random_spacing)
    every_seventh = np.arange(0, 147, 7)[:20]
    assert min_pair_distance(features[picked]) > 2 * min_pair_distance(features[every_seventh])


def test_deterministic_and_extend(capture, tmp_path):
    scene = capture[0]
    assert pick_views(scene, 20) == pick_views(scene, 20)
    assert pick_views(scene, 200) == list(range(147))
    # With 3 views masked on one side, --extend fills the rest of the circle around them.
    azimuth, elevation = capture[2], capture[3]
    one_side = [int(i) for i in np.argsort(np.abs(((azimuth - 90) + 180) % 360 - 180))[:3]]
    root = tmp_path / "scene"
    (root / "instances").mkdir(parents=True)
    meta = json.loads(TRAJECTORY.read_text())
    for index in one_side:
        stem = Path(meta["frames"][index]["file_path"]).stem
        Image.fromarray(np.zeros((1440, 1920), np.uint8)).save(root / "instances" / f"{stem}.png")
    (root / "transforms.json").write_text(json.dumps(meta))
    masked_scene = load_scene(root, require_images=False)
    extra = pick_views(masked_scene, 10, extend=True)
    assert len(extra) == 10 and not set(extra) & set(one_side)
    together = sorted(set(extra) | set(one_side))
    assert coverage(azimuth[one_side], elevation[one_side]).largest_gap_deg > 300
    assert coverage(azimuth[together], elevation[together]).largest_gap_deg < 90


def test_command(tmp_path):
    listing = tmp_path / "picked.txt"
    run = subprocess.run(
        [sys.executable, "-m", "cropnerf_ns.cli.pick_views", str(TRAJECTORY), "-n", "20", "--output", str(listing)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    printed = run.stdout.split()
    assert len(printed) == 20 and all(p.startswith("images/frame_") for p in printed)
    assert listing.read_text().split() == printed
    assert "picked 20 of 147 views: largest azimuth gap" in " ".join(run.stderr.split())


def test_copy_to(tmp_path):
    root = tmp_path / "scene"
    (root / "images").mkdir(parents=True)
    meta = json.loads(TRAJECTORY.read_text())
    meta["frames"] = meta["frames"][:12]
    meta.update(w=8, h=6, cx=4.0, cy=3.0)
    for frame in meta["frames"]:
        Image.fromarray(np.zeros((6, 8, 3), np.uint8)).save(root / frame["file_path"])
    (root / "transforms.json").write_text(json.dumps(meta))
    out = tmp_path / "to_label"
    cmd = [sys.executable, "-m", "cropnerf_ns.cli.pick_views", str(root), "-n", "4", "--copy-to", str(out)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(Path(p).name for p in run.stdout.split())
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode == 1 and "exists and is not an empty folder; give a new folder to --copy-to" in again.stderr
    shutil.rmtree(out)
    (root / meta["frames"][0]["file_path"]).unlink()
    missing = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert missing.returncode == 1 and "image not found" in missing.stderr and "Traceback" not in missing.stderr
    assert not out.exists()
