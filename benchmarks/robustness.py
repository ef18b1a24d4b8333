"""Bad inputs, one row each: a clean one-line error (or a correct count with a warning), nothing half-written.

    python benchmarks/robustness.py --work /tmp/robustness --output benchmarks/results/robustness.md

Every probe runs the command a user would run (``python -m cropnerf_ns.cli.<command>``, a fresh process) on a
small generated cotton plant (30 views at 320x240, moderate masks, seed 0) or a broken copy of it, and checks:

- **clean**: an expected refusal exits 1 with exactly one output line, ``error: ...``, that names the file (or
  folder) at fault and no traceback; an expected count exits 0 with ``Count: N`` as its last line;
- **nothing half-written**: after a refusal the output folder is absent (or byte for byte what it was), no
  staging folder or lock is left beside it, and a scene an import refused is as it was;
- **no wrong count in silence**: clouds shifted off the poses are refused or counted with a warning that gives
  the shift.

A row fails when any of its checks fails; the script exits 1 if a row failed.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import open3d as o3d
from PIL import Image

from cropnerf_ns.data.ply import write_points_ply
from cropnerf_ns.outputs.atomic import write_text_atomic
from cropnerf_ns.synthetic.config import SceneConfig
from cropnerf_ns.synthetic.generate import generate_scene

SCENE = replace(SceneConfig(num_views=30, width=320, height=240, seed=0), mask_noise="moderate")
"""The probes' scene: the generator's default cotton plant along the real capture path, moderate masks."""
SHIFT_DIRECTION = np.array([0.6, -0.48, 0.64])
"""Unit direction of the shifted-cloud probes (off every axis)."""
MISSING_CONFIG_SECONDS = 3.0
"""``--load-config`` on a path that does not exist must say so within this many seconds."""


@dataclass(frozen=True)
class Row:
    probe: str
    expected: str
    observed: str
    ok: bool | None
    """None: the probe could not run here."""


@dataclass(frozen=True)
class Run:
    code: int
    lines: list[str]
    seconds: float


def script(name: str) -> str:
    """The console script ``name`` installed beside this Python (what a user runs)."""
    path = Path(sys.executable).parent / name
    if not path.is_file():
        sys.exit(f"error: {path}: not installed; install the project (pip install -e .) in this environment")
    return str(path)


def run(command: list[str], cwd: Path, timeout: float = 300.0) -> Run:
    """Run the console script ``command[0]`` with ``command[1:]`` in ``cwd``; exit code, output lines, seconds."""
    start = time.perf_counter()
    done = subprocess.run([script(command[0]), *command[1:]], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, env={**os.environ, "COLUMNS": "400"})
    lines = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
    return Run(done.returncode, lines, time.perf_counter() - start)


def refused(result: Run, names: str) -> tuple[bool, str]:
    """Did ``result`` refuse in one clean line that names ``names``?"""
    text = " | ".join(result.lines)
    clean = (result.code == 1 and len(result.lines) == 1 and result.lines[0].startswith("error: ")
             and names in result.lines[0] and "Traceback" not in text)
    return clean, (result.lines[0] if clean else f"exit {result.code}: {text[:300]}")


def untouched(out: Path, before: dict[str, bytes] | None) -> tuple[bool, str]:
    """Is ``out`` as it was (absent when ``before`` is None), with nothing left beside it?"""
    now = {p.name: p.read_bytes() for p in out.iterdir()} if out.is_dir() else None
    left = sorted(p.name for p in out.parent.glob(f".{out.name}.*"))
    ok = now == before and not left
    return ok, "" if ok else f"output changed or left behind: {left or sorted(now or [])}"


def wait_for(condition: Callable[[], bool], seconds: float = 120.0) -> None:
    """Poll ``condition`` every 0.1 s until it holds (or ``seconds`` pass)."""
    end = time.perf_counter() + seconds
    while not condition() and time.perf_counter() < end:
        time.sleep(0.1)


def listing(folder: Path) -> dict[str, bytes] | None:
    return {p.name: p.read_bytes() for p in folder.iterdir()} if folder.is_dir() else None


def count_args(scene: Path, crop: Path, env: Path, out: Path, *extra: str) -> list[str]:
    return ["ns-cropcount", "--data", str(scene), "--crop-cloud", str(crop), "--env-cloud", str(env),
            "--output-dir", str(out), "--no-report", *extra]


class Probes:
    """The probes over one work folder; each method returns its row."""

    def __init__(self, work: Path) -> None:
        self.work = work
        self.scene = work / "scene"
        if not (self.scene / "transforms.json").is_file():
            generate_scene(self.scene, SCENE, overwrite=True)
        truth = self.scene / "ground_truth"
        self.crop, self.env = truth / "crop_points.ply", truth / "scene_points.ply"
        self.crop_points = np.asarray(o3d.io.read_point_cloud(str(self.crop)).points)
        self.env_points = np.asarray(o3d.io.read_point_cloud(str(self.env)).points)
        self.truth = int(json.loads((self.scene / "ground_truth.json").read_text())["count"])

    def folder(self, name: str) -> Path:
        path = self.work / _folder_name(name)
        shutil.rmtree(path, ignore_errors=True)
        path.mkdir(parents=True)
        return path

    def scene_copy(self, name: str) -> Path:
        path = self.work / _folder_name(name)
        shutil.rmtree(path, ignore_errors=True)
        shutil.copytree(self.scene, path)
        return path

    def cloud(self, folder: Path, name: str, points: np.ndarray) -> Path:
        write_points_ply(folder / name, points)
        return folder / name

    def refusal(self, probe: str, command: list[str], names: str, out: Path | None, cwd: Path,
                before: dict[str, bytes] | None = None, max_seconds: float | None = None) -> Row:
        result = run(command, cwd)
        clean, observed = refused(result, names)
        ok = clean
        if out is not None:
            whole, note = untouched(out, before)
            ok, observed = ok and whole, observed + (f"; {note}" if note else "")
        if max_seconds is not None and result.seconds > max_seconds:
            ok, observed = False, observed + f"; took {result.seconds:.1f} s"
        elif max_seconds is not None:
            observed += f" ({result.seconds:.1f} s)"
        return Row(probe, f"one line naming {Path(names).name}, nothing written", observed, ok)

    # --- the clouds -------------------------------------------------------------------------------------------
    def bad_cloud(self, probe: str, make: Callable[[Path], Path], which: str = "crop") -> Row:
        work = self.folder(probe)
        bad = make(work)
        crop, env = (bad, self.env) if which == "crop" else (self.crop, bad)
        out = work / "out"
        return self.refusal(probe, count_args(self.scene, crop, env, out), str(bad), out, work)

    def cut_ply(self, work: Path) -> Path:
        data = self.crop.read_bytes()
        (work / "cut.ply").write_bytes(data[: len(data) // 2])
        return work / "cut.ply"

    def empty_file(self, work: Path) -> Path:
        (work / "zero.ply").write_bytes(b"")
        return work / "zero.ply"

    def nan_points(self, work: Path) -> Path:
        points = self.crop_points.copy()
        points[::50] = np.nan
        return self.cloud(work, "nan.ply", points)

    def shifted_run(self, shift_cm: float) -> Row:
        work = self.folder(f"shift-{shift_cm:g}cm")
        shift = SHIFT_DIRECTION * shift_cm / 100
        crop = self.cloud(work, "crop.ply", self.crop_points + shift)
        env = self.cloud(work, "env.ply", self.env_points + shift)
        result = run(count_args(self.scene, crop, env, work / "out"), work)
        probe = f"both clouds shifted {shift_cm:g} cm off the poses"
        expected = "refused, or counted with a warning that gives the shift"
        if result.code == 1:
            clean, observed = refused(result, str(crop))
            return Row(probe, expected, "refused: " + observed, clean)
        warned = [line for line in result.lines if "lines up best with the masks when shifted by" in line]
        if result.code != 0 or not warned or not result.lines[-1].startswith("Count: "):
            return Row(probe, expected, f"exit {result.code}, no shift warning: {result.lines[-1:]}", False)
        offset = np.array([float(x) for x in warned[0].split("shifted by (")[1].split(")")[0].split(",")])
        error = float(np.linalg.norm(offset + shift)) * 100
        observed = f"{result.lines[-1]} of {self.truth}, warned: shift back by {np.round(offset * 100, 1)} cm"
        return Row(probe, expected, f"{observed} ({error:.1f} cm from the true shift)", error < 0.25 * shift_cm)

    # --- the scene --------------------------------------------------------------------------------------------
    def bad_scene(self, probe: str, damage: Callable[[Path], Path]) -> Row:
        scene = self.scene_copy(probe)
        at_fault = damage(scene)
        out = scene.parent / (scene.name + "-out")
        shutil.rmtree(out, ignore_errors=True)
        return self.refusal(probe, count_args(scene, self.crop, self.env, out), str(at_fault.name), out,
                            scene.parent)

    def transforms(self, scene: Path) -> dict:
        return json.loads((scene / "transforms.json").read_text())

    def write_transforms(self, scene: Path, data: dict) -> Path:
        (scene / "transforms.json").write_text(json.dumps(data))
        return scene / "transforms.json"

    def broken_json(self, scene: Path) -> Path:
        path = scene / "transforms.json"
        path.write_text(path.read_text()[:-200])
        return path

    def zero_rotation(self, scene: Path) -> Path:
        data = self.transforms(scene)
        matrix = np.array(data["frames"][3]["transform_matrix"])
        matrix[:3, :3] = 0.0
        data["frames"][3]["transform_matrix"] = matrix.tolist()
        return self.write_transforms(scene, data)

    def duplicate_frame(self, scene: Path) -> Path:
        data = self.transforms(scene)
        data["frames"].append(dict(data["frames"][0]))
        return self.write_transforms(scene, data)

    def first_mask(self, scene: Path) -> Path:
        return sorted((scene / "instances").glob("*.png"))[0]

    def wrong_size_mask(self, scene: Path) -> Path:
        path = self.first_mask(scene)
        Image.open(path).resize((100, 80)).save(path)
        return path

    def colour_mask(self, scene: Path) -> Path:
        path = self.first_mask(scene)
        Image.open(path).convert("RGB").save(path)
        return path

    def jpeg_mask(self, scene: Path) -> Path:
        path = self.first_mask(scene)
        Image.open(path).convert("L").save(path, format="JPEG")
        return path

    def truncated_mask(self, scene: Path) -> Path:
        path = self.first_mask(scene)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
        return path

    def truncated_mask_check(self) -> Row:
        scene = self.scene_copy("check-truncated-mask")
        path = self.truncated_mask(scene)
        result = run(["cropnerf-check", str(scene)], scene.parent)
        clean, observed = refused(result, path.name)
        return Row("cropnerf-check on a truncated mask PNG", f"one line naming {path.name}", observed, clean)

    def bad_coco(self) -> Row:
        scene = self.scene_copy("coco-bad")
        shutil.rmtree(scene / "instances")
        before = sorted(p.relative_to(scene) for p in scene.rglob("*"))
        coco = scene.parent / "coco-bad.json"
        coco.write_text('{"images": [{"id": 1, "file_name": "frame_00001.png"}], "annotations": [{"image_id": 1')
        result = run(["cropnerf-import-masks", str(scene), str(coco), "--from", "coco"], scene.parent)
        clean, observed = refused(result, coco.name)
        same = sorted(p.relative_to(scene) for p in scene.rglob("*")) == before
        return Row("cropnerf-import-masks with a cut-off COCO file", "one line naming the file, scene unchanged",
                   observed + ("" if same else "; the scene changed"), clean and same)

    # --- the output folder ------------------------------------------------------------------------------------
    def output_is_file(self) -> Row:
        work = self.folder("out-is-file")
        out = work / "out"
        out.write_text("a file")
        result = run(count_args(self.scene, self.crop, self.env, out), work)
        clean, observed = refused(result, str(out))
        return Row("--output-dir is a file", "one line naming it, the file kept", observed,
                   clean and out.read_text() == "a file")

    def unwritable(self) -> Row:
        work = self.folder("unwritable")
        parent = Path("/proc/cropnerf-unwritable") if os.geteuid() == 0 else work / "read-only"
        if parent != Path("/proc/cropnerf-unwritable"):
            parent.mkdir()
            parent.chmod(0o500)
        row = self.refusal("--output-dir in a folder that cannot be written", count_args(
            self.scene, self.crop, self.env, parent / "out"), str(parent), None, work, max_seconds=15.0)
        return replace(row, expected="one line naming the folder, before any counting (seconds)")

    def full_disk(self) -> Row:
        work = self.folder("full-disk")
        small = work / "small"
        small.mkdir()
        probe, expected = "--output-dir on a nearly full disk (a 2 MB file system)", "one line, before any counting"
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(small)], capture_output=True)
        if mounted.returncode != 0:
            return Row(probe, expected, "not run: mounting a small file system needs root", None)
        try:
            row = self.refusal(probe, count_args(self.scene, self.crop, self.env, small / "out"), str(small), None,
                               work, max_seconds=15.0)
            left = list(small.iterdir())
            return replace(row, expected=expected, observed=row.observed + (f"; left {left}" if left else ""),
                           ok=row.ok and "MB free" in row.observed and not left)
        finally:
            subprocess.run(["umount", str(small)], capture_output=True)

    def foreign_files(self) -> Row:
        work = self.folder("foreign")
        out = work / "photos"
        out.mkdir()
        (out / "IMG_0001.jpg").write_bytes(b"a photo")
        row = self.refusal("--output-dir holds other files", count_args(self.scene, self.crop, self.env, out),
                           str(out), out, work, before=listing(out))
        return replace(row, expected="one line naming the folder, its files kept")

    def replaced_not_merged(self) -> Row:
        work = self.folder("replace")
        out = work / "out"
        first = run(count_args(self.scene, self.crop, self.env, out, "--picture"), work)
        second = run(count_args(self.scene, self.crop, self.env, out), work)
        names = sorted(listing(out) or [])
        ok = first.code == 0 and second.code == 0 and names == ["count.json", "instances.csv", "instances.ply"]
        left = sorted(p.name for p in work.glob(".out.*"))
        return Row("a second count into the same folder", "the old instances.png gone, nothing left beside",
                   f"files after: {', '.join(names)}; left beside: {left or 'nothing'}", ok and not left)

    def killed(self) -> Row:
        work = self.folder("killed")
        out = work / "out"
        first = run(count_args(self.scene, self.crop, self.env, out), work)
        before = listing(out)
        command = [script("ns-cropcount"), *count_args(self.scene, self.crop, self.env, out)[1:]]
        process = subprocess.Popen(command, cwd=work, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_for(lambda: any(work.glob(".out.partial-*")))  # the count has started writing nothing yet
        time.sleep(1.0)
        process.send_signal(signal.SIGKILL)
        process.wait()
        same = listing(out) == before
        stale = sorted(p.name for p in work.glob(".out.partial-*"))
        again = run(count_args(self.scene, self.crop, self.env, out), work)
        cleaned = not list(work.glob(".out.*")) and again.code == 0
        ok = first.code == 0 and same and cleaned
        return Row("a count killed (SIGKILL) 1 s into its work, then run again",
                   "the old count whole; the next run removes the staging folder",
                   f"old count {'whole' if same else 'CHANGED'}, left: {stale or 'nothing'};"
                   f" next run {'cleaned and counted' if cleaned else 'did not clean'}", ok)

    def concurrent(self) -> Row:
        work = self.folder("concurrent")
        out = work / "out"
        command = [script("ns-cropcount"), *count_args(self.scene, self.crop, self.env, out)[1:]]
        first = subprocess.Popen(command, cwd=work, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        wait_for(lambda: (work / ".out.lock").exists())  # the first holds the folder
        first.send_signal(signal.SIGSTOP)  # and keeps it, however fast it would count, while the second runs
        try:
            second = run(count_args(self.scene, self.crop, self.env, out), work)
        finally:
            first.send_signal(signal.SIGCONT)
        first_out, _ = first.communicate(timeout=300)
        clean, observed = refused(second, str(out))
        whole = first.returncode == 0 and sorted(listing(out) or []) == ["count.json", "instances.csv",
                                                                           "instances.ply"]
        return Row("two counts into the same folder at once", "the second refused in one line, the first whole",
                   observed + ("" if whole else f"; first run: {first_out[-200:]}"), clean and whole)

    # --- trained runs -----------------------------------------------------------------------------------------
    def missing_config(self) -> Row:
        work = self.folder("missing-config")
        missing = work / "outputs" / "none" / "config.yml"
        row = self.refusal("--load-config on a missing config.yml", ["ns-cropcount", "--load-config", str(missing)],
                           missing.name, None, work, max_seconds=MISSING_CONFIG_SECONDS)
        return replace(row, expected=f"one line naming it within {MISSING_CONFIG_SECONDS:g} s")

    def code_in_config(self) -> Row:
        work = self.folder("code-config")
        marker = work / "ran"
        config = work / "config.yml"
        config.write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
        result = run(["ns-cropcount", "--load-config", str(config)], work)
        clean, observed = refused(result, str(config))
        return Row("--load-config on a config.yml that names Python code", "refused in one line, nothing run",
                   observed + ("; THE COMMAND RAN" if marker.exists() else ""), clean and not marker.exists())

    def rows(self) -> list[Row]:
        b = self.bad_cloud
        rows = [
            b("a missing crop PLY", lambda w: w / "absent.ply"),
            b("a crop PLY cut off mid-file", self.cut_ply),
            b("an empty (0-byte) crop PLY", self.empty_file),
            b("crop points with NaN", self.nan_points),
            b("a crop cloud 50 m off the frame", lambda w: self.cloud(w, "far.ply", self.crop_points + 50.0)),
            b("a crop cloud in nerfstudio's normalised frame",
              lambda w: self.cloud(w, "normalised.ply", (self.crop_points - self.crop_points.mean(0)) * 3.0)),
            b("an empty crop cloud while masks show crops", lambda w: self.cloud(w, "empty.ply", np.zeros((0, 3)))),
            b("an empty environment cloud", lambda w: self.cloud(w, "env-empty.ply", np.zeros((0, 3))), "env"),
            b("an environment cloud 8 cm apart from the crop cloud",
              lambda w: self.cloud(w, "env-apart.ply", self.env_points + [0.0, 0.0, 0.08]), "env"),
            b("an environment cloud in another frame",
              lambda w: self.cloud(w, "env-frame.ply", self.env_points * 0.2 + 3.0), "env"),
            *[self.shifted_run(cm) for cm in (1, 3, 5, 10)],
            self.bad_scene("a cut-off transforms.json", self.broken_json),
            self.bad_scene("a transform_matrix without a rotation", self.zero_rotation),
            self.bad_scene("a frame listed twice", self.duplicate_frame),
            self.bad_scene("a mask of the wrong size", self.wrong_size_mask),
            self.bad_scene("a colour mask", self.colour_mask),
            self.bad_scene("a JPEG mask", self.jpeg_mask),
            self.bad_scene("a truncated mask PNG", self.truncated_mask),
            self.truncated_mask_check(),
            self.bad_coco(),
            self.output_is_file(),
            self.unwritable(),
            self.full_disk(),
            self.foreign_files(),
            self.replaced_not_merged(),
            self.killed(),
            self.concurrent(),
            self.missing_config(),
            self.code_in_config(),
        ]
        return rows


def _folder_name(text: str) -> str:
    """A plain folder name for a probe (letters, digits and dashes)."""
    return "".join(c if c.isalnum() else "-" for c in text).strip("-")


def table(rows: list[Row], seconds: float) -> str:
    lines = [
        "| probe | expected | observed | ok |",
        "|---|---|---|---|",
        *(f"| {r.probe} | {r.expected} | {r.observed.replace('|', '/')} | {_verdict(r.ok)} |" for r in rows),
    ]
    failed, skipped = sum(r.ok is False for r in rows), sum(r.ok is None for r in rows)
    return "\n".join(lines) + f"\n\n{len(rows)} probes, {failed} failing, {skipped} not run, {seconds:.0f} s.\n"


def _verdict(ok: bool | None) -> str:
    return "not run" if ok is None else "yes" if ok else "**no**"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, required=True, help="scratch folder (the scene is generated there)")
    parser.add_argument("--output", type=Path, help="write the table (Markdown) here")
    parser.add_argument("--header", default="", help="text put above the table in --output")
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    rows = Probes(args.work.absolute()).rows()
    text = table(rows, time.perf_counter() - start)
    print(text)
    if args.output:
        write_text_atomic(args.output, (args.header + "\n\n" if args.header else "") + text)
    return 1 if any(r.ok is False for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
