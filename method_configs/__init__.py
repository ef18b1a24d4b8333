"""nerfstudio method settings of cropnerf_ns: every preset in one place (:mod:`.cropnerf`).

This top-level folder is shipped inside the package as ``cropnerf_ns.method_configs``
(``cropnerf_ns/method_configs`` is a link to it), so installed wheels find it too.
"""

from .cropnerf import METHODS

__all__ = ["METHODS"]
