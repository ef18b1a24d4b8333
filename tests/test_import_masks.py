"""cropnerf-import-masks: every source format against its source pixel by pixel, every refusal, atomicity."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from cropnerf_ns.data import load_scene
from cropnerf_ns.masks import MaskImportConfig, MaskImportError, import_masks
from cropnerf_ns.masks.coco import decode_rle

W, H = 96, 72
NAMES = ("f0", "f1", "f2", "f3")


def make_scene(root: Path, size: tuple[int, int] = (W, H), names=NAMES) -> Path:
    """A scene of ``names`` views (images only) on a ring, looking at the origin."""
    (root / "images").mkdir(parents=True)
    frames = []
    for i, name in enumerate(names):
        Image.fromarray(np.full((size[1], size[0], 3), 90, np.uint8)).save(root / "images" / f"{name}.jpg")
        angle = 2 * np.pi * i / len(names)
        eye = np.array([np.cos(angle), np.sin(angle), 0.3])
        back = eye / np.linalg.norm(eye)
        right = np.cross([0, 0, 1.0], back)
        right /= np.linalg.norm(right)
        c2w = np.eye(4)
        c2w[:3, :3] = np.stack([right, np.cross(back, right), back], axis=1)
        c2w[:3, 3] = eye
        frames.append({"file_path": f"images/{name}.jpg", "transform_matrix": c2w.tolist()})
    meta = {"fl_x": 80.0, "fl_y": 80.0, "cx": size[0] / 2, "cy": size[1] / 2, "w": size[0], "h": size[1], "frames": frames}
    (root / "transforms.json").write_text(json.dumps(meta))
    return root


def run_import(scene: Path, fmt: str, source: Path, **options):
    overwrite = options.pop("overwrite", False)
    dry_run = options.pop("dry_run", False)
    return import_masks(load_scene(scene), fmt, source, MaskImportConfig(**options), overwrite=overwrite, dry_run=dry_run)


def imported(scene: Path, name: str) -> np.ndarray:
    return np.asarray(Image.open(scene / "instances" / f"{name}.png"), dtype=np.int32)


def refusal(scene: Path, fmt: str, source: Path, **options) -> str:
    with pytest.raises(MaskImportError) as info:
        run_import(scene, fmt, source, **options)
    message = str(info.value)
    assert "\n" not in message
    return message


def assert_same_partition(labels: np.ndarray, truth: np.ndarray, rim: np.ndarray | None = None) -> None:
    """``labels`` equal ``truth`` up to renumbering (one-to-one), exactly outside ``rim``."""
    keep = np.ones(truth.shape, bool) if rim is None else ~rim
    pairs = set(zip(labels[keep].tolist(), truth[keep].tolist()))
    forward = {a: b for a, b in pairs}
    assert len(forward) == len(pairs), f"an imported label covers several source instances: {sorted(pairs)}"
    assert len(set(forward.values())) == len(forward), f"a source instance is split: {sorted(pairs)}"
    assert forward.get(0, 0) == 0
    assert len(np.unique(labels)) == len(np.unique(truth))


def boundary_band(truth: np.ndarray, width: int = 1) -> np.ndarray:
    """Pixels within ``width`` of a boundary between two labels of ``truth``."""
    edge = np.zeros(truth.shape, bool)
    edge[:, 1:] |= truth[:, 1:] != truth[:, :-1]
    edge[:, :-1] |= truth[:, 1:] != truth[:, :-1]
    edge[1:] |= truth[1:] != truth[:-1]
    edge[:-1] |= truth[1:] != truth[:-1]
    return ndimage.binary_dilation(edge, iterations=width - 1) if width > 1 else edge


# ---------------------------------------------------------------- colour-coded images

DISCS = [(20, 20, 12), (38, 24, 9), (70, 40, 16), (25, 55, 10), (85, 12, 8), (50, 52, 6)]
"""(x, y, radius) in pixels of the test instances; the first two touch."""
COLOURS = np.array(
    [[0, 0, 0], [220, 40, 40], [40, 200, 60], [60, 60, 230], [230, 220, 50], [120, 0, 0], [40, 200, 220]], np.float64
)
"""Background, then one colour per disc; 5 (dark red) is what a rim of red fading to black looks like."""


def antialiased_discs(supersample: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(RGB image with antialiased rims, true labels: the disc covering each pixel's centre)."""
    s = supersample
    yy, xx = (np.mgrid[0 : H * s, 0 : W * s] + 0.5) / s
    fine = np.zeros((H * s, W * s), np.int32)
    for label, (x, y, r) in enumerate(DISCS, start=1):
        fine[(xx - x) ** 2 + (yy - y) ** 2 < r * r] = label
    rgb = COLOURS[fine].reshape(H, s, W, s, 3).mean(axis=(1, 3))
    cy, cx = (np.mgrid[0:H, 0:W] + 0.5)
    truth = np.zeros((H, W), np.int32)
    for label, (x, y, r) in enumerate(DISCS, start=1):
        truth[(cx - x) ** 2 + (cy - y) ** 2 < r * r] = label
    return np.round(rgb).astype(np.uint8), truth


