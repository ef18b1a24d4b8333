"""``instances.png``: the counted instances from three viewpoints, the doubtful ones numbered in red."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cropnerf_ns.counting import CountingResult
from cropnerf_ns.outputs.count_folder import DOUBTFUL, instance_colours, interval_text


def write_picture(path: Path, points: np.ndarray, labels: np.ndarray, result: CountingResult) -> None:
    """Write ``instances.png``: ``points`` (N, 3, transforms.json frame) coloured by instance (outliers left out)
    from three viewpoints; each doubtful instance (confidence below :data:`DOUBTFUL`) has its id written in red
    at its centroid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keep = labels >= 0
    pts, colours = points[keep], instance_colours(labels[keep])
    doubtful = [inst for inst in result.instances if inst.confidence < DOUBTFUL]
    fig = plt.figure(figsize=(13.5, 4.8), dpi=100)
    views = ((20, -60, "oblique", None), (0, 0, "side (along x)", "x"), (90, -90, "top (along z)", "z"))
    for k, (elev, azim, name, edge_on) in enumerate(views):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=colours, s=1.5, depthshade=False, linewidths=0)
        if len(pts):
            centre, half = (pts.max(0) + pts.min(0)) / 2, float(np.max(pts.max(0) - pts.min(0))) / 2 or 1.0
            ax.set(xlim=(centre[0] - half, centre[0] + half), ylim=(centre[1] - half, centre[1] + half),
                   zlim=(centre[2] - half, centre[2] + half))
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        for inst in doubtful:
            ax.text(*inst.centroid, str(inst.id), color="red", fontsize=8, fontweight="bold", zorder=10)
        ax.set_title(name, fontsize=10)
        for axis in "xyz":
            if axis == edge_on:
                getattr(ax, f"set_{axis}ticks")([])
            else:
                getattr(ax, f"set_{axis}label")(axis)
    marked = f"{len(doubtful)}, their ids in red" if doubtful else "none"
    fig.suptitle(
        f"Count: {result.count}, {interval_text(result.count_interval)} (transforms.json frame, one colour per"
        f" instance)\ndoubtful instances (confidence below {DOUBTFUL}): {marked}"
    )
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
