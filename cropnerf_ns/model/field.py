"""Nerfacto's field plus the crop head ``F_s : x -> logit`` (method.md section 1).

The head reads the density network's geometric feature with its gradient
detached (FruitNeRF's design: two hidden layers of 64 units, one output logit
per sample) and, beside it, a small hash-grid encoding of the position of its
own. Both are functions of the position only, never of the view direction.

The rendered crop probability uses the same weights as the colour and, unlike
FruitNeRF, lets the crop loss of the crop pixels reach the density through
them (``crop_shapes_density``): a crop pixel's ray must then end on crop, so
the masks of many views carve the crops and clear what stands in front of
them. Background pixels train only the head: with their loss on the density
too, a background ray could also be satisfied by fog in front of a crop. The
density gradient is scaled down (``crop_density_gradient``) so that the
colour loss still leads. Small crops (cotton bolls cover 1-2 % of a view) may
never form from colour alone (``benchmarks/results/crop_iou.md``).
"""

from __future__ import annotations

from typing import Dict, Literal, Optional, Tuple

import torch
from torch import Tensor, nn

from nerfstudio.cameras.rays import RaySamples
from nerfstudio.data.scene_box import SceneBox
from nerfstudio.field_components.encodings import HashEncoding
from nerfstudio.field_components.field_heads import FieldHeadNames
from nerfstudio.field_components.mlp import MLP
from nerfstudio.fields.nerfacto_field import NerfactoField

CROP_LOGIT = FieldHeadNames.SEMANTICS
"""Field output holding the per-sample crop logit, shape (..., num_samples, 1)."""

DensityShaping = Literal["off", "crop", "all"]
"""Which pixels' crop loss reaches the density: none, the crop pixels only, or all of them."""


class CropField(NerfactoField):
    """:class:`NerfactoField` that also predicts a crop logit per sample.

    Nerfacto's model renders only colour from the field outputs, so each
    :meth:`forward` also renders the crop probability of its rays,
    ``sum_i w_i * sigmoid(logit_i)`` with the sample weights ``w_i`` nerfacto
    renders colour with, twice: with the weights detached and, unless
    ``crop_shapes_density`` is ``"off"``, attached (their gradient scaled by
    ``crop_density_gradient``); it keeps both for the model
    to take with :meth:`take_crop_probability`. Rendering the probability, not
    the logit, keeps the result in [0, 1] and counts the transmittance left at
    the end of a ray as "not crop". (nerfstudio runs one forward pass at a time:
    its viewer and trainer share a lock.)

    Args:
        crop_hidden_dim: width of the crop head's hidden layers.
        crop_num_hidden_layers: number of hidden layers of the crop head.
        crop_num_levels: levels of the crop head's own hash grid (0: geometric feature only).
        crop_max_res: finest resolution of that grid, in cells across the (contracted) scene.
        crop_log2_hashmap_size: log2 of that grid's table size per level.
        crop_shapes_density: whose crop loss reaches the density through the rendering weights.
        crop_density_gradient: scale of that gradient (the crop head's own gradient is not scaled).
        implementation: ``"tcnn"`` or ``"torch"``, as for the rest of the field.
        kwargs: everything else goes to :class:`NerfactoField` unchanged.
    """

    def __init__(
        self,
        *args,
        crop_hidden_dim: int = 64,
        crop_num_hidden_layers: int = 2,
        crop_num_levels: int = 8,
        crop_max_res: int = 1024,
        crop_log2_hashmap_size: int = 17,
        crop_shapes_density: DensityShaping = "crop",
        crop_density_gradient: float = 1.0,
        implementation: Literal["tcnn", "torch"] = "tcnn",
        **kwargs,
    ) -> None:
        super().__init__(*args, implementation=implementation, **kwargs)
        self.crop_encoding = (
            HashEncoding(
                num_levels=crop_num_levels,
                min_res=16,
                max_res=crop_max_res,
                log2_hashmap_size=crop_log2_hashmap_size,
                implementation=implementation,
            )
            if crop_num_levels > 0
            else None
        )
        encoding_dim = self.crop_encoding.get_out_dim() if self.crop_encoding is not None else 0
        self.mlp_crop = MLP(
            in_dim=self.geo_feat_dim + encoding_dim,
            num_layers=crop_num_hidden_layers + 1,
            layer_width=crop_hidden_dim,
            out_dim=1,
            activation=nn.ReLU(),
            out_activation=None,
            implementation=implementation,
        )
        self.crop_shapes_density = crop_shapes_density
        self.crop_density_gradient = crop_density_gradient
        self._crop_probability: Optional[Tuple[Tensor, Tensor]] = None

    def forward(self, ray_samples: RaySamples, compute_normals: bool = False) -> Dict[FieldHeadNames, Tensor]:
        outputs = super().forward(ray_samples, compute_normals=compute_normals)
        weights = ray_samples.get_weights(outputs[FieldHeadNames.DENSITY])
        crop = torch.sigmoid(outputs[CROP_LOGIT])
        detached = torch.sum(weights.detach() * crop, dim=-2)
        shaping = detached
        if self.crop_shapes_density != "off" and torch.is_grad_enabled():
            scaled = weights.detach() + self.crop_density_gradient * (weights - weights.detach())
            shaping = torch.sum(scaled * crop, dim=-2)
        self._crop_probability = (detached, shaping)
        return outputs

    def take_crop_probability(self) -> Tuple[Tensor, Tensor]:
        """The per-ray crop probability of the last :meth:`forward` (once), shape (num_rays, 1), rendered with
        the weights detached and with them attached (the same values; the second is the first when "off")."""
        if self._crop_probability is None:
            raise RuntimeError("CropField.take_crop_probability() needs a forward pass first")
        probability, self._crop_probability = self._crop_probability, None
        return probability

    def grid_positions(self, ray_samples: RaySamples) -> Tensor:
        """The samples' positions in [0, 1]^3 as :meth:`NerfactoField.get_density` feeds them to the density grid
        (contracted, or normalised to the scene box; a position outside the cube becomes 0)."""
        positions = ray_samples.frustums.get_positions()
        if self.spatial_distortion is not None:
            positions = (self.spatial_distortion(positions) + 2.0) / 4.0
        else:
            positions = SceneBox.get_normalized_positions(positions, self.aabb)
        inside = ((positions > 0.0) & (positions < 1.0)).all(dim=-1)
        return positions * inside[..., None]

    def get_outputs(
        self, ray_samples: RaySamples, density_embedding: Optional[Tensor] = None
    ) -> Dict[FieldHeadNames, Tensor]:
        outputs = super().get_outputs(ray_samples, density_embedding)
        assert density_embedding is not None
        feature = density_embedding.detach().view(-1, self.geo_feat_dim)
        if self.crop_encoding is not None:
            positions = self.grid_positions(ray_samples).detach().view(-1, 3)
            feature = torch.cat([feature, self.crop_encoding(positions).to(feature)], dim=-1)
        rgb = outputs[FieldHeadNames.RGB]
        outputs[CROP_LOGIT] = self.mlp_crop(feature).view(*rgb.shape[:-1], 1).to(rgb)
        return outputs