def test_colour_png_and_jpeg(tmp_path):
    scene = make_scene(tmp_path / "scene")
    source = tmp_path / "colour"
    source.mkdir()
    rgb, truth = antialiased_discs()
    Image.fromarray(rgb).save(source / "f0.png")
    buffer = io.BytesIO()
    Image.fromarray(rgb).save(buffer, "JPEG", quality=80)
    (source / "f1.jpg").write_bytes(buffer.getvalue())
    flat = COLOURS[truth].astype(np.uint8)  # no antialiasing, exact colours
    Image.fromarray(flat).save(source / "f2.png")
    report = run_import(scene, "colour", source)
    assert report.instances == {"f0": 6, "f1": 6, "f2": 6}
    assert_same_partition(imported(scene, "f2"), truth)  # exact colours: exact labels
    rim = boundary_band(truth)  # pixels next to a border: 666 here
    for name, tolerance in (("f0", 0.02), ("f1", 0.08)):  # measured: 0 (PNG) and 27 (JPEG) rim pixels wrong
        labels = imported(scene, name)
        assert_same_partition(labels, truth, rim)  # exact away from borders, no instance split or joined
        mapping = {int(a): int(b) for a, b in zip(labels[~rim], truth[~rim])}
        wrong = np.vectorize(mapping.get)(labels) != truth
        assert wrong.sum() <= tolerance * rim.sum(), f"{name}: {wrong.sum()} of {rim.sum()} rim pixels wrong"
    # A rim of red fading into black is never taken for the dark-red instance.
    labels = imported(scene, "f0")
    dark_red = int(np.bincount(labels[truth == 5]).argmax())
    assert not np.any((labels == dark_red) & (truth != 5) & ~rim)
    assert np.count_nonzero((labels == dark_red) & (truth == 1)) == 0


def test_colour_background_and_alpha(tmp_path):
    scene = make_scene(tmp_path / "scene")
    source = tmp_path / "colour"
    source.mkdir()
    _, truth = antialiased_discs()
    white = COLOURS.copy()
    white[0] = 255
    Image.fromarray(white[truth].astype(np.uint8)).save(source / "f0.png")
    rgba = np.dstack([COLOURS[truth], np.where(truth > 0, 255, 0)]).astype(np.uint8)
    rgba[truth == 0, :3] = 77  # whatever is under transparent pixels is background
    Image.fromarray(rgba, "RGBA").save(source / "f1.png")
    run_import(scene, "colour", source, background=(255, 255, 255))
    assert_same_partition(imported(scene, "f0"), truth)
    assert_same_partition(imported(scene, "f1"), truth)


def test_colour_slivers_kept_in_lossless_files(tmp_path):
    """A 2 x 3 pixel sliver of its own colour has no flat pixel but is an instance; rim blends are not."""
    scene = make_scene(tmp_path / "scene")
    source = tmp_path / "colour"
    source.mkdir()
    rgb, truth = antialiased_discs()
    rgb[60:62, 80:83] = (250, 250, 250)
    truth[60:62, 80:83] = 7
    Image.fromarray(rgb).save(source / "f0.png")
    assert run_import(scene, "colour", source).instances == {"f0": 7}
    assert_same_partition(imported(scene, "f0"), truth, boundary_band(truth) & (truth != 7))
    assert run_import(scene, "colour", source, overwrite=True, min_sliver_pixels=7).instances == {"f0": 6}  # too small now


# ---------------------------------------------------------------- COCO

RLE_REFERENCE = "R=5P16K4M2N2N2O0O2O000O2O00000001N10001N101N2N2N3L5Jg63YI0000000000000b1"
"""pycocotools 2.0 ``mask.encode`` of :func:`rle_reference_mask` (a 40 x 50 disc and square)."""


