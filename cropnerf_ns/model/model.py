"""CropNeRF's reconstruction model: Nerfacto plus the semantic crop field (method.md section 1).

Adds to :class:`NerfactoModel`: the crop head of :class:`CropField`, its
rendered probability (outputs ``crop_probability`` in [0, 1] and, outside
training, ``crop_colormap`` for the viewer), a binary cross-entropy loss
against the semantic masks (``crop_mask`` in the batch: 0 background, 1 crop,
:data:`UNKNOWN` where a view has no mask) and viewer controls that draw a
count of ``ns-cropcount`` over the scene (:class:`CountOverlay`). Batches drawn by
:class:`~cropnerf_ns.data.sampler.CropPixelSampler` carry per-ray importance
weights; the colour loss is weighted by them, so the crop-heavy batches do not
bias colour and density. Also makes Nerfacto usable offline
and on any machine: LPIPS is built only when its AlexNet weights are already on
disk, and ``implementation="auto"`` picks tiny-cuda-nn only where it can run.
"""

from __future__ import annotations

import dataclasses
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterator, List, Literal, Tuple, Type

import torch
from torch import Tensor

from nerfstudio.engine.callbacks import TrainingCallback, TrainingCallbackAttributes, TrainingCallbackLocation
from nerfstudio.field_components.spatial_distortions import SceneContraction
from nerfstudio.models.nerfacto import NerfactoModel, NerfactoModelConfig
from nerfstudio.utils import colormaps
from nerfstudio.utils.external import TCNN_EXISTS
from nerfstudio.utils.rich_utils import CONSOLE
from nerfstudio.viewer.viewer_elements import ViewerCheckbox, ViewerControl, ViewerText

from cropnerf_ns.data.dataset import UNKNOWN
from cropnerf_ns.data.sampler import RAY_WEIGHT
from cropnerf_ns.model.count_overlay import CountOverlay, CountStatus
from cropnerf_ns.model.field import CropField, DensityShaping

_EPS = 1e-6
_SHAPING = "crop_probability_shaping"
"""Training output: the crop probability rendered with the weights attached (see ``crop_shapes_density``)."""


@dataclass
class CropNerfModelConfig(NerfactoModelConfig):
    """Nerfacto plus the crop field; every Nerfacto setting keeps its meaning."""

    _target: Type = field(default_factory=lambda: CropNerfModel)
    crop_loss_mult: float = 1.0
    """Weight of the binary cross-entropy between rendered crop probability and semantic mask."""
    crop_hidden_dim: int = 64
    """Width of the crop head's hidden layers."""
    crop_num_hidden_layers: int = 2
    """Number of hidden layers of the crop head."""
    crop_num_levels: int = 8
    """Levels of the crop head's own hash-grid encoding of the position (0: the geometric feature alone)."""
    crop_max_res: int = 1024
    """Finest resolution of the crop head's grid, in cells across the contracted scene."""
    crop_log2_hashmap_size: int = 17
    """log2 of the crop head's hash table size per level."""
    crop_shapes_density: DensityShaping = "crop"
    """Whose crop loss reaches the density through the rendering weights: "crop" pixels only (their rays must
    end on crop, so the masks of many views carve the crops and clear what stands in front of them), "all"
    pixels (background rays too, which also lets them hide a crop behind fog), or "off" (FruitNeRF: colour
    alone shapes the density, and small crops may never form; ``benchmarks/results/crop_iou.md``)."""
    crop_density_gradient: float = 0.02
    """Scale of the crop loss's gradient into the density, relative to its gradient into the crop head: small
    enough that the colour loss still leads, large enough to form the crops (``benchmarks/results/crop_iou.md``)."""
    crop_density_warmup: int = 0
    """Iterations the colour loss shapes the density alone before ``crop_shapes_density`` starts (the default
    gradient needs none)."""
    importance_weighted_rgb: bool = True
    """Weight the colour loss by the crop sampler's importance weights, so colour and density are fitted as under
    uniform rays (unweighted, the crop masks fit a little better but the cotton counts were worse;
    ``benchmarks/results/crop_iou.md``)."""
    implementation: Literal["auto", "tcnn", "torch"] = "auto"
    """Hash grid and MLP implementation; "auto" is tcnn when tiny-cuda-nn and CUDA are present, else torch."""


def resolve_implementation(implementation: str) -> Literal["tcnn", "torch"]:
    """The implementation to build: "auto" becomes "tcnn" only where tiny-cuda-nn can run."""
    if implementation == "auto":
        return "tcnn" if TCNN_EXISTS and torch.cuda.is_available() else "torch"
    return implementation  # type: ignore[return-value]


def lpips_weights_path() -> Path:
    """Where torchvision keeps the AlexNet weights that LPIPS needs (torch hub cache)."""
    from torchvision.models import AlexNet_Weights

    return Path(torch.hub.get_dir()) / "checkpoints" / Path(AlexNet_Weights.DEFAULT.url).name


