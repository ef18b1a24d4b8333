"""The ground truth of a generated scene (``ground_truth.json``), in the transforms.json frame, metres."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

GROUND_TRUTH_FILE = "ground_truth.json"


@dataclass(frozen=True)
class CropInstance:
    """One counted crop: global id (its label in the exact masks), centre (m), diameter (m), cluster, visibility.

    ``center`` is the centroid of the crop's volume and ``diameter`` its
    equivalent-sphere diameter (the diameter of the sphere of equal volume).
    Crops with the same ``cluster`` were placed touching or nearly touching.
    """

    id: int
    center: tuple[float, float, float]
    diameter: float
    cluster: int
    views: int = 0
    """Views whose exact mask shows at least ``min_visible_pixels`` of the crop."""
    max_pixels: int = 0
    """The crop's largest pixel count in one exact mask."""


@dataclass(frozen=True)
class GroundTruth:
    """The true count and the crops it counts; ``config`` is the generator's configuration as written."""

    count: int
    instances: tuple[CropInstance, ...]
    config: dict
    placed: int = 0
    """Crops placed on the plant; those no view shows with ``min_visible_pixels`` were removed (not counted)."""

    @property
    def centers(self) -> np.ndarray:
        """(count, 3) instance centres, metres."""
        return np.array([i.center for i in self.instances], dtype=np.float64).reshape(-1, 3)

    @property
    def diameters(self) -> np.ndarray:
        """(count,) equivalent-sphere diameters, metres."""
        return np.array([i.diameter for i in self.instances], dtype=np.float64)


def read_ground_truth(scene_dir: str | Path) -> GroundTruth:
    """Read ``ground_truth.json`` of a generated scene folder; ValueError naming the file if unusable."""
    path = Path(scene_dir) / GROUND_TRUTH_FILE
    if not path.is_file():
        raise ValueError(f"{path}: not found; generate the scene with cropnerf-synth (real captures have none)")
    try:
        data = json.loads(path.read_text())
        instances = tuple(
            CropInstance(
                id=int(i["id"]),
                center=tuple(float(x) for x in i["center"]),
                diameter=float(i["diameter"]),
                cluster=int(i["cluster"]),
                views=int(i.get("views", 0)),
                max_pixels=int(i.get("max_pixels", 0)),
            )
            for i in data["instances"]
        )
        truth = GroundTruth(
            count=int(data["count"]),
            instances=instances,
            config=dict(data.get("config", {})),
            placed=int(data.get("placed", len(instances))),
        )
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: not a ground-truth file ({err.__class__.__name__}: {err})") from None
    if truth.count != len(truth.instances):
        raise ValueError(f"{path}: count {truth.count} but {len(truth.instances)} instances listed")
    return truth
