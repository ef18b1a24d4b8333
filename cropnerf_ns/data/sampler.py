"""Pixel sampler that draws a share of each batch's rays from the crop and its surroundings.

Cotton bolls cover about 1-2% of a view: a uniform batch of 512 rays holds
about 8 crop rays, too few for the crop head to learn within a CPU-sized run
(``benchmarks/results/crop_iou.md``). This sampler draws a fixed share
of each batch (``crop_fraction``) uniformly from the *crop region*: the masked
crop pixels dilated by ``crop_dilation``, so the region holds crop and a ring
of the leaves, stems and background next to it (on cotton scenes about 30%
crop, 70% ring). The rest of the batch is uniform over all pixels, as
nerfstudio samples. With the defaults a 512-ray batch holds about 80 crop rays.

Where only some views are masked, the share is ``crop_fraction`` times the
masked share of the views: each masked view's crop region then gets the rays it
gets when every view is masked, and the unmasked views keep the rays that form
the plant in them (at the full share, a quarter of the views masked drew half of
every batch into the crop regions of those few views, and the plant's lower
crops did not form; ``benchmarks/results/sparse_masks_export.md``).

Because crop and its neighbourhood are drawn at the same rate, the crop
probability the head learns near a crop is not biased by the sampling; only
pixels far from any crop are seen less often than crop-like pixels. Colour
should not pay for this: each ray carries an importance weight
(:data:`RAY_WEIGHT`, uniform over sampled probability), with which
:class:`~cropnerf_ns.model.model.CropNerfModel` weights its colour loss, so
colour and density are fitted as under uniform sampling (without the weights
the sampler costs held-out PSNR).

Every draw comes from the sampler's own seeded generator, so a run's rays are
the same each time (nerfstudio's sampler uses the unseeded global generator of
its data process). Views without a mask add no crop region. Fisheye and
equirectangular cameras, and variable-size images, keep nerfstudio's sampling.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple, Type, Union

import torch
from torch import Tensor

from nerfstudio.data.pixel_samplers import PixelSampler, PixelSamplerConfig

from cropnerf_ns.data.dataset import UNKNOWN

RAY_WEIGHT = "ray_weight"
"""Batch key of each ray's importance weight (N, 1): uniform-sampling probability over the sampler's, mean 1."""


@dataclass
class CropPixelSamplerConfig(PixelSamplerConfig):
    """nerfstudio's pixel sampler with a share of the rays drawn from around the masked crops."""

    _target: Type = field(default_factory=lambda: CropPixelSampler)
    crop_fraction: float = 0.5
    """Share of each batch drawn from the crop region when every view is masked, 0-1 (0: uniform, as nerfstudio
    samples); scaled by the masked share of the views when only some are."""
    crop_dilation: float = 0.01
    """Radius of the crop region around masked crop pixels, as a fraction of the image diagonal (0.01 = 4 px
    at 320x240: a ring of leaf, stem and background around each boll; the region is then about 30% crop)."""
    seed: int = 0
    """Seed of the sampler's random generator."""


def crop_region(crop_mask: Tensor, dilation: float) -> Tensor:
    """Pixels within ``dilation`` (fraction of the image diagonal) of a crop pixel, (N, H, W) bool.

    ``crop_mask`` is the batch's (N, H, W, 1) mask: 1 crop, anything else not
    (0 background, :data:`~cropnerf_ns.data.dataset.UNKNOWN` unmasked view).
    The neighbourhood is a square of side ``2 r + 1`` pixels.
    """
    crop = (crop_mask[..., 0] == 1).float()[:, None]
    height, width = crop.shape[-2:]
    radius = int(round(dilation * math.hypot(height, width)))
    if radius > 0:
        crop = torch.nn.functional.max_pool2d(crop, kernel_size=2 * radius + 1, stride=1, padding=radius)
    return crop[:, 0] > 0