def rle_reference_mask() -> np.ndarray:
    mask = np.zeros((40, 50), bool)
    yy, xx = np.mgrid[:40, :50]
    mask[(yy - 20) ** 2 + (xx - 22) ** 2 < 150] = True
    mask[30:38, 40:48] = True
    return mask


def inside_convex(polygon: np.ndarray, shape: tuple[int, int], margin: float = 0.0) -> np.ndarray:
    """Pixels whose centre is inside the convex ``polygon`` (either orientation) by more than ``margin`` pixels."""
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]] + 0.5
    area = 0.5 * np.sum(polygon[:, 0] * np.roll(polygon[:, 1], -1) - np.roll(polygon[:, 0], -1) * polygon[:, 1])
    sign = 1.0 if area > 0 else -1.0
    inside = np.ones(shape, bool)
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        edge = b - a
        cross = sign * (edge[0] * (yy - a[1]) - edge[1] * (xx - a[0])) / np.linalg.norm(edge)
        inside &= cross > margin
    return inside


def polygon_truth(polygons: list[np.ndarray], shape) -> tuple[np.ndarray, np.ndarray]:
    """(labels painted smallest-on-top, pixels within 0.1 px of an edge) of convex polygons."""
    insides = [inside_convex(p, shape) for p in polygons]
    near = np.zeros(shape, bool)
    for p, inside in zip(polygons, insides):
        near |= inside ^ inside_convex(p, shape, 0.1)
        near |= inside_convex(p, shape, -0.1) & ~inside
    labels = np.zeros(shape, np.int32)
    for index in sorted(range(len(insides)), key=lambda i: -insides[i].sum()):
        labels[insides[index]] = index + 1
    return labels, near


BOLL_A = np.array([[10.0, 8.0], [40.5, 10.0], [30.0, 35.2]])
BOLL_B = np.array([[50.0, 30.0], [80.0, 30.0], [80.0, 60.0], [50.0, 60.0]])
BOLL_C = np.array([[70.0, 50.0], [90.0, 50.0], [90.0, 70.0], [70.0, 70.0]])
"""Overlaps BOLL_B; smaller, so it owns the overlap."""
LEAF = np.array([[0.0, 60.0], [40.0, 60.0], [40.0, 72.0]])


def column_runs(mask: np.ndarray) -> list[int]:
    """Uncompressed COCO RLE counts of a bool mask (column-major, starting with a background run)."""
    flat = mask.T.ravel().astype(np.int8)
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(flat)) + 1, [flat.size]])
    runs = np.diff(bounds).tolist()
    return [0] + runs if flat[0] else runs


HALF_SQUARE = (slice(5, 20), slice(10, 30))
"""Rows, columns of the square RLE instance on a half-resolution (48 x 36) COCO image."""


def write_coco(path: Path, images=None, annotations=None) -> None:
    square = np.zeros((36, 48), bool)
    square[HALF_SQUARE] = True
    images = images if images is not None else [
        {"id": 1, "file_name": "images/f0.jpg", "width": W, "height": H},
        {"id": 2, "file_name": "f1.jpg", "width": 48, "height": 36},
        {"id": 3, "file_name": "f3.jpg", "width": W, "height": H},
        {"id": 4, "file_name": "not_in_scene.jpg", "width": W, "height": H},
    ]
    annotations = annotations if annotations is not None else [
        {"id": 11, "image_id": 1, "category_id": 1, "segmentation": [BOLL_A.ravel().tolist()], "iscrowd": 0},
        {"id": 12, "image_id": 1, "category_id": 1, "segmentation": [BOLL_B.ravel().tolist()], "iscrowd": 0},
        {"id": 13, "image_id": 1, "category_id": 1, "segmentation": [BOLL_C.ravel().tolist()], "iscrowd": 0},
        {"id": 14, "image_id": 1, "category_id": 2, "segmentation": [LEAF.ravel().tolist()], "iscrowd": 0},
        {"id": 21, "image_id": 2, "category_id": 1, "segmentation": {"size": [36, 48], "counts": column_runs(square)}, "iscrowd": 1},
        {"id": 22, "image_id": 2, "category_id": 2, "segmentation": [[0, 0, 10, 0, 10, 10]], "iscrowd": 0},
    ]
    categories = [{"id": 1, "name": "boll"}, {"id": 2, "name": "leaf"}]
    path.write_text(json.dumps({"images": images, "annotations": annotations, "categories": categories}))


