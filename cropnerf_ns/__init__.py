"""CropNeRF-ns: count crops on a plant or tree by segmenting crop instances in 3D.

The package reads as the pipeline: ``data`` (scene convention, cameras,
nerfstudio dataparser), ``model`` (Nerfacto plus a semantic crop field),
``counting`` (instances from any point cloud, no nerfstudio needed) and ``cli``
(the commands). ``synthetic`` generates scenes with a known count for the demo,
tests and benchmarks.

Importing this package stays light: nothing here imports torch or nerfstudio.
"""

__version__ = "0.1.0"