def _no_lpips(*_: Tensor) -> Tensor:
    """Stands in for LPIPS when its weights are missing; the metric is then left out."""
    return torch.tensor(float("nan"))


@contextmanager
def lpips_from_disk_only() -> Iterator[bool]:
    """While active, models build LPIPS only if its weights are on disk; yields whether they are.

    Without the weights, torchmetrics' LPIPS is replaced by a stand-in that
    returns NaN (and one line says so), instead of trying to download them.
    """
    weights = lpips_weights_path()
    if weights.is_file():
        yield True
        return
    import torchmetrics.image.lpip

    CONSOLE.print(f"LPIPS skipped: its AlexNet weights are not on disk ({weights}); PSNR and SSIM are kept.")
    # Nerfacto's populate_modules builds torchmetrics' LPIPS by name, with no setting to leave it out: nerfstudio
    # offers no public way to skip its download, so torchmetrics' class is swapped while the model is built.
    with _replaced(torchmetrics.image.lpip, "LearnedPerceptualImagePatchSimilarity", lambda **_: _no_lpips):
        yield False


@contextmanager
def _replaced(module: Any, name: str, value: Any) -> Iterator[None]:
    """Temporarily set ``module.name`` to ``value``."""
    original = getattr(module, name)
    setattr(module, name, value)
    try:
        yield
    finally:
        setattr(module, name, original)


