"""The counted instances in nerfstudio's viewer: a count folder of ``ns-cropcount`` drawn over the scene.

:class:`CountOverlay`, a ``ViewerControl`` on
:class:`~cropnerf_ns.model.model.CropNerfModel`, reads a count folder
(:func:`~cropnerf_ns.outputs.count_folder.read_count`; transforms.json frame) and
draws it into the viewer's scene: each point mapped to nerfstudio's normalised
frame with the dataparser's transform and scale, then times the viewer's
``VISER_NERFSTUDIO_SCALE_RATIO``, and each instance's id (those of
``instances.csv``) as a label at its centroid, followed by ``?`` for a doubtful
instance (confidence below :data:`~cropnerf_ns.outputs.count_folder.DOUBTFUL`). The
panel's status line gives the count, its interval and that legend.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any, Callable, List, Optional

import numpy as np

from nerfstudio.viewer.viewer_elements import ViewerControl

from cropnerf_ns.outputs.count_folder import (
    DEFAULT_OUTPUT, DOUBTFUL, CountedInstances, CountError, interval_text, read_count,
)
from cropnerf_ns.data.frame import SceneFrame

POINT_SIZE = 0.1
"""Drawn point size, as a fraction of the median instance diameter (a crop reads as one blob at any scale)."""
NODE = "/cropcount"
"""Scene-tree node under which the instances are drawn (the viewer's scene tree can hide it)."""


class CountOverlay(ViewerControl):
    """Draws a count's instances into the viewer that loads the model; inert until a viewer sets it up."""

    def __init__(self, on_setup: Callable[[], None] = lambda: None) -> None:
        self.on_setup = on_setup
        """Called once the viewer has set the overlay up (the model draws the run's count then)."""
        self.frame: Optional[SceneFrame] = None
        """transforms.json frame -> the model's normalised frame, from the viewer's dataparser outputs."""
        self.run_folder: Optional[Path] = None
        """The run folder the viewer was started for (where it writes its log)."""
        self.viewer_scale = 1.0
        """Viewer units per model unit (nerfstudio's ``VISER_NERFSTUDIO_SCALE_RATIO``)."""
        self.shown: Optional[CountedInstances] = None
        """The count drawn now, or None."""
        self._handles: List[Any] = []
        self._lock = threading.Lock()  # the viewer runs each control's callback in a thread of its own

    def _setup(self, viewer: Any) -> None:
        from nerfstudio.viewer.viewer import VISER_NERFSTUDIO_SCALE_RATIO  # loaded: its viewer calls this

        super()._setup(viewer)
        self.viewer_scale = VISER_NERFSTUDIO_SCALE_RATIO
        outputs = viewer.pipeline.datamanager.train_dataparser_outputs
        transform = outputs.dataparser_transform.detach().cpu().numpy()
        self.frame = SceneFrame.from_dataparser(transform, float(outputs.dataparser_scale))
        self.run_folder = Path(viewer.log_filename).parent
        self.on_setup()

    def to_viewer(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) transforms.json points in the viewer's scene coordinates."""
        return self.frame.to_model(points) * self.viewer_scale

    def show(self, folder: Optional[Path] = None) -> str:
        """Draw the count in ``folder`` (default ``<run folder>/cropcount``), replacing what was drawn; returns a
        one-line status for the panel (:func:`count_status`, or the ``error:`` that says what to do). Only once a
        viewer has set the overlay up."""
        assert self.frame is not None and self.run_folder is not None, "no viewer has set up this overlay"
        folder = self.run_folder / DEFAULT_OUTPUT if folder is None else folder
        try:
            counted = read_count(folder)
        except CountError as err:
            self.hide()
            return f"error: {err}"
        scene = self.viser_server.scene
        diameter = float(np.median(counted.diameters)) if len(counted.diameters) else 0.0
        with self._lock:
            self._remove()
            if len(counted.points):
                self._handles.append(
                    scene.add_point_cloud(
                        f"{NODE}/instances", points=self.to_viewer(counted.points).astype(np.float32),
                        colors=counted.colours, point_size=POINT_SIZE * diameter * self.frame.scale * self.viewer_scale,
                        point_shape="circle",
                    )
                )
            marks = ["?" if c < DOUBTFUL else "" for c in counted.confidences]
            for instance_id, mark, position in zip(counted.ids, marks, self.to_viewer(counted.centroids)):
                self._handles.append(
                    scene.add_label(f"{NODE}/ids/{instance_id}", f"{instance_id}{mark}", position=position)
                )
            self.shown = counted
        return count_status(counted)

    def hide(self) -> None:
        """Remove the drawn count, if any."""
        with self._lock:
            self._remove()

    def _remove(self) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles, self.shown = [], None


def count_status(counted: CountedInstances) -> str:
    """``Count: N, 90 % interval lo-hi; k doubtful, ids marked ? (folder)``: the panel's line and legend."""
    interval = "" if counted.interval is None else f", {interval_text(counted.interval, counted.interval_level)}"
    doubtful = int(np.sum(counted.confidences < DOUBTFUL))
    return (
        f"Count: {counted.count}{interval}; {doubtful} doubtful (confidence below {DOUBTFUL}), ids marked ?"
        f" ({counted.folder})"
    )
