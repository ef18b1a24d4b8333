"""Instance masks from the tools people use, imported into the dataset convention, and which views to label.

One module per source format (``colour``, ``coco``, ``yolo``, ``sam``, ``semantic`` for FruitNeRF,
``labels``), shared helpers and the overlap rule in ``common``, the atomic import in ``importer``, and
where masked views lie around the plant in ``coverage``. numpy, PIL and OpenCV only.
"""

from cropnerf_ns.masks.common import MaskImportError
from cropnerf_ns.masks.config import FORMATS, MaskImportConfig
from cropnerf_ns.masks.importer import ImportReport, import_masks

__all__ = ["FORMATS", "ImportReport", "MaskImportConfig", "MaskImportError", "import_masks"]
