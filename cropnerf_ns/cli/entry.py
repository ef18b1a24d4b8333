"""The ``ns-cropcount`` console script: a ``--load-config`` path that does not exist is refused before the count's
imports (scikit-learn, open3d and nerfstudio take seconds to load), then :mod:`cropnerf_ns.cli.cropcount` runs."""

from __future__ import annotations

import sys
from pathlib import Path


def cropcount() -> None:
    """Console script ``ns-cropcount``."""
    config = _option_value(sys.argv[1:], "--load-config")
    if config is not None:
        from cropnerf_ns.export.run_config import missing_config  # yaml only

        problem = missing_config(Path(config))
        if problem:
            print(f"error: {problem}")
            sys.exit(1)
    from cropnerf_ns.cli.cropcount import entrypoint

    entrypoint()


def _option_value(argv: list[str], option: str) -> str | None:
    """The value given to ``option`` (``--opt VALUE`` or ``--opt=VALUE``; tyro's spelling with ``_`` too)."""
    names = (option, "--" + option[2:].replace("-", "_"))
    for k, word in enumerate(argv):
        for name in names:
            if word == name and k + 1 < len(argv):
                return argv[k + 1]
            if word.startswith(name + "="):
                return word[len(name) + 1:]
    return None
