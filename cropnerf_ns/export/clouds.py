"""The environment and crop clouds of a trained CropNeRF model (method.md section 2), aimed at the plant.

``ns-export pointcloud`` samples random training rays over whole images; on a
cotton plant most of its points land on the ground and the background. Here
the rays are aimed at the plant instead, in three stages:

1. *Survey*: a sparse regular grid of pixels of every training view is
   rendered (nerfstudio's cameras and the model's median depth); surface points
   are rays with opacity above ``min_opacity``, crop points those whose crop
   probability (per unit of opacity) exceeds ``crop_threshold``.
2. *Plant box*: the cameras look at the plant, so it lies in the look-at
   region (the least-squares meeting point of the optical axes, or the
   median surveyed surface where the axes meet nowhere; half the median
   camera distance around it). The box is the robust extent
   (``box_quantile``, after dropping far strays) of the survey's crop points
   in that region, grown by ``box_margin`` of its largest side so that the
   leaves around the crops (the occluders counting needs) are inside, and
   clipped to the region. Where the crop field marks too few survey points
   (it learns from the masked views only), the survey points inside the
   masked views' crop masks take their place; without those it is the extent
   of the surfaces in the look-at region. An export that finds no surface in
   the box, or no crop point where the masks show crops, stops with
   :class:`ExportError` rather than count 0.
3. *Surfaces*: ``num_rays`` pixels drawn (seeded) among the pixels of all
   training views whose ray crosses the box and that lie within one survey
   step of a survey pixel that hit a surface in the box (so few rays pass
   through the gaps of the plant to the background), rendered with their near and
   far planes clipped to the box (nerfstudio's ``intersect_aabb``), so every
   sample of the proposal sampler falls on the plant. Their surface points are
   the environment cloud (crop included), each with its colour and crop
   probability; statistical outlier removal (open3d) drops floaters.

The crop cloud comes from one of three sources (``crop_source``):

- ``"masks"`` (default): the environment points that most of the masked views
  seeing them put inside a crop mask (:mod:`.mask_vote`); where fewer than
  ``vote_min_views`` masked views see a point, the crop field's probability,
  but only within ``vote_support`` point spacings of a voted crop point;
- ``"surface"``: the environment points whose crop probability exceeds
  ``crop_threshold``, i.e. crop-probability-filtered surface points;
- ``"volume"``: density-filtered semantic sampling (FruitNeRF): a jittered
  grid of ``volume_points`` positions in the crop box, kept where the cell's
  opacity ``1 - exp(-density * cell)`` exceeds ``min_opacity`` and the crop
  probability of the field exceeds ``crop_threshold``; these points are also
  added to the environment cloud.

Why ``"masks"``: the votes need the geometry only, so the crop cloud does not
inherit a crop head that has learnt less than the density. Volume sampling
has no scale-free density bar: the field's density peaks just in front of the
true surfaces, so its grid keeps mostly other surfaces. The sources compared:
``benchmarks/results/nerf_accuracy.md``.

All lengths are scale-free (the box from the data, the grid cell from the
point budget) and every output is in the transforms.json frame of the scene.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import open3d as o3d
import torch
from scipy import ndimage

from nerfstudio.cameras.rays import Frustums, RaySamples
from nerfstudio.field_components.field_heads import FieldHeadNames
from nerfstudio.utils.math import intersect_aabb

from cropnerf_ns.data.cameras import look_at_point
from cropnerf_ns.export.config import ExportConfig
from cropnerf_ns.export.loading import ExportError, TrainedModel
from cropnerf_ns.export.mask_vote import mask_votes, voted_crop_probability
from cropnerf_ns.model.field import CROP_LOGIT

Progress = Callable[[str, int, int], None]
"""Called as ``progress(stage, done, total)``."""
MIN_BOX_POINTS = 20
"""Survey crop points needed to derive the plant box from the crop field (else the cameras' look-at region)."""


@dataclass
class Clouds:
    """Exported clouds in the transforms.json frame (scene units)."""

    env_points: np.ndarray
    """(M, 3) every surface in the plant box, crop included."""
    env_colours: np.ndarray
    """(M, 3) RGB in [0, 1]."""
    env_crop_probability: np.ndarray
    """(M,) crop probability of each environment point."""
    crop_points: np.ndarray
    """(N, 3) the crop cloud."""
    crop_colours: np.ndarray
    crop_probability: np.ndarray
    box_min: np.ndarray
    """Plant box corners, in the model's normalised frame."""
    box_max: np.ndarray
    box_source: str
    """``"crop field"``, ``"crop masks"`` or ``"camera look-at"``."""
    rays_rendered: int


class CloudExporter:
    """Render a trained model into :class:`Clouds` (see the module docstring)."""

    def __init__(self, config: ExportConfig) -> None:
        self.config = config

    def export(self, trained: TrainedModel, progress: Optional[Progress] = None) -> Clouds:
        """The environment and crop clouds of ``trained``, in its scene's transforms.json frame."""
        report = progress or (lambda stage, done, total: None)
        cfg = self.config
        model = trained.pipeline.model
        cameras = trained.pipeline.datamanager.train_dataset.cameras.to(model.device)
        rng = np.random.default_rng(cfg.seed)

        survey = _render(model, cameras, _grid_pixels(cameras, cfg.survey_rays), None, cfg.chunk, "Surveying the scene", report)
        hit = survey["opacity"] > cfg.min_opacity
        is_crop = hit & (survey["crop"] > cfg.crop_threshold * survey["opacity"])
        centre, radius = _look_at(cameras, survey["points"][hit])
        near = np.linalg.norm(survey["points"] - centre, axis=1) < radius
        in_masks = hit & _in_crop_masks(trained, survey["pixels"])
        box_min, box_max, box_source = plant_box(survey["points"], hit, is_crop, in_masks, centre, radius, cfg)

        aabb = torch.tensor(np.concatenate([box_min, box_max]), dtype=torch.float32, device=model.device)
        in_box = hit & np.all((survey["points"] >= box_min) & (survey["points"] <= box_max), axis=1)
        pixels = _pixels_through_box(cameras, aabb, _near_pixels(cameras, survey["pixels"][in_box], cfg.survey_rays),
                                     cfg.num_rays, rng)
        fine = _render(model, cameras, pixels, aabb, cfg.chunk, "Rendering the plant", report)
        keep = fine["opacity"] > cfg.min_opacity
        env_points = fine["points"][keep]
        env_colours = fine["rgb"][keep]
        env_crop = np.clip(fine["crop"][keep] / fine["opacity"][keep], 0.0, 1.0)
        inside = np.all((env_points >= box_min) & (env_points <= box_max), axis=1)
        env_points, env_colours, env_crop = env_points[inside], env_colours[inside], env_crop[inside]
        kept = _inliers(env_points, cfg)
        env_points, env_colours, env_crop = env_points[kept], env_colours[kept], env_crop[kept]
        if len(env_points) < MIN_BOX_POINTS:
            far = np.median(np.linalg.norm(survey["points"][hit] - centre, axis=1)) / (2 * radius) if hit.any() else 0.0
            raise ExportError(
                f"{trained.config_path}: the model shows no surface in the plant box (from the {box_source};"
                f" {len(env_points)} surface points of {len(pixels)} rays; {np.count_nonzero(hit & near)} of"
                f" {len(hit)} survey rays end near where the cameras look, their median surface {far:.1f} times as"
                " far from it as the cameras): it has not formed the plant; check the scene's poses, then train again"
                " with more views masked (cropnerf-pick-views --extend)"
            )

        if cfg.crop_source == "masks":
            env_crop = self._voted(trained, env_points, env_crop, report)
        if cfg.crop_source in ("masks", "surface"):
            is_crop = env_crop > cfg.crop_threshold
            crop_points, crop_colours, crop_prob = env_points[is_crop], env_colours[is_crop], env_crop[is_crop]
        else:
            seeds = env_points[env_crop > cfg.crop_threshold]
            if len(seeds) >= MIN_BOX_POINTS:
                lo, hi = _robust_box(seeds, 0.0, 0.1)
                crop_points, crop_colours, crop_prob = _volume_samples(model, cameras, lo, hi, cfg, rng, report)
            else:
                crop_points, crop_colours, crop_prob = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
            env_points = np.concatenate([env_points, crop_points])
            env_colours = np.concatenate([env_colours, crop_colours])
            env_crop = np.concatenate([env_crop, crop_prob])
        kept = _inliers(crop_points, cfg)
        if len(kept) < MIN_BOX_POINTS and np.any(in_masks):
            raise ExportError(
                f"{trained.config_path}: {len(kept)} crop points among the {len(env_points)} surface points exported"
                f" (crop source {cfg.crop_source}, plant box from the {box_source}) though the masks of"
                f" {len(trained.scene.masked_views)} views show crops: the model's surfaces miss the masked crops;"
                f" check that {trained.scene.root}'s masks belong to its images, then train again with more views masked"
                " (cropnerf-pick-views --extend)"
            )
        frame = trained.frame
        return Clouds(
            env_points=frame.to_data(env_points),
            env_colours=env_colours,
            env_crop_probability=env_crop,
            crop_points=frame.to_data(crop_points[kept]),
            crop_colours=crop_colours[kept],
            crop_probability=crop_prob[kept],
            box_min=box_min,
            box_max=box_max,
            box_source=box_source,
            rays_rendered=len(pixels) + len(survey["opacity"]),
        )

    def _voted(self, trained: TrainedModel, points: np.ndarray, field_probability: np.ndarray, report: Progress) -> np.ndarray:
        """Crop probability of surface ``points`` (model frame) by the masked views' votes (:mod:`.mask_vote`)."""
        views = trained.scene.masked_views
        stage = "Voting with the masks"
        report(stage, 0, len(views))
        crop, seen = mask_votes(
            trained.frame.to_data(points), [v.camera for v in views], [v.load_mask for v in views],
            self.config.vote_footprint, self.config.vote_depth_tolerance, self.config.vote_footprint_cap,
            self.config.vote_max_footprint_px, lambda done, total: report(stage, done, total),
        )
        return voted_crop_probability(
            points, crop, seen, field_probability, self.config.vote_min_views, self.config.vote_support,
            self.config.crop_threshold,
        )


def plant_box(
    points: np.ndarray, hit: np.ndarray, is_crop: np.ndarray, in_masks: np.ndarray, centre: np.ndarray, radius: float,
    cfg: ExportConfig,
) -> tuple[np.ndarray, np.ndarray, str]:
    """The plant box (corners, model frame) and what it came from, from the survey's surface ``points`` (K, 3),
    which rays hit a surface, which the crop field and which the masks call crop (K,), and the look-at region
    (``centre``, ``radius``): the crop field's crop points there, else the masks' (the field learns from the masked
    views only and may mark too few), else the surfaces there, else the whole region; clipped to the region."""
    near = np.linalg.norm(points - centre, axis=1) < radius
    if np.count_nonzero(is_crop & near) >= MIN_BOX_POINTS:
        box_min, box_max = _robust_box(points[is_crop & near], cfg.box_quantile, cfg.box_margin)
        source = "crop field"
    elif np.count_nonzero(in_masks & near) >= MIN_BOX_POINTS:
        box_min, box_max = _robust_box(points[in_masks & near], cfg.box_quantile, cfg.box_margin)
        source = "crop masks"
    elif np.count_nonzero(hit & near) >= MIN_BOX_POINTS:
        box_min, box_max = _robust_box(points[hit & near], cfg.box_quantile, 0.0)
        source = "camera look-at"
    else:
        box_min, box_max = centre - radius, centre + radius
        source = "camera look-at"
    return np.maximum(box_min, centre - radius), np.minimum(box_max, centre + radius), source


def _in_crop_masks(trained: TrainedModel, pixels: np.ndarray) -> np.ndarray:
    """Whether each training-view pixel ``[view, row, col]`` (the model's cameras) lies in a crop of its view's
    instance mask (False where the view has none); masks are read at their full resolution."""
    dataset = trained.pipeline.datamanager.train_dataset
    cameras = dataset.cameras
    by_name = {view.name: view for view in trained.scene.masked_views}
    inside = np.zeros(len(pixels), dtype=bool)
    for index, filename in enumerate(dataset.image_filenames):
        view = by_name.get(Path(filename).stem)
        rows = np.flatnonzero(pixels[:, 0] == index)
        if view is None or not len(rows):
            continue
        mask = view.load_mask()
        height, width = int(cameras.height[index]), int(cameras.width[index])
        r = np.minimum((pixels[rows, 1] + 0.5) * mask.shape[0] / height, mask.shape[0] - 1).astype(int)
        c = np.minimum((pixels[rows, 2] + 0.5) * mask.shape[1] / width, mask.shape[1] - 1).astype(int)
        inside[rows] = mask[r, c] > 0
    return inside


def _grid_stride(cameras, budget: int) -> int:
    """Pixel step of a regular grid over all views with about ``budget`` pixels."""
    area = float(torch.sum(cameras.height.view(-1).double() * cameras.width.view(-1).double()))
    return max(1, int(np.sqrt(area / budget)))


def _grid_pixels(cameras, budget: int) -> np.ndarray:
    """(K, 3) ``[view, row, col]`` of a regular pixel grid over all views with about ``budget`` pixels."""
    heights = cameras.height.view(-1).cpu().numpy()
    widths = cameras.width.view(-1).cpu().numpy()
    stride = _grid_stride(cameras, budget)
    out = []
    for view, (h, w) in enumerate(zip(heights, widths)):
        rows, cols = np.meshgrid(np.arange(stride // 2, h, stride), np.arange(stride // 2, w, stride), indexing="ij")
        out.append(np.stack([np.full(rows.size, view), rows.ravel(), cols.ravel()], axis=1))
    return np.concatenate(out)


def _near_pixels(cameras, surveyed: np.ndarray, survey_rays: int) -> Callable[[np.ndarray], np.ndarray]:
    """A test of pixels ``[view, row, col]``: is a survey pixel within one survey step of it a surface in the box?"""
    stride = _grid_stride(cameras, survey_rays)
    size = (len(cameras), int(cameras.height.max()) // stride + 2, int(cameras.width.max()) // stride + 2)
    grid = np.zeros(size, dtype=bool)
    grid[surveyed[:, 0], surveyed[:, 1] // stride, surveyed[:, 2] // stride] = True
    grid = ndimage.binary_dilation(grid, structure=np.ones((1, 3, 3), dtype=bool))
    return lambda pixels: grid[pixels[:, 0], pixels[:, 1] // stride, pixels[:, 2] // stride]


def _pixels_through_box(
    cameras, aabb: torch.Tensor, near_plant: Callable[[np.ndarray], np.ndarray], budget: int, rng: np.random.Generator
) -> np.ndarray:
    """Up to ``budget`` pixels (``[view, row, col]``, drawn with ``rng``) near the plant whose rays cross ``aabb``."""
    candidates = _grid_pixels(cameras, 4 * budget)
    candidates = candidates[near_plant(candidates)]
    hits = []
    for view in range(len(cameras)):
        pix = candidates[candidates[:, 0] == view]
        rays = _rays(cameras, pix, aabb)
        crosses = (rays.fars > rays.nears).reshape(-1) & (rays.nears.reshape(-1) < 1e9)
        hits.append(pix[crosses.cpu().numpy()])
    hits = np.concatenate(hits)
    if len(hits) > budget:
        hits = hits[np.sort(rng.choice(len(hits), budget, replace=False))]
    return hits


def _rays(cameras, pixels: np.ndarray, aabb: Optional[torch.Tensor] = None):
    """nerfstudio rays through pixel centres ``[view, row, col]`` (flat bundle); with ``aabb``
    (``[x0, y0, z0, x1, y1, z1]``, model frame) their near and far planes are where they cross it."""
    index = torch.from_numpy(pixels[:, :1]).long().to(cameras.device)
    coords = torch.from_numpy(pixels[:, 1:].astype(np.float32) + 0.5).to(cameras.device)
    rays = cameras.generate_rays(camera_indices=index, coords=coords)
    if aabb is not None:
        t_min, t_max = intersect_aabb(rays.origins, rays.directions, aabb)
        rays.nears, rays.fars = t_min[:, None], t_max[:, None]
    return rays


@torch.no_grad()
def _render(model, cameras, pixels: np.ndarray, aabb, chunk: int, stage: str, report: Progress) -> dict:
    """Render ``pixels`` (clipped to ``aabb`` if given): surface ``points`` (model frame), ``opacity``,
    ``crop`` probability, ``rgb``."""
    out = {"points": [], "opacity": [], "crop": [], "rgb": []}
    total = len(pixels)
    report(stage, 0, total)
    for start in range(0, total, chunk):
        rays = _rays(cameras, pixels[start : start + chunk], aabb)
        outputs = model.get_outputs_for_camera_ray_bundle(rays.reshape((-1, 1)))
        depth = outputs["depth"].reshape(-1, 1)
        points = rays.origins + rays.directions * depth
        out["points"].append(points.cpu().numpy().astype(np.float64))
        out["opacity"].append(outputs["accumulation"].reshape(-1).cpu().numpy().astype(np.float64))
        out["crop"].append(outputs["crop_probability"].reshape(-1).cpu().numpy().astype(np.float64))
        out["rgb"].append(outputs["rgb"].reshape(-1, 3).cpu().numpy().astype(np.float64))
        report(stage, min(start + chunk, total), total)
    result = {k: np.concatenate(v) if v else np.zeros((0, 3) if k in ("points", "rgb") else (0,)) for k, v in out.items()}
    result["pixels"] = pixels
    return result


def _robust_box(points: np.ndarray, quantile: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Corners of the ``quantile`` .. ``1 - quantile`` extent of ``points`` (after dropping points farther from
    their median than three times the median such distance), grown by ``margin`` of its largest side."""
    offset = np.linalg.norm(points - np.median(points, axis=0), axis=1)
    points = points[offset <= 3.0 * np.median(offset)]
    lo, hi = np.quantile(points, quantile, axis=0), np.quantile(points, 1.0 - quantile, axis=0)
    grow = margin * float(np.max(hi - lo))
    return lo - grow, hi + grow


def _look_at(cameras, surfaces: np.ndarray) -> tuple[np.ndarray, float]:
    """The region the cameras look at (model frame): the meeting point of their optical axes
    (:func:`~cropnerf_ns.data.cameras.look_at_point`) or, where the axes meet nowhere (a forward-facing
    capture), the median of the ``surfaces`` (N, 3) they see; and half the median camera distance to it."""
    c2w = cameras.camera_to_worlds.cpu().numpy().astype(np.float64)
    origins = c2w[:, :, 3]
    try:
        centre = look_at_point(c2w)
    except ValueError:
        centre = np.median(surfaces, axis=0) if len(surfaces) else origins.mean(axis=0)
    return centre, 0.5 * float(np.median(np.linalg.norm(origins - centre, axis=1)))


@torch.no_grad()
def _volume_samples(model, cameras, lo, hi, cfg: ExportConfig, rng, report: Progress):
    """Density-filtered semantic samples of the box ``lo``..``hi``: points, colours, crop probabilities."""
    cell = float(np.prod(hi - lo) / cfg.volume_points) ** (1.0 / 3.0)
    axes = [np.arange(a + cell / 2, b, cell) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    grid = grid + rng.uniform(-cell / 2, cell / 2, grid.shape)
    eye = cameras.camera_to_worlds[:, :, 3].mean(dim=0).cpu().numpy()
    field_ = model.field
    kept_points, kept_rgb, kept_prob = [], [], []
    report("Sampling the crop volume", 0, len(grid))
    for start in range(0, len(grid), cfg.chunk * 8):
        pos = torch.from_numpy(grid[start : start + cfg.chunk * 8]).float().to(model.device)
        direction = torch.nn.functional.normalize(pos - torch.from_numpy(eye).float().to(pos.device), dim=-1)
        zeros = torch.zeros_like(pos[:, :1])
        samples = RaySamples(
            frustums=Frustums(origins=pos, directions=direction, starts=zeros, ends=zeros, pixel_area=torch.ones_like(zeros)),
            camera_indices=torch.zeros_like(zeros, dtype=torch.long),
        )
        density, embedding = field_.get_density(samples)
        outputs = field_.get_outputs(samples, density_embedding=embedding)
        opacity = 1.0 - torch.exp(-density.reshape(-1) * cell)
        prob = torch.sigmoid(outputs[CROP_LOGIT].reshape(-1))
        keep = ((opacity > cfg.min_opacity) & (prob > cfg.crop_threshold)).cpu().numpy()
        kept_points.append(grid[start : start + cfg.chunk * 8][keep])
        kept_rgb.append(outputs[FieldHeadNames.RGB].reshape(-1, 3).cpu().numpy()[keep].astype(np.float64))
        kept_prob.append(prob.cpu().numpy()[keep].astype(np.float64))
        report("Sampling the crop volume", min(start + cfg.chunk * 8, len(grid)), len(grid))
    return np.concatenate(kept_points), np.concatenate(kept_rgb), np.concatenate(kept_prob)


def _inliers(points: np.ndarray, cfg: ExportConfig) -> np.ndarray:
    """Indices of the points open3d's statistical outlier removal keeps (all of a small cloud)."""
    if len(points) <= cfg.outlier_neighbours:
        return np.arange(len(points))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, index = cloud.remove_statistical_outlier(nb_neighbors=cfg.outlier_neighbours, std_ratio=cfg.outlier_std_ratio)
    return np.asarray(index, dtype=np.int64)


__all__ = ["CloudExporter", "Clouds", "ExportConfig", "ExportError"]
