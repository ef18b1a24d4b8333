"""Let torch's weights-only loading (the default since torch 2.6) read nerfstudio checkpoints.

nerfstudio saves checkpoints with ``torch.save`` and loads them with a plain
``torch.load``. The optimiser and scheduler states in them hold learning
rates as numpy float64 scalars, which weights-only loading refuses;
:func:`allow_nerfstudio_checkpoints` allow-lists exactly the numpy objects
such a scalar is pickled with. Weights-only loading stays on.
"""

from __future__ import annotations

import importlib

import numpy as np
import torch


def nerfstudio_checkpoint_globals() -> list:
    """The numpy objects a pickled numpy scalar refers to: ``multiarray.scalar`` and its dtypes."""
    try:  # numpy >= 2 moved the module; importing the old name there only warns
        multiarray = importlib.import_module("numpy._core.multiarray")
    except ImportError:
        multiarray = importlib.import_module("numpy.core.multiarray")
    dtypes = [type(np.dtype(t)) for t in (np.float64, np.float32, np.int64, np.int32, np.bool_)]
    return [multiarray.scalar, np.dtype, *dtypes]


def allow_nerfstudio_checkpoints() -> None:
    """Allow-list :func:`nerfstudio_checkpoint_globals` for ``torch.load(weights_only=True)``."""
    add_safe_globals = getattr(torch.serialization, "add_safe_globals", None)
    if add_safe_globals is not None:  # torch < 2.4 has no weights-only default to satisfy
        add_safe_globals(nerfstudio_checkpoint_globals())
