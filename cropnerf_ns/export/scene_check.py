"""Does a crop cloud lie in its scene's transforms.json frame? (numpy only, no nerfstudio import)

A cloud in the wrong frame (typically nerfstudio's normalised frame, scaled
and shifted by ``dataparser_transforms.json``, mistaken for the
transforms.json frame) still projects into some views, so counting it gives a
quiet ``Count: 0``. :func:`frame_problem` looks at a seeded sample of the
points in evenly spread masked views: the share that any view sees, and of the
(point, view) pairs that fall in an image, the share that lands on a crop
mask. A crop cloud in its scene's frame scores far above the limits on both
(hidden points land on leaves, so the mask share of a good cloud is well
below 1, but random placement hits crop pixels only as often as their share
of the image).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from cropnerf_ns.counting.raster import in_image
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
        " (scaled and shifted by dataparser_transforms.json) instead of the transforms.json frame:"
        " transform it back, or count the trained model with ns-cropcount --load-config"
    )

