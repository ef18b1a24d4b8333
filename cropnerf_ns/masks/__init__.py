"""Instance masks from the tools people use, imported into the dataset convention, and which views to label.

One module per source format (``colour``, ``coco``, ``yolo``, ``sam``, ``semantic`` for FruitNeRF,
``labels``), shared helpers and the overlap rule in ``common``, the atomic import in ``importer``, and
where masked views lie around the plant in ``coverage``. numpy, PIL, scipy, scikit-image and OpenCV only.
The names below are loaded on first use, so ``cropnerf-check`` (which needs ``coverage`` only) stays quick.
"""

from importlib import import_module

_EXPORTS = {
    "FORMATS": "cropnerf_ns.masks.config",
    "MaskImportConfig": "cropnerf_ns.masks.config",
    "MaskImportError": "cropnerf_ns.masks.common",
    "ImportReport": "cropnerf_ns.masks.importer",
    "import_masks": "cropnerf_ns.masks.importer",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
