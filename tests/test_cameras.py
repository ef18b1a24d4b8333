"""Camera model (projection, rays, distortion) and the normalised frame, against nerfstudio."""

from __future__ import annotations

import numpy as np
import pytest

from cropnerf_ns.data.cameras import Camera, distort, look_at, undistort
from cropnerf_ns.data.normalisation import normalisation_scale, normalisation_transform


def test_opengl_axes_and_pixel_centres():
    cam = Camera(fx=100, fy=100, cx=50, cy=40, width=100, height=80, camera_to_world=np.eye(4))
    uv, depth = cam.project(np.array([[0, 0, -2.0], [0.2, 0, -2.0], [0, 0.2, -2.0], [0, 0, 1.0]]))
    np.testing.assert_allclose(uv[0], [50, 40])
    assert uv[1, 0] > 50 and uv[2, 1] < 40  # +x right, +y up (rows grow downwards)
    np.testing.assert_allclose(depth[:3], 2.0)
    assert depth[3] < 0 and np.isnan(uv[3]).all()
    origins, dirs = cam.pixel_rays()
    assert dirs.shape == (8000, 3)
    # pixel (0, 0) is sampled at its centre (0.5, 0.5), as nerfstudio does
    np.testing.assert_allclose(cam.project(origins[:1] + dirs[:1])[0], [[0.5, 0.5]])


@pytest.mark.parametrize("coeffs", [np.zeros(6), np.array([-0.12, 0.03, 0.0, 0.0, 0.001, -0.0008])])
def test_rays_and_projection_round_trip(coeffs):
    c2w = look_at([1.0, -0.5, 0.7], [0, 0, 0.2])
    cam = Camera(fx=300, fy=310, cx=161, cy=119, width=320, height=240, camera_to_world=c2w, distortion=coeffs)
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [320, 240], size=(500, 2))
    origins, dirs = cam.pixel_rays(uv)
    points = origins + dirs * rng.uniform(0.3, 3.0, size=(500, 1))
    back, depth = cam.project(points)
    np.testing.assert_allclose(back, uv, atol=1e-6)
    assert (depth > 0).all()


def test_undistort_inverts_distort():
    coeffs = np.array([0.05, -0.02, 0.004, 0.0, 0.0005, 0.0003])
    x, y = np.meshgrid(np.linspace(-0.6, 0.6, 9), np.linspace(-0.45, 0.45, 7))
    xu, yu = undistort(*distort(x, y, coeffs), coeffs)
    np.testing.assert_allclose(np.stack([xu, yu]), np.stack([x, y]), atol=1e-9)


def test_scaled_camera_projects_to_scaled_pixels():
    cam = Camera(fx=200, fy=200, cx=160, cy=120, width=320, height=240, camera_to_world=look_at([1, 1, 1], [0, 0, 0]))
    half = cam.scaled(0.5)
    assert (half.width, half.height) == (160, 120)
    point = np.array([[0.05, -0.02, 0.1]])
    np.testing.assert_allclose(half.project(point)[0], cam.project(point)[0] * 0.5)


def test_invalid_pose_rejected():
    with pytest.raises(ValueError, match="finite 3x4 or 4x4"):
        Camera(fx=1, fy=1, cx=0, cy=0, width=1, height=1, camera_to_world=np.full((4, 4), np.nan))


@pytest.mark.parametrize("method", ["up", "pca", "vertical", "none"])
def test_normalisation_matches_nerfstudio(method):
    torch = pytest.importorskip("torch")
    camera_utils = pytest.importorskip("nerfstudio.cameras.camera_utils")
    rng = np.random.default_rng(1)
    eyes = rng.normal(size=(40, 3)) * [1.5, 1.0, 0.3] + [3.0, -2.0, 1.0]
    poses = np.stack([look_at(e, [3.0, -2.0, 0.5], up=(0.1, 0.2, 1.0)) for e in eyes])
    oriented, transform = camera_utils.auto_orient_and_center_poses(
        torch.from_numpy(poses).float(), method=method, center_method="poses"
    )
    expected_scale = 1.0 / float(torch.max(torch.abs(oriented[:, :3, 3])))
    ours, scale = normalisation_transform(poses, orientation_method=method)
    np.testing.assert_allclose(ours, transform.numpy(), atol=1e-5)
    assert scale == pytest.approx(expected_scale, rel=1e-5)


def test_normalisation_scale_honours_metadata():
    poses = np.stack([look_at([2.0 * np.cos(a), 2.0 * np.sin(a), 1.0], [0, 0, 0]) for a in np.linspace(0, 6, 12)])
    base = normalisation_scale(poses)
    bigger = poses.copy()
    bigger[:, :3, 3] *= 3.0  # the same capture at three times the scale
    assert normalisation_scale(bigger) == pytest.approx(base / 3.0)
    assert normalisation_scale(poses, {"applied_scale": 2.0}) == pytest.approx(2 * base)
    assert normalisation_scale(poses, {"orientation_override": "none"}) == pytest.approx(
        normalisation_transform(poses, orientation_method="none")[1]
    )