def test_rle_matches_pycocotools():
    mask = decode_rle({"size": [40, 50], "counts": RLE_REFERENCE}, (40, 50), "test")
    np.testing.assert_array_equal(mask, rle_reference_mask())


@pytest.mark.parametrize("category", ["boll", "1"])
def test_coco_polygons_uncompressed_rle_and_category(tmp_path, category):
    scene = make_scene(tmp_path / "scene", names=("f0", "f1", "f3", "f4"))
    coco = tmp_path / "instances_default.json"
    write_coco(coco)
    report = run_import(scene, "coco", coco, categories=(category,))
    assert report.instances == {"f0": 3, "f1": 1}
    assert report.empty == ["f3"] and report.unmatched_sources == ["not_in_scene"]
    assert report.unmasked_views == ["f3", "f4"]
    truth, near_edge = polygon_truth([BOLL_A, BOLL_B, BOLL_C], (H, W))
    labels = imported(scene, "f0")
    assert_same_partition(labels, truth, near_edge)
    assert near_edge.sum() < 0.05 * (truth > 0).sum()
    assert np.all(labels[60:, :40] == 0)  # the leaf is filtered out
    square = np.zeros((H, W), bool)
    square[10:40, 20:60] = True  # the half-size RLE, upsampled 2x with nearest-neighbour
    np.testing.assert_array_equal(imported(scene, "f1") > 0, square)
    assert sorted(p.name for p in (scene / "instances").iterdir()) == ["f0.png", "f1.png", "masks.json"]


def test_coco_all_categories_and_compressed_rle_downsampled(tmp_path):
    scene = make_scene(tmp_path / "scene", size=(25, 20), names=("g", "f0"))
    coco = tmp_path / "c.json"
    images = [{"id": 3, "file_name": "g.png", "width": 50, "height": 40}, {"id": 1, "file_name": "f0.jpg", "width": 50, "height": 40}]
    annotations = [{"id": 31, "image_id": 3, "category_id": 2, "segmentation": {"size": [40, 50], "counts": RLE_REFERENCE}}]
    write_coco(coco, images, annotations)
    report = run_import(scene, "coco", coco, keep_empty=True)
    assert report.instances == {"g": 1, "f0": 0} and report.empty == []
    np.testing.assert_array_equal(imported(scene, "g") > 0, rle_reference_mask()[1::2, 1::2])
    assert not imported(scene, "f0").any()


