"""Synthetic plants and trees with crops, rendered with exact instance masks and ground truth.

>>> from cropnerf_ns.synthetic import SceneConfig, generate_scene
>>> truth = generate_scene("scenes/cotton", SceneConfig(crop="cotton", mask_noise="moderate"))
>>> truth.count

See :mod:`cropnerf_ns.synthetic.generate` for the folder layout and the counting rule.
"""

from cropnerf_ns.synthetic.config import SceneConfig
from cropnerf_ns.synthetic.generate import generate_scene
from cropnerf_ns.synthetic.ground_truth import CropInstance, GroundTruth, read_ground_truth
from cropnerf_ns.synthetic.noise import MASK_NOISE_PRESETS, MaskNoiseConfig, apply_mask_noise
from cropnerf_ns.synthetic.points import read_points

__all__ = [
    "MASK_NOISE_PRESETS",
    "CropInstance",
    "GroundTruth",
    "MaskNoiseConfig",
    "SceneConfig",
    "apply_mask_noise",
    "generate_scene",
    "read_ground_truth",
    "read_points",
]
