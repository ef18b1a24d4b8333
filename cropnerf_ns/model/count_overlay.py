"""The counted instances in nerfstudio's viewer: a count folder of ``ns-cropcount`` drawn over the scene.

:class:`CountOverlay`, driven by a ``ViewerControl`` of
:class:`~cropnerf_ns.model.model.CropNerfModel` (GARField's way), reads a count folder
(:func:`~cropnerf_ns.outputs.count_folder.read_count`; transforms.json frame) and
draws it into the viewer's scene: each point mapped to nerfstudio's normalised
frame with the dataparser's transform and scale, then times the viewer's
``VISER_NERFSTUDIO_SCALE_RATIO``, and each instance's id (those of
``instances.csv``) as a label at its centroid, followed by ``?`` for a doubtful
instance (confidence below :data:`~cropnerf_ns.outputs.count_folder.DOUBTFUL`). The
panel's status line (:class:`CountStatus`) gives the count, its interval and that legend; once the viewer has
installed it, the count is drawn for every browser that connects.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any, Callable, List, Optional

import numpy as np

from nerfstudio.viewer.viewer_elements import ViewerControl, ViewerText

from cropnerf_ns.outputs.count_folder import (
    DEFAULT_OUTPUT, DOUBTFUL, CountedInstances, CountError, interval_text, read_count,
)
from cropnerf_ns.data.frame import SceneFrame

POINT_SIZE = 0.1
"""Drawn point size, as a fraction of the median instance diameter (a crop reads as one blob at any scale)."""
NODE = "/cropcount"
"""Scene-tree node under which the instances are drawn (the viewer's scene tree can hide it)."""


class CountOverlay:
    """Draws a count's instances into the viewer that shows the model; inert until a viewer has set up ``control``."""

    def __init__(self, control: ViewerControl) -> None:
        self.control = control
        """The model's ``ViewerControl``; the viewer that loads the model sets it up."""
        self.shown: Optional[CountedInstances] = None
        """The count drawn now, or None."""
        self._handles: List[Any] = []
        self._lock = threading.Lock()  # the viewer runs each control's callback in a thread of its own

    @property
    def ready(self) -> bool:
        """Whether a viewer has set up the control (before that there is nothing to draw into)."""
        return hasattr(self.control, "viser_server")

    @property
    def frame(self) -> SceneFrame:
        """transforms.json frame -> the model's normalised frame, from the viewer's dataparser outputs."""
        # nerfstudio hands a model neither its dataparser's transform nor its run folder; the Viewer that set up
        # the ViewerControl (its ``viewer``) holds both, as the pipeline's dataparser outputs and its log file.
        outputs = self.control.viewer.pipeline.datamanager.train_dataparser_outputs
        transform = outputs.dataparser_transform.detach().cpu().numpy()
        return SceneFrame.from_dataparser(transform, float(outputs.dataparser_scale))

    @property
    def run_folder(self) -> Path:
        """The run folder the viewer was started for (where it writes its log)."""
        return Path(self.control.viewer.log_filename).parent

    @property
    def viewer_scale(self) -> float:
        """Viewer units per model unit (nerfstudio's ``VISER_NERFSTUDIO_SCALE_RATIO``)."""
        from nerfstudio.viewer.viewer import VISER_NERFSTUDIO_SCALE_RATIO  # loaded: a viewer set the control up

        return VISER_NERFSTUDIO_SCALE_RATIO

    def to_viewer(self, frame: SceneFrame, points: np.ndarray) -> np.ndarray:
        """(N, 3) transforms.json points in the viewer's scene coordinates."""
        return frame.to_model(points) * self.viewer_scale

    def show(self, folder: Optional[Path] = None) -> str:
        """Draw the count in ``folder`` (default ``<run folder>/cropcount``), replacing what was drawn; returns a
        one-line status for the panel (:func:`count_status`, or the ``error:`` that says what to do). Only once a
        viewer has set the overlay up."""
        assert self.ready, "no viewer has set up this overlay"
        folder = self.run_folder / DEFAULT_OUTPUT if folder is None else folder
        try:
            counted = read_count(folder)
        except CountError as err:
            self.hide()
            return f"error: {err}"
        frame, scene = self.frame, self.control.viser_server.scene
        diameter = float(np.median(counted.diameters)) if len(counted.diameters) else 0.0
        with self._lock:
            self._remove()
            if len(counted.points):
                self._handles.append(
                    scene.add_point_cloud(
                        f"{NODE}/instances", points=self.to_viewer(frame, counted.points).astype(np.float32),
                        colors=counted.colours, point_size=POINT_SIZE * diameter * frame.scale * self.viewer_scale,
                        point_shape="circle",
                    )
                )
            marks = ["?" if c < DOUBTFUL else "" for c in counted.confidences]
            for instance_id, mark, position in zip(counted.ids, marks, self.to_viewer(frame, counted.centroids)):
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


class CountStatus(ViewerText):
    """The panel's count line (read-only); once the viewer installs it, ``on_connect`` runs for every browser that
    connects (the model draws the count then, so a browser opened after a new count shows that one)."""

    def __init__(self, name: str, on_connect: Callable[[], None]) -> None:
        super().__init__(name, "", disabled=True)
        self.on_connect = on_connect

    def install(self, viser_server: Any) -> None:
        super().install(viser_server)
        viser_server.on_client_connect(self.client_connected)

    def client_connected(self, _client: Any) -> None:
        """viser's connect callback: runs ``on_connect`` in a thread of its own (viser holds its client lock here),
        as the viewer runs every control's callback."""
        threading.Thread(target=self.on_connect, daemon=True).start()


def count_status(counted: CountedInstances) -> str:
    """``Count: N, 90 % interval lo-hi; k doubtful, ids marked ? (folder)``: the panel's line and legend."""
    interval = "" if counted.interval is None else f", {interval_text(counted.interval, counted.interval_level)}"
    doubtful = int(np.sum(counted.confidences < DOUBTFUL))
    return (
        f"Count: {counted.count}{interval}; {doubtful} doubtful (confidence below {DOUBTFUL}), ids marked ?"
        f" ({counted.folder})"
    )