class CropPixelSampler(PixelSampler):
    """:class:`PixelSampler` drawing ``crop_fraction`` of each batch from :func:`crop_region`, the rest uniformly."""

    config: CropPixelSamplerConfig

    def __init__(self, config: CropPixelSamplerConfig, **kwargs) -> None:
        for name in ("crop_fraction", "crop_dilation"):
            value = getattr(config, name)
            if not 0.0 <= value <= 1.0:
                flag = "--pipeline.datamanager.pixel-sampler." + name.replace("_", "-")
                raise SystemExit(f"error: {flag} must be within 0-1, got {value}")
        super().__init__(config, **kwargs)
        self._generator = torch.Generator().manual_seed(config.seed)  # pickled with its state into the data process
        self._cache_key: Optional[Tuple] = None
        self._region: Optional[Tensor] = None
        self._allowed: Optional[Tensor] = None
        self._dense: Optional[Tensor] = None
        self._weights: Optional[Tensor] = None
        self._masked_share = 1.0
        self._warned = False

    def collate_image_dataset_batch(self, batch: Dict, num_rays_per_batch: int, keep_full_image: bool = False):
        """nerfstudio's collation, with :meth:`sample_method` told where this batch's crops are."""
        special = self.config.is_equirectangular or self.config.fisheye_crop_radius is not None
        if "crop_mask" not in batch or special:
            self._region = self._allowed = None
            self._warn_uniform("its cameras are fisheye or equirectangular" if special else "the batch has no crop_mask")
        else:
            self._index(batch)
        self._weights = None
        collated = super().collate_image_dataset_batch(batch, num_rays_per_batch, keep_full_image)
        if self._weights is not None:
            collated[RAY_WEIGHT] = self._weights
        return collated

    def collate_image_dataset_batch_list(self, batch: Dict, num_rays_per_batch: int, keep_full_image: bool = False):
        """Images of different sizes: nerfstudio's uniform sampling."""
        self._region = self._allowed = None
        self._warn_uniform("its images differ in size")
        return super().collate_image_dataset_batch_list(batch, num_rays_per_batch, keep_full_image)

    def sample_method(
        self,
        batch_size: int,
        num_images: int,
        image_height: int,
        image_width: int,
        mask: Optional[Tensor] = None,
        device: Union[torch.device, str] = "cpu",
    ) -> Tensor:
        """(batch_size, 3) indices (image, row, column): ``crop_fraction`` times the masked share of the views from
        the crop region, the rest uniform."""
        if self._region is None:
            return super().sample_method(batch_size, num_images, image_height, image_width, mask=mask, device=device)
        generator = self._generator
        share = self.config.crop_fraction * self._masked_share
        num_crop = int(round(share * batch_size)) if len(self._region) else 0
        if self._allowed is None:
            shape = torch.tensor([num_images, image_height, image_width])
            uniform = (torch.rand((batch_size - num_crop, 3), generator=generator) * shape).long()
        else:
            uniform = self._allowed[torch.randint(len(self._allowed), (batch_size - num_crop,), generator=generator)]
        if num_crop == 0:
            return uniform.to(device)
        crop = self._region[torch.randint(len(self._region), (num_crop,), generator=generator)]
        indices = torch.cat([crop, uniform])
        self._weights = self._importance(indices, num_crop / batch_size)
        return indices.to(device)

    def _importance(self, indices: Tensor, share: float) -> Tensor:
        """(batch_size, 1) weights ``p_uniform / p_sampled`` of the drawn pixels, averaging 1 over the batch.

        A pixel of the region is drawn with probability ``(1 - share) / n + share / r`` (n allowed pixels,
        r region pixels), any other with ``(1 - share) / n``; weighting a per-ray loss by the ratio to the
        uniform ``1 / n`` makes its expectation that of uniform sampling.
        """
        assert self._dense is not None and self._region is not None
        num_allowed = self._dense.numel() if self._allowed is None else len(self._allowed)
        in_region = self._dense[indices[:, 0], indices[:, 1], indices[:, 2]].float()
        weights = 1.0 / ((1.0 - share) + share * in_region * num_allowed / len(self._region))
        return (weights / weights.mean())[:, None]

    def _index(self, batch: Dict) -> None:
        """Index the crop region (and nerfstudio's sampling mask) of ``batch``, once per cached set of views."""
        crop_mask: Tensor = batch["crop_mask"]
        mask: Optional[Tensor] = batch.get("mask") if not self.config.ignore_mask else None
        views = tuple(batch["image_idx"].tolist()) if "image_idx" in batch else None
        key = (crop_mask.data_ptr(), tuple(crop_mask.shape), views, None if mask is None else mask.data_ptr())
        if key == self._cache_key:
            return
        region = crop_region(crop_mask.cpu(), self.config.crop_dilation)
        if mask is not None:
            allowed = mask.cpu()[..., 0].bool()
            region &= allowed
            self._allowed = torch.nonzero(allowed)
        else:
            self._allowed = None
        self._dense = region
        self._region = torch.nonzero(region)
        masked = (crop_mask.reshape(len(crop_mask), -1) != UNKNOWN).any(dim=1)
        self._masked_share = float(masked.float().mean()) if len(masked) else 0.0
        self._cache_key = key

    def _warn_uniform(self, reason: str) -> None:
        if not self._warned and self.config.crop_fraction > 0:
            warnings.warn(f"cropnerf pixel sampler: rays are drawn uniformly because {reason}")
            self._warned = True