class CropNerfModel(NerfactoModel):
    """Nerfacto with a semantic crop field, trained with binary cross-entropy on the masks."""

    config: CropNerfModelConfig

    def populate_modules(self) -> None:
        """Build Nerfacto's modules, then its field again as :class:`CropField` (Nerfacto's arguments plus the
        crop head's), GARField's pattern; LPIPS only if its weights are on disk."""
        self.config = dataclasses.replace(self.config, implementation=resolve_implementation(self.config.implementation))
        with lpips_from_disk_only() as self.has_lpips:
            super().populate_modules()
        config = self.config
        self.field = CropField(
            self.scene_box.aabb,
            hidden_dim=config.hidden_dim,
            num_levels=config.num_levels,
            max_res=config.max_res,
            base_res=config.base_res,
            features_per_level=config.features_per_level,
            log2_hashmap_size=config.log2_hashmap_size,
            hidden_dim_color=config.hidden_dim_color,
            hidden_dim_transient=config.hidden_dim_transient,
            spatial_distortion=None if config.disable_scene_contraction else SceneContraction(order=float("inf")),
            num_images=self.num_train_data,
            use_pred_normals=config.predict_normals,
            use_average_appearance_embedding=config.use_average_appearance_embedding,
            appearance_embedding_dim=config.appearance_embed_dim if config.use_appearance_embedding else 0,
            average_init_density=config.average_init_density,
            implementation=config.implementation,
            crop_hidden_dim=config.crop_hidden_dim,
            crop_num_hidden_layers=config.crop_num_hidden_layers,
            crop_num_levels=config.crop_num_levels,
            crop_max_res=config.crop_max_res,
            crop_log2_hashmap_size=config.crop_log2_hashmap_size,
            crop_shapes_density=config.crop_shapes_density,
            crop_density_gradient=config.crop_density_gradient,
        )
        # LPIPS is a fixed pretrained network: keep it out of checkpoints, so that a checkpoint
        # loads whether or not the weights are on the machine that reads it.
        self._register_state_dict_hook(_drop_lpips_keys)
        self.register_load_state_dict_post_hook(_forget_missing_lpips_keys)
        # The viewer's controls (GARField's way: found on the model by the viewer, inert without one).
        self.viewer_control = ViewerControl()
        self.count_overlay = CountOverlay(self.viewer_control)
        self.count_folder = ViewerText(
            "Count folder", "", cb_hook=lambda _: self._show_count(),
            hint="ns-cropcount's --output-dir; empty: <run folder>/cropcount, where --load-config writes",
        )
        self.count_shown = ViewerCheckbox("Show the counted instances", True, cb_hook=lambda _: self._show_count())
        self.count_status = CountStatus("Count", on_connect=self._show_count)

    def _show_count(self) -> None:
        """Draw the count of the panel's folder (empty: the run's), or none while the box is unticked; nothing
        before a viewer has set up the model's control."""
        if not self.count_overlay.ready:
            return
        if not self.count_shown.value:
            self.count_overlay.hide()
            self.count_status.value = "hidden"
            return
        folder = self.count_folder.value.strip()
        self.count_status.value = self.count_overlay.show(Path(folder) if folder else None)

    def get_training_callbacks(self, training_callback_attributes: TrainingCallbackAttributes) -> List[TrainingCallback]:
        """Nerfacto's callbacks, plus the switch that lets the crop loss shape the density after its warm-up."""

        def shape_density(step: int) -> None:
            assert isinstance(self.field, CropField)
            started = step >= self.config.crop_density_warmup
            self.field.crop_shapes_density = self.config.crop_shapes_density if started else "off"

        return [
            *super().get_training_callbacks(training_callback_attributes),
            TrainingCallback(where_to_run=[TrainingCallbackLocation.BEFORE_TRAIN_ITERATION], update_every_num_iters=1,
                             func=shape_density),
        ]

    def get_outputs(self, ray_bundle) -> Dict[str, Any]:
        outputs = super().get_outputs(ray_bundle)
        assert isinstance(self.field, CropField)
        outputs["crop_probability"], shaping = self.field.take_crop_probability()
        if self.training:
            outputs[_SHAPING] = shaping
        else:
            outputs["crop_colormap"] = colormaps.apply_colormap(outputs["crop_probability"])
        return outputs

    def get_loss_dict(self, outputs, batch, metrics_dict=None) -> Dict[str, Tensor]:
        loss_dict = super().get_loss_dict(outputs, batch, metrics_dict)
        if self.training and RAY_WEIGHT in batch and self.config.importance_weighted_rgb:
            loss_dict["rgb_loss"] = self._weighted_rgb_loss(outputs, batch)
        if self.training and "crop_mask" in batch:
            target = batch["crop_mask"].to(self.device)
            known = (target != UNKNOWN).float()
            truth = (target == 1).float()
            p = self._probability_for_loss(outputs, truth).float().clamp(0.0, 1.0)
            bce = -(truth * torch.log(p + _EPS) + (1.0 - truth) * torch.log(1.0 - p + _EPS))
            loss_dict["crop_loss"] = self.config.crop_loss_mult * (bce * known).sum() / known.sum().clamp_min(1.0)
        return loss_dict

    def _probability_for_loss(self, outputs: Dict[str, Tensor], truth: Tensor) -> Tensor:
        """The rendered crop probability, with the weights attached on the pixels that ``crop_shapes_density``
        lets shape the density (the field renders both the same, detached, while it is "off")."""
        assert isinstance(self.field, CropField)
        if self.field.crop_shapes_density == "all":
            return outputs[_SHAPING]
        return torch.where(truth > 0, outputs[_SHAPING], outputs["crop_probability"])

    def _weighted_rgb_loss(self, outputs: Dict[str, Tensor], batch: Dict[str, Tensor]) -> Tensor:
        """Nerfacto's colour loss (mean squared error) with each ray weighted by the sampler's importance weight,
        so colour and density are fitted as under uniform sampling while the crop loss sees the crop-heavy batch."""
        pred_rgb, gt_rgb = self.renderer_rgb.blend_background_for_loss_computation(
            pred_image=outputs["rgb"], pred_accumulation=outputs["accumulation"], gt_image=batch["image"].to(self.device)
        )
        weights = batch[RAY_WEIGHT].to(self.device)
        return (weights * (gt_rgb - pred_rgb).square()).sum() / (weights.sum() * gt_rgb.shape[-1])

    def get_image_metrics_and_images(
        self, outputs: Dict[str, Tensor], batch: Dict[str, Tensor]
    ) -> Tuple[Dict[str, float], Dict[str, Tensor]]:
        """Nerfacto's metrics and images plus the crop map.

        ``crop_overlap`` and ``crop_union`` are the fractions of the image's
        pixels in the intersection and union of predicted (probability > 0.5)
        and masked crop, 0 for a view without a mask; averaged over views as
        ``ns-eval`` does, their ratio is the pooled crop IoU of the masked views.
        """
        metrics, images = super().get_image_metrics_and_images(outputs, batch)
        if not self.has_lpips:
            metrics.pop("lpips")
        probability = outputs["crop_probability"]
        predicted = probability > 0.5
        target = batch["crop_mask"].to(probability.device) if "crop_mask" in batch else None
        if target is not None:
            known = target != UNKNOWN
            truth = target == 1
            metrics["crop_overlap"] = float((predicted & truth & known).float().mean())
            metrics["crop_union"] = float(((predicted | truth) & known).float().mean())
            shown_truth = torch.where(known, truth.float(), torch.full_like(probability, 0.5))
            images["crop"] = torch.cat([colormaps.apply_colormap(shown_truth), outputs["crop_colormap"]], dim=1)
        else:
            images["crop"] = outputs["crop_colormap"]
        return metrics, images


def _drop_lpips_keys(module: torch.nn.Module, state_dict: Dict[str, Any], prefix: str, _: Any) -> None:
    for key in [k for k in state_dict if k.startswith(prefix + "lpips.")]:
        del state_dict[key]


def _forget_missing_lpips_keys(module: torch.nn.Module, incompatible_keys: Any) -> None:
    missing = incompatible_keys.missing_keys
    missing[:] = [k for k in missing if ".lpips." not in f".{k}"]