def test_polygon_scaled_to_the_image(tmp_path):
    """A polygon on a half-size COCO image is scaled and drawn at the view's size, not upsampled."""
    scene = make_scene(tmp_path / "scene", names=("f0",))
    coco = tmp_path / "c.json"
    images = [{"id": 1, "file_name": "f0.jpg", "width": W // 2, "height": H // 2}]
    annotations = [{"id": 1, "image_id": 1, "category_id": 1, "segmentation": [(BOLL_A / 2).ravel().tolist()]}]
    write_coco(coco, images, annotations)
    run_import(scene, "coco", coco)
    truth, near_edge = polygon_truth([BOLL_A], (H, W))
    assert_same_partition(imported(scene, "f0"), truth, near_edge)


# ---------------------------------------------------------------- YOLO


def write_yolo_line(class_id: int, polygon: np.ndarray) -> str:
    return " ".join([str(class_id), *(f"{v:.6f}" for v in (polygon / (W, H)).ravel())])


def test_yolo_labels_and_class_filter(tmp_path):
    scene = make_scene(tmp_path / "scene")
    labels_dir = tmp_path / "dataset" / "train" / "labels"
    labels_dir.mkdir(parents=True)
    (tmp_path / "dataset" / "data.yaml").write_text("names: [boll, leaf]\n")
    lines = [write_yolo_line(0, BOLL_A), write_yolo_line(1, LEAF), write_yolo_line(0, BOLL_B), write_yolo_line(0, BOLL_C)]
    (labels_dir / "f0.txt").write_text("\n".join(lines) + "\n")
    (labels_dir / "f1.txt").write_text("")  # listed but unlabelled
    (labels_dir / "classes.txt").write_text("boll\nleaf\n")
    report = run_import(scene, "yolo", tmp_path / "dataset", classes=("boll",))
    assert report.instances == {"f0": 3} and report.empty == ["f1"] and report.unmatched_sources == []
    assert report.overlapping_pixels > 0
    truth, near_edge = polygon_truth([BOLL_A, BOLL_B, BOLL_C], (H, W))
    assert_same_partition(imported(scene, "f0"), truth, near_edge)
    run_import(scene, "yolo", labels_dir, classes=("1",), overwrite=True)
    leaf, near_leaf = polygon_truth([LEAF], (H, W))
    assert_same_partition(imported(scene, "f0"), leaf, near_leaf)


# ---------------------------------------------------------------- SAM per-instance folders


def test_sam_folders_smallest_mask_wins(tmp_path):
    scene = make_scene(tmp_path / "scene")
    source = tmp_path / "sam"
    (source / "f2").mkdir(parents=True)
    (source / "f3").mkdir()
    cluster = np.zeros((H, W), bool)
    cluster[10:50, 10:60] = True  # SAM's whole-cluster mask
    boll = np.zeros((H, W), bool)
    boll[20:40, 20:40] = True  # one boll inside it
    other = np.zeros((H, W), bool)
    other[45:70, 55:90] = True  # overlaps the cluster's corner
    for k, mask in enumerate([cluster, boll, other]):
        Image.fromarray(mask.astype(np.uint8) * 255).save(source / "f2" / f"{k}.png")
    (source / "f2" / "metadata.csv").write_text("id,area\n")
    report = run_import(scene, "sam", source)
    assert report.instances == {"f2": 3} and report.empty == ["f3"]
    labels = imported(scene, "f2")
    truth = np.zeros((H, W), np.int32)
    truth[cluster] = 1
    truth[other] = 3  # 875 pixels, smaller than the cluster's 2000
    truth[boll] = 2  # 400 pixels, smallest
    assert_same_partition(labels, truth)
    assert report.overlapping_pixels == int((cluster & boll).sum() + (cluster & other).sum())


# ---------------------------------------------------------------- FruitNeRF binary masks


def test_fruitnerf_components_semantic_only(tmp_path):
    scene = make_scene(tmp_path / "scene")
    source = tmp_path / "semantics"
    source.mkdir()
    _, discs = antialiased_discs()
    crop = discs > 0  # discs 1 and 2 touch: one component
    speck = np.zeros((H, W), bool)
    speck[2:4, 60:62] = True  # 4 pixels: dropped
    Image.fromarray(((crop | speck) * 255).astype(np.uint8)).save(source / "f0.png")
    Image.fromarray(crop.astype(np.uint8)).save(source / "f1.png")  # 0/1 values
    buffer = io.BytesIO()
    Image.fromarray((crop * 255).astype(np.uint8)).save(buffer, "JPEG", quality=85)
    (source / "f2.jpg").write_bytes(buffer.getvalue())
    report = run_import(scene, "fruitnerf", source)
    assert report.semantic_only and report.instances == {"f0": 5, "f1": 5, "f2": 5}
    truth = discs.copy()
    truth[truth == 2] = 1
    assert_same_partition(imported(scene, "f0"), truth)
    assert_same_partition(imported(scene, "f1"), truth)
    assert_same_partition(imported(scene, "f2"), truth, boundary_band(truth))
    loaded = load_scene(scene)
    assert loaded.semantic_only and [v.semantic_only for v in loaded.views] == [True, True, True, False]
    assert loaded.mask_info["format"] == "fruitnerf" and loaded.mask_info["instances"]["f0"] == 5
    run_import(scene, "labels", tmp_path / "scene" / "instances", overwrite=True)  # instance masks: not semantic-only
    assert not load_scene(scene).semantic_only


# ---------------------------------------------------------------- label images, resizing


def test_label_images_resized_by_integer_factors(tmp_path):
    scene = make_scene(tmp_path / "scene")
    source = tmp_path / "labels"
    source.mkdir()
    rng = np.random.default_rng(0)
    quarter = rng.integers(0, 4, (H // 4, W // 4)).astype(np.uint8)
    Image.fromarray(quarter).save(source / "f0.jpg.png")  # named after the image file: still matches f0
    double = rng.integers(0, 300, (2 * H, 2 * W)).astype(np.uint16)
    Image.fromarray(double).save(source / "f1.png")
    report = run_import(scene, "labels", source)
    assert report.resized == {"f0": f"{W // 4}x{H // 4} -> {W}x{H}", "f1": f"{2 * W}x{2 * H} -> {W}x{H}"}
    np.testing.assert_array_equal(imported(scene, "f0"), np.kron(quarter, np.ones((4, 4), np.uint8)))
    np.testing.assert_array_equal(imported(scene, "f1"), double[1::2, 1::2])
    assert Image.open(scene / "instances" / "f1.png").mode.startswith("I;16")


# ---------------------------------------------------------------- refusals: one line naming the file and the fix


def colour_source(tmp_path: Path, names=("f0", "f1")) -> Path:
    source = tmp_path / "colour"
    source.mkdir(exist_ok=True)
    _, truth = antialiased_discs()
    for name in names:
        Image.fromarray(COLOURS[truth].astype(np.uint8)).save(source / f"{name}.png")
    return source


def test_refuses_existing_masks_without_overwrite(tmp_path):
    scene = make_scene(tmp_path / "scene")
    source = colour_source(tmp_path)
    run_import(scene, "colour", source)
    message = refusal(scene, "colour", source)
    assert str(scene / "instances") in message and "already holds 3 files; pass --overwrite" in message
    assert run_import(scene, "colour", source, overwrite=True).replaced == 2


@pytest.mark.parametrize("named", ["other/m.png", "instances/m.png"])
def test_refuses_frame_instance_path_elsewhere(tmp_path, named):
    scene = make_scene(tmp_path / "scene")
    (scene / named).parent.mkdir()
    Image.fromarray(np.zeros((H, W), np.uint8)).save(scene / named)
    meta = json.loads((scene / "transforms.json").read_text())
    meta["frames"][1]["instance_path"] = named
    (scene / "transforms.json").write_text(json.dumps(meta))
    message = refusal(scene, "colour", colour_source(tmp_path), overwrite=True)
    assert "transforms.json frame 1" in message and f"{named!r} would hide" in message and "remove the key" in message
    meta["frames"][1]["instance_path"] = "instances/f1.png"  # names the mask the import writes: fine
    (scene / "transforms.json").write_text(json.dumps(meta))
    (scene / "instances").mkdir(exist_ok=True)
    Image.fromarray(np.zeros((H, W), np.uint8)).save(scene / "instances" / "f1.png")
    assert run_import(scene, "colour", colour_source(tmp_path), overwrite=True).instances == {"f0": 6, "f1": 6}


@pytest.mark.parametrize(
    ("bad_file", "expected"),
    [
        ("f1.jpg", "already given by f1.jpg; keep one of them"),
        ("f0.png", "mask is 96x73 but its image is 96x72, not an integer factor of it on both sides; export the mask at 96x72, 48x36, 32x24"),
        ("f0.png", "single-channel image, not colour-coded; import label images with --from labels"),
        ("f0.png", "cannot be read as an image (UnidentifiedImageError); re-export it"),
    ],
    ids=["duplicate-stem", "not-integer-factor", "single-channel", "unreadable"],
)
def test_colour_refusals(tmp_path, bad_file, expected):
    scene = make_scene(tmp_path / "scene")
    source = colour_source(tmp_path, names=("f1",))
    if "already given" in expected:
        Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(source / bad_file)
    elif "not an integer factor" in expected:
        Image.fromarray(np.zeros((H + 1, W, 3), np.uint8)).save(source / bad_file)
    elif "single-channel" in expected:
        Image.fromarray(np.zeros((H, W), np.uint8)).save(source / bad_file)
    else:
        (source / bad_file).write_bytes(b"not a png")
    message = refusal(scene, "colour", source)
    assert expected in message and message.startswith(str(source))
    assert not (scene / "instances").exists()


def test_colour_refusal_when_nothing_matches_names_examples(tmp_path):
    scene = make_scene(tmp_path / "scene")
    source = tmp_path / "colour"
    source.mkdir()
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(source / "mask_0001.png")
    message = refusal(scene, "colour", source)
    assert "masks like 'mask_0001', images like 'f0'" in message and "name each mask after its image's file stem" in message


def coco_with(tmp_path: Path, edit) -> Path:
    path = tmp_path / "c.json"
    write_coco(path)
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    ("edit", "options", "expected"),
    [
        (None, {"categories": ("fruit",)}, "no category 'fruit'; choose --categories from: boll (1), leaf (2)"),
        (lambda d: d["annotations"].append({"id": 9, "image_id": 1, "category_id": 1, "bbox": [1, 2, 3, 4]}), {}, "annotations[6] (id 9): no \"segmentation\" (a box-only annotation?)"),
        (lambda d: d["annotations"].append({"id": 9, "image_id": 77, "category_id": 1}), {}, "annotations[6] names image_id 77, which is not in \"images\""),
        (lambda d: d["annotations"][0].update(segmentation=[[1, 2, 3, 4]]), {}, "annotations[0] (id 11): a polygon needs at least 3 (x, y) vertices"),
        (lambda d: d["annotations"][4]["segmentation"].update(size=[36, 50]), {}, "RLE size [36, 50] is not its image's [height, width] [36, 48]"),
        (lambda d: d["annotations"][4]["segmentation"].update(counts=[5, 5]), {}, "RLE runs cover 10 pixels, not the image's 1728"),
        (lambda d: d["annotations"][4]["segmentation"].update(counts="R=5P1 "), {}, "RLE counts string has the character ' '"),
        (lambda d: d["images"][1].update(width=40), {}, "mask is 40x36 but its image is 96x72"),
        (lambda d: d["images"].append({"id": 8, "file_name": "x/f0.png", "width": W, "height": H}), {}, "two images have the stem 'f0' (ids 1 and 8)"),
        (lambda d: d["images"][0].pop("height"), {}, "image 'images/f0.jpg' has no valid \"height\""),
        (lambda d: d.pop("annotations"), {}, "no \"annotations\" list; is it a COCO instance-segmentation file?"),
    ],
    ids=["category", "box-only", "unknown-image", "short-polygon", "rle-size", "rle-runs", "rle-string", "size", "duplicate-stem", "no-height", "not-coco"],
)
def test_coco_refusals(tmp_path, edit, options, expected):
    scene = make_scene(tmp_path / "scene")
    path = coco_with(tmp_path, edit or (lambda d: None))
    message = refusal(scene, "coco", path, **options)
    assert expected in message and str(path) in message and "; " in message
    assert not (scene / "instances").exists()


def test_coco_not_json(tmp_path):
    scene = make_scene(tmp_path / "scene")
    path = tmp_path / "c.json"
    path.write_text("{images: [")
    assert "not valid JSON" in refusal(scene, "coco", path)
    assert "not found; give the coco masks' file" in refusal(scene, "coco", tmp_path / "missing.json")


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("0 0.5 0.5 0.2 0.2", "line 2: 4 coordinates is a detection box; export segmentation labels"),
        ("0 0.1 0.1 0.5 0.1 0.5", "line 2: a polygon needs an even number of coordinates, at least 6"),
        ("0 10 10 50 10 50 40", "line 2: coordinates outside [0, 1]; YOLO labels are normalised"),
        ("boll 0.1 0.1 0.5 0.1 0.5 0.5", "line 2: not \"class x1 y1 x2 y2 ...\" numbers"),
    ],
    ids=["box", "odd", "pixels", "not-numbers"],
)
def test_yolo_refusals(tmp_path, line, expected):
    scene = make_scene(tmp_path / "scene")
    source = tmp_path / "labels"
    source.mkdir()
    (source / "f0.txt").write_text("0 0.1 0.1 0.5 0.1 0.5 0.5\n")
    (source / "f1.txt").write_text(f"0 0.1 0.1 0.5 0.1 0.5 0.5\n{line}\n")
    message = refusal(scene, "yolo", source)
    assert message.startswith(str(source / "f1.txt")) and expected in message
    assert not (scene / "instances").exists()


def test_yolo_unknown_class_name(tmp_path):
    scene = make_scene(tmp_path / "scene")
    source = tmp_path / "labels"
    source.mkdir()
    (source / "f0.txt").write_text("0 0.1 0.1 0.5 0.1 0.5 0.5\n")
    assert "no class named 'boll'; give class ids, or add a data.yaml" in refusal(scene, "yolo", source, classes=("boll",))
    (source / "data.yaml").write_text("names: {0: apple}\n")
    assert "no class named 'boll'; choose from: apple (0)" in refusal(scene, "yolo", source, classes=("boll",))
    message = refusal(scene, "yolo", source, classes=("3",))
    assert "every matched view has no instance" in message and "--keep-empty" in message


def test_sam_refusals(tmp_path):
    scene = make_scene(tmp_path / "scene")
    source = tmp_path / "sam"
    source.mkdir()
    Image.fromarray(np.zeros((H, W), np.uint8)).save(source / "f0_0.png")
    assert "no per-image sub-folders; put each image's masks in" in refusal(scene, "sam", source)
    (source / "f0").mkdir()
    Image.fromarray(np.full((H, W), 255, np.uint8)).save(source / "f0" / "0.png")
    Image.fromarray(np.full((H // 2, W // 2), 255, np.uint8)).save(source / "f0" / "1.png")
    message = refusal(scene, "sam", source)
    assert message.startswith(str(source / "f0")) and "masks differ in size (48x36, 96x72); export them at one size" in message


def test_label_jpeg_refused(tmp_path):
    scene = make_scene(tmp_path / "scene")
    source = tmp_path / "labels"
    source.mkdir()
    Image.fromarray(np.zeros((H, W), np.uint8)).save(source / "f0.jpg")
    assert "label image is JPEG, lossy; export labels as PNG" in refusal(scene, "labels", source)


def test_bad_option_values():
    with pytest.raises(ValueError, match="background must be three values in 0..255"):
        MaskImportConfig(background=(0, 0, 300))
    with pytest.raises(ValueError, match="rim_radius must be >= 1"):
        MaskImportConfig(rim_radius=0)


# ---------------------------------------------------------------- atomicity, dry run


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_failed_import_leaves_scene_as_it_was(tmp_path):
    scene = make_scene(tmp_path / "scene")
    run_import(scene, "colour", colour_source(tmp_path))
    before = snapshot(scene)
    source = tmp_path / "semantics"
    source.mkdir()
    for name in ("f0", "f1", "f2"):
        Image.fromarray(np.full((H, W), 255, np.uint8)).save(source / f"{name}.png")
    Image.fromarray(np.full((H + 3, W), 255, np.uint8)).save(source / "f3.png")  # the last view fails
    assert "mask is 96x75" in refusal(scene, "fruitnerf", source, overwrite=True)
    assert snapshot(scene) == before
    assert sorted(p.name for p in scene.iterdir()) == ["images", "instances", "transforms.json"]


def test_interrupted_swap_restores_the_old_masks(tmp_path, monkeypatch):
    scene = make_scene(tmp_path / "scene")
    run_import(scene, "colour", colour_source(tmp_path))
    before = snapshot(scene)
    real_replace = os.replace
    calls = []

    def failing_replace(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:  # moving the new folder into place
            raise OSError("disk full")
        return real_replace(src, dst)

    monkeypatch.setattr("cropnerf_ns.masks.importer.os.replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        run_import(scene, "colour", colour_source(tmp_path, names=("f2",)), overwrite=True)
    monkeypatch.undo()
    assert snapshot(scene) == before
    assert sorted(p.name for p in scene.iterdir()) == ["images", "instances", "transforms.json"]


def test_dry_run_writes_nothing(tmp_path):
    scene = make_scene(tmp_path / "scene")
    report = run_import(scene, "colour", colour_source(tmp_path), dry_run=True)
    assert report.instances == {"f0": 6, "f1": 6}
    assert sorted(p.name for p in scene.iterdir()) == ["images", "transforms.json"]


# ---------------------------------------------------------------- the command


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cropnerf_ns.cli.import_masks", *args], capture_output=True, text=True, timeout=120
    )


def test_command_reports_and_refuses(tmp_path):
    scene = make_scene(tmp_path / "scene")
    source = colour_source(tmp_path, names=("f0", "f1", "extra"))
    ok = run_cli(str(scene), "--from", "colour", str(source))
    assert ok.returncode == 0, ok.stderr
    out = " ".join(ok.stdout.split())
    assert "wrote 2 masks" in out and "instances per view min 6, median 6, max 6" in out
    assert "unmatched: 1 masks name no image of the scene (extra)" in out
    assert "2 views have no mask (f2, f3)" in out
    assert "largest azimuth gap" in out
    bad = run_cli(str(scene), "--from", "colour", str(source))
    assert bad.returncode == 1 and "Traceback" not in bad.stderr + bad.stdout
    (line,) = [l for l in bad.stdout.splitlines() if l.strip()]
    assert line.startswith("error: ") and "pass --overwrite" in " ".join(bad.stdout.split())
    wrong = run_cli(str(scene), "--from", "colour", str(source), "--overwrite", "--background", "0", "0", "999")
    assert wrong.returncode == 2 and "background must be three values" in wrong.stderr and "Traceback" not in wrong.stderr
