"""report.html: written by ns-cropcount, self-contained, and rendered by headless Chromium without errors."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from counting_scenes import sphere_scene
from cropnerf_ns.cli.cropcount import CropCountArgs, main
from cropnerf_ns.outputs.count_folder import instance_colours
from cropnerf_ns.counting import CountingConfig

CENTERS = [(0.0, 0.0, 0.0), (0.06, 0.0, 0.0), (0.0, 0.2, 0.05), (0.1, -0.15, 0.0)]
RADII = [0.03] * 4
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def counted(tmp_path_factory) -> Path:
    """A points-mode count of four spheres (grey, textured photos) with its report."""
    rng = np.random.default_rng(0)
    grey = lambda: rng.integers(60, 200, (180, 240, 1), dtype=np.uint8).repeat(3, axis=2)  # noqa: E731
    root = sphere_scene(tmp_path_factory.mktemp("scene"), CENTERS, RADII, 240, 180, rng, photo=grey)
    out = root / "count"
    args = CropCountArgs(data=root, crop_cloud=root / "crop.ply", env_cloud=root / "env.ply", output_dir=out,
                         counting=CountingConfig())
    assert main(args) == 0
    return out


def test_the_report_is_self_contained_and_outlines_every_instance(counted):
    page = (counted / "report.html").read_text()
    summary = json.loads((counted / "count.json").read_text())
    assert summary["count"] == 4
    assert "Count: <span id=\"count\">4</span>" in page and "90 % interval" in page
    assert not re.search(r"""(src|href)=["'](?!data:)""", page), "the page must load nothing from outside"
    numbered = {int(n) for n in re.findall(r'<text class="num" data-id="(\d+)"', page)}
    assert numbered == {0, 1, 2, 3}
    assert len(re.findall(r'<polygon class="outline"', page)) >= 4
    assert len(re.findall(r'<polygon class="region"', page)) >= 4  # the masks' own regions
    assert page.count("<tr class=") == 4  # the instance table


def test_no_report_is_written_with_no_report(counted, tmp_path):
    scene = counted.parent
    args = CropCountArgs(data=scene, crop_cloud=scene / "crop.ply", env_cloud=scene / "env.ply", output_dir=tmp_path,
                         counting=CountingConfig(), report=False)
    assert main(args) == 0
    assert not (tmp_path / "report.html").exists()


def render(page: Path, tmp: Path) -> tuple[np.ndarray, str, list[str]]:
    """Headless Chromium: the screenshot (RGB array), the DOM after the scripts ran, and the console's errors."""
    common = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
              "--enable-logging=stderr", "--v=0", f"--user-data-dir={tmp / 'profile'}"]
    shot = tmp / "shot.png"
    run = subprocess.run([*common, "--window-size=1280,1600", f"--screenshot={shot}", page.as_uri()],
                         capture_output=True, text=True, timeout=60)
    dom = subprocess.run([*common, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=60)
    console = [line for line in (run.stderr + dom.stderr).splitlines()
               if "CONSOLE" in line and re.search(r"error|uncaught", line, re.I)]
    assert shot.is_file(), f"chromium wrote no screenshot: {run.stderr[-500:]}"
    return np.asarray(Image.open(shot).convert("RGB")), dom.stdout, console


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (.ci/env.sh installs Debian's chromium "
                    "where it runs as root with apt; elsewhere: apt-get install chromium)")
def test_chromium_renders_the_report_with_its_numbered_outlines_and_no_console_error(counted, tmp_path):
    pixels, dom, console = render(counted / "report.html", tmp_path)
    assert console == [], console
    assert 'data-ready="1"' in dom and "data-errors" not in dom, "the page's script did not run to its end"
    assert len(re.findall(r'<text class="num"', dom)) >= 4 and len(re.findall(r'<polygon class="outline"', dom)) >= 4
    assert pixels.std() > 20 and len(np.unique(pixels.reshape(-1, 3) // 16, axis=0)) > 20, "blank screenshot"
    # every instance's outline colour is on screen (the photos are grey: only the outlines and numbers are coloured)
    colours = (instance_colours(np.arange(4)) * 255).round()
    flat = pixels.reshape(-1, 3).astype(float)
    for colour in colours:
        assert (np.abs(flat - colour).max(axis=1) < 24).sum() > 30, f"no outline in colour {colour}"

    broken = tmp_path / "broken.html"  # the same checks catch a page whose script fails
    broken.write_text((counted / "report.html").read_text().replace("<script>", "<script>undefinedCall();", 1))
    _, dom, console = render(broken, tmp_path / "b")
    assert console and 'data-ready="1"' not in dom


def test_the_viewer_panel_gives_the_interval_and_the_legend_of_the_doubtful_marks(counted):
    from cropnerf_ns.outputs.count_folder import read_count
    from cropnerf_ns.model.count_overlay import count_status

    summary = json.loads((counted / "count.json").read_text())
    lo, hi = summary["count_interval"]
    status = count_status(read_count(counted))
    assert status == f"Count: 4, 90 % interval {lo}-{hi}; 0 doubtful (confidence below 0.8), ids marked ? ({counted})"
