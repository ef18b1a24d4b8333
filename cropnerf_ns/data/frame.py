"""The similarity between a scene's ``transforms.json`` frame and the frame a nerfstudio model works in.

nerfstudio's dataparser orients, centres and scales the poses of
``transforms.json`` (and folds in ``applied_transform`` / ``applied_scale``
when a file has them), so a trained model lives in a normalised frame:
``x_model = scale * R @ x_data + t``. :func:`fit_scene_frame` recovers that
similarity from the two sets of poses of the same views, which is exact
whatever the dataparser did, and :class:`SceneFrame` maps points both ways.
Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FIT_TOLERANCE = 1e-4
"""Largest camera-centre residual of the fit, as a fraction of the spread of the centres."""


class FrameError(ValueError):
    """Two pose sets are not related by one similarity (the scene changed since training)."""


@dataclass(frozen=True)
class SceneFrame:
    """``x_model = scale * rotation @ x_data + translation`` (model = nerfstudio's normalised frame)."""

    rotation: np.ndarray
    """(3, 3) rotation from the transforms.json frame to the model frame."""
    translation: np.ndarray
    """(3,) translation, model units."""
    scale: float
    """Model units per scene unit (nerfstudio's ``dataparser_scale`` for the usual dataparser)."""

    def to_model(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points of the transforms.json frame in the model frame."""
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def to_data(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points of the model frame in the transforms.json frame (scene units)."""
        return ((np.asarray(points, dtype=np.float64) - self.translation) / self.scale) @ self.rotation

    @classmethod
    def from_dataparser(cls, transform: np.ndarray, scale: float) -> "SceneFrame":
        """The frame of nerfstudio's ``dataparser_transform`` (3, 4) and ``dataparser_scale``, as its
        dataparser applies them to poses: ``x_model = scale * (transform[:, :3] @ x_data + transform[:, 3])``."""
        matrix = np.asarray(transform, dtype=np.float64)[:3, :4]
        return cls(rotation=matrix[:, :3], translation=float(scale) * matrix[:, 3], scale=float(scale))


def fit_scene_frame(data_poses: np.ndarray, model_poses: np.ndarray) -> SceneFrame:
    """The similarity taking camera-to-world ``data_poses`` (N, 3|4, 4) onto ``model_poses`` of the same views.

    The rotation comes from the camera orientations (projected onto SO(3)), the
    scale and translation from the camera centres by least squares. Raises
    :class:`FrameError` if the poses do not agree up to one similarity.
    """
    data = np.asarray(data_poses, dtype=np.float64)[:, :3, :4]
    model = np.asarray(model_poses, dtype=np.float64)[:, :3, :4]
    if data.shape != model.shape or len(data) == 0:
        raise FrameError(f"need the same views in both pose sets, got {len(data)} and {len(model)}")
    u, _, vt = np.linalg.svd(np.einsum("nij,nkj->ik", model[:, :, :3], data[:, :, :3]))
    rotation = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    centres_d, centres_m = data[:, :, 3], model[:, :, 3]
    mean_d, mean_m = centres_d.mean(axis=0), centres_m.mean(axis=0)
    spread = np.sum((centres_d - mean_d) ** 2)
    if len(data) > 1 and spread > 0:
        scale = float(np.sum((centres_m - mean_m) * ((centres_d - mean_d) @ rotation.T)) / spread)
    else:
        scale = 1.0
    if not scale > 0:
        raise FrameError("the model's cameras are mirrored or collapsed relative to transforms.json")
    frame = SceneFrame(rotation=rotation, translation=mean_m - scale * rotation @ mean_d, scale=scale)
    residual = np.abs(frame.to_model(centres_d) - centres_m).max()
    turn = np.abs(np.einsum("ij,njk->nik", rotation, data[:, :, :3]) - model[:, :, :3]).max()
    size = max(np.sqrt(spread / len(data)) * scale, 1e-9)
    if residual > FIT_TOLERANCE * size or turn > 1e-3:
        raise FrameError(
            f"the cameras differ from the model's by {residual / size:.2g} of their spread"
            f" (and {np.degrees(turn):.2g} deg of rotation); they are not one similarity apart"
        )
    return frame
