"""Do a scene's clouds lie in its transforms.json frame, line up with its masks, and hold each other?
(numpy and scipy only, no nerfstudio import)

A cloud in the wrong frame (typically nerfstudio's normalised frame, scaled
and shifted by ``dataparser_transforms.json``, mistaken for the
transforms.json frame) still projects into some views, so counting it gives a
quiet ``Count: 0``. :func:`frame_problem` looks at a seeded sample of the
points in evenly spread masked views: the share that any view sees, and of the
(point, view) pairs that fall in an image, the share that lands on a crop
mask. A crop cloud in its scene's frame scores far above the limits on both
(hidden points land on leaves, so the mask share of a good cloud is well
below 1, but random placement hits crop pixels only as often as their share
of the image). :func:`crop_alignment` measures how far the crop cloud sits off the masks (clouds from another
reconstruction than the poses are a few centimetres off), :func:`environment_problem` that the environment cloud
holds the crop cloud, and :func:`empty_crop_problem` that an empty crop cloud is not counted as no crops.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

from cropnerf_ns.counting.raster import in_image, project
from cropnerf_ns.data.scene import Scene

MIN_SEEN = 0.5
"""Share of the crop points some view must see."""
MIN_ON_MASK = 0.15
"""Share of the in-image (point, view) pairs that must fall on a crop mask."""
SAMPLE_POINTS = 4000
SAMPLE_VIEWS = 24


def frame_shares(scene: Scene, points: np.ndarray, seed: int = 0) -> tuple[float, float]:
    """``(seen, on_mask)``: share of ``points`` some masked view sees, and share of in-image pairs on a mask."""
    views = scene.masked_views
    if len(points) == 0 or not views:
        return 1.0, 1.0
    rng = np.random.default_rng(seed)
    sample = points[rng.choice(len(points), min(len(points), SAMPLE_POINTS), replace=False)]
    chosen = [views[i] for i in np.unique(np.linspace(0, len(views) - 1, min(len(views), SAMPLE_VIEWS)).round().astype(int))]
    seen = np.zeros(len(sample), dtype=bool)
    pairs = on_mask = 0
    for view in chosen:
        cam = view.camera
        uv, depth = cam.project(sample)
        with np.errstate(invalid="ignore"):
            inside = in_image(cam, uv, depth)
        seen |= inside
        if not inside.any():
            continue
        mask = view.load_mask()
        cols, rows = uv[inside, 0].astype(int), uv[inside, 1].astype(int)
        pairs += int(inside.sum())
        on_mask += int(np.count_nonzero(mask[rows, cols] > 0))
    return float(seen.mean()), (on_mask / pairs if pairs else 0.0)


def frame_problem(scene: Scene, points: np.ndarray, what: str = "crop cloud", masks: bool = True) -> Optional[str]:
    """Why ``points`` seem not to be in the transforms.json frame of ``scene`` (one line), or None.

    ``masks=False`` checks only that the views see the points (for clouds whose frame is known and whose
    crop share is the model's to get right).
    """
    seen, on_mask = frame_shares(scene, points)
    if seen >= MIN_SEEN and (on_mask >= MIN_ON_MASK or not masks):
        return None
    return (
        f"the {what} falls outside every view's crops of {scene.root} ({1 - seen:.0%} of its points are outside"
        f" every view, and only {on_mask:.0%} of the rest land on a crop mask); it is probably in nerfstudio's normalised frame"
        " (scaled and shifted by dataparser_transforms.json) instead of the transforms.json frame, or from another"
        " reconstruction than the poses: transform it to the transforms.json frame, or count the trained model with"
        " ns-cropcount --load-config"
    )



MIN_HELD = 0.5
"""Share of the crop points that must lie on the environment cloud (which holds the crop)."""
HELD_SPACINGS = 3.0
"""A crop point lies on the environment cloud within this many of its typical point spacings."""
ALIGN_SEARCH = 3.0
"""The offset search spans this many crop diameters each way along each axis."""
ALIGN_STEP = 0.5
"""Step of the search's first grid, in crop diameters (a crop still overlaps its masks half a diameter off)."""
ALIGN_FINEST = 0.025
"""The search refines the best offset down to this step, in crop diameters."""
ALIGN_POINTS = 2000
ALIGN_VIEWS = 16
ALIGN_GROUPS = 4
"""The offset's standard error comes from this many interleaved groups of the searched views, each searched alone."""
ALIGN_WARN = 0.1
"""An offset of at least this many crop diameters is warned of (a crop's masks and points still overlap)..."""
ALIGN_SIGNIFICANCE = 3.0
"""... when it is also this many standard errors long: an offset the masks' own scatter explains is not."""


@dataclass(frozen=True)
class Alignment:
    """How a crop cloud lines up with its scene's masks."""

    offset: np.ndarray
    """(3,) the shift of the cloud (transforms.json frame, scene units) that puts most of it on crop masks."""
    share: float
    """Share of the in-image (point, view) pairs on a crop mask, the cloud as given."""
    best_share: float
    """The same share with the cloud shifted by ``offset``."""
    standard_error: np.ndarray
    """(3,) standard error of ``offset``, from the spread of the offsets of groups of views searched alone."""


def crop_alignment(scene: Scene, points: np.ndarray, diameter: float, seed: int = 0) -> Alignment:
    """Search the shift of ``points`` (a crop cloud, (N, 3), transforms.json frame) that lands the most of its
    projections on the masks of ``scene``'s masked views: a grid of :data:`ALIGN_STEP` crop diameters
    (``diameter``, scene units) within :data:`ALIGN_SEARCH` of no shift, then a local search down to
    :data:`ALIGN_FINEST`. Seeded: the same input gives the same offset."""
    views = scene.masked_views
    if len(points) == 0 or not views or not diameter > 0:
        return Alignment(np.zeros(3), 1.0, 1.0, np.zeros(3))
    rng = np.random.default_rng(seed)
    sample = points[rng.choice(len(points), min(len(points), ALIGN_POINTS), replace=False)].astype(np.float32)
    picked = np.unique(np.linspace(0, len(views) - 1, min(len(views), ALIGN_VIEWS)).round().astype(int))
    looks = [(views[i].camera, views[i].load_mask() > 0) for i in picked]
    ticks = np.arange(-ALIGN_SEARCH, ALIGN_SEARCH + 1e-9, ALIGN_STEP) * diameter
    grid = np.stack(np.meshgrid(ticks, ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 3)
    coarse = _mask_shares(looks, sample[: max(1, len(sample) // 4)], np.zeros(3), grid, diameter)
    best = grid[int(np.argmax(coarse))]
    best_share = float(_mask_shares(looks, sample, best, np.zeros((1, 3)), diameter)[0])
    best, best_share = _local_search(looks, sample, best, best_share, diameter)
    groups = [looks[k::ALIGN_GROUPS] for k in range(ALIGN_GROUPS)] if len(looks) >= 2 * ALIGN_GROUPS else []
    offsets = [_local_search(group, sample, best, -1.0, diameter)[0] for group in groups]
    error = np.std(offsets, axis=0, ddof=1) / np.sqrt(len(offsets)) if offsets else np.full(3, np.inf)
    as_given = float(_mask_shares(looks, sample, np.zeros(3), np.zeros((1, 3)), diameter)[0])
    return Alignment(best, as_given, max(best_share, as_given), error)


def alignment_problem(alignment: Alignment, diameter: float, what: str = "crop cloud") -> Optional[str]:
    """A warning (one line) when ``alignment`` says the cloud is off its masks by at least :data:`ALIGN_WARN`
    crop diameters (``diameter``, scene units) and :data:`ALIGN_SIGNIFICANCE` standard errors, else None."""
    length, error = float(np.linalg.norm(alignment.offset)), float(np.linalg.norm(alignment.standard_error))
    if not diameter > 0 or length < ALIGN_WARN * diameter or length < ALIGN_SIGNIFICANCE * error:
        return None
    dx, dy, dz = alignment.offset
    return (
        f"the {what} lines up best with the masks when shifted by ({dx:+.3g}, {dy:+.3g}, {dz:+.3g}) scene units,"
        f" {length / diameter:.2f} crop diameters ({alignment.share:.0%} of its points on masks as given,"
        f" {alignment.best_share:.0%} shifted): clouds from another reconstruction than the cameras' poses are"
        " misaligned like this and count wrong; align them to the poses of transforms.json and count again"
        " (masks that miss crops on one side can also pull the best shift)"
    )


def _local_search(
    looks: list, points: np.ndarray, start: np.ndarray, start_share: float, diameter: float
) -> tuple[np.ndarray, float]:
    """The offset near ``start`` with the highest mask share: steps of half :data:`ALIGN_STEP` down to
    :data:`ALIGN_FINEST` crop diameters, moving to the best of the 26 neighbours while it improves."""
    steps = np.stack(np.meshgrid(*[np.array([-1.0, 0.0, 1.0])] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    best, best_share = start, start_share
    step = ALIGN_STEP / 2
    while step >= ALIGN_FINEST:
        shares = _mask_shares(looks, points, best, steps * step * diameter, diameter)
        if shares.max() > best_share:
            best, best_share = best + steps[int(np.argmax(shares))] * step * diameter, float(shares.max())
        else:
            step /= 2
    return best, best_share


def _mask_shares(
    looks: list, points: np.ndarray, centre: np.ndarray, offsets: np.ndarray, diameter: float
) -> np.ndarray:
    """(G,) share of the in-image (point, view) pairs on a crop mask for ``points + centre + offset``, each of
    ``offsets`` (G, 3) taken to first order from the projections at ``centre`` (differences of a hundredth of a
    diameter); ``looks``: (camera, bool mask) per view."""
    hits, pairs = np.zeros(len(offsets)), np.zeros(len(offsets))
    at = (points + centre).astype(np.float32)
    eps = np.float32(diameter / 100)
    for cam, mask in looks:
        uv, depth = project(cam, at)
        ok = depth > 0
        uv = uv[ok]
        jac = np.stack([(project(cam, at[ok] + eps * axis)[0] - uv) / eps for axis in np.eye(3, dtype=np.float32)], -1)
        moved = uv[None] + np.einsum("nij,gj->gni", jac, offsets.astype(np.float32))
        inside = (moved[..., 0] >= 0) & (moved[..., 0] < cam.width) & (moved[..., 1] >= 0) & (moved[..., 1] < cam.height)
        cols = np.clip(moved[..., 0], 0, cam.width - 1).astype(np.int64)
        rows = np.clip(moved[..., 1], 0, cam.height - 1).astype(np.int64)
        hits += (mask[rows, cols] & inside).sum(axis=1)
        pairs += inside.sum(axis=1)
    return hits / np.maximum(pairs, 1)


def environment_problem(crop: np.ndarray, env: np.ndarray) -> Optional[str]:
    """Why the environment cloud ``env`` cannot serve the crop cloud ``crop`` (both (N, 3), one frame), or None:
    it is empty, or fewer than :data:`MIN_HELD` of a seeded sample of the crop points lie on it (within
    :data:`HELD_SPACINGS` of its typical point spacing)."""
    fix = "give the whole scene's points (crop included) from the same reconstruction as the crop cloud"
    if len(env) == 0:
        return f"the environment cloud is empty; {fix}"
    if len(crop) == 0:
        return None
    rng = np.random.default_rng(0)
    tree = cKDTree(env)
    probe = env[rng.choice(len(env), min(len(env), SAMPLE_POINTS), replace=False)]
    spacing = float(np.median(tree.query(probe, k=2)[0][:, 1])) if len(env) > 1 else 0.0
    sample = crop[rng.choice(len(crop), min(len(crop), SAMPLE_POINTS), replace=False)]
    held = float(np.mean(tree.query(sample, k=1)[0] <= HELD_SPACINGS * spacing + 1e-12))
    if held >= MIN_HELD:
        return None
    return f"only {held:.0%} of the crop cloud's points lie on the environment cloud (which must hold them); {fix}"


def empty_crop_problem(scene: Scene, crop: np.ndarray) -> Optional[str]:
    """Why an empty crop cloud is not a count of no crops (the masks of some views show crops), or None."""
    if len(crop):
        return None
    showing = sum(1 for view in scene.masked_views if np.any(view.load_mask() > 0))
    if not showing:
        return None
    return (
        f"the crop cloud is empty while the masks of {showing} of {len(scene.masked_views)} views show crops;"
        " export the crop points of the same reconstruction (or count the trained model with --load-config)"
    )
