"""From a trained CropNeRF model to point clouds: load a run, export its environment and crop clouds.

The layer between the model and the counting module: :func:`inspect_run` and
:func:`load_trained` read a ``config.yml`` from any working directory,
:class:`CloudExporter` (configured by :class:`ExportConfig`) renders the
clouds, aimed at the plant, in the scene's transforms.json frame. The
numpy-only parts (:mod:`.config`, :mod:`.scene_check`, :mod:`.mask_vote`,
:mod:`.loading` until it loads a run) import no
torch or nerfstudio; the names that need them are imported on first use.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "CloudExporter": "clouds", "Clouds": "clouds", "ExportConfig": "config",
    "ExportError": "loading", "RunInfo": "loading", "TrainedModel": "loading", "inspect_run": "loading",
    "load_trained": "loading", "training_folder": "loading",
    "frame_problem": "scene_check",
    "mask_votes": "mask_vote", "voted_crop_probability": "mask_vote",
}  # fmt: skip
__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
