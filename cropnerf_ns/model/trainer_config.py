"""The TrainerConfig of CropNeRF's methods: nerfstudio's, with the viewer on loopback by default.

``ns-train`` honours the viewer host saved in a method's config, but
``ns-viewer`` does not: it replaces the loaded config's viewer settings with its
own command-line ones, whose default host is 0.0.0.0 (every network
interface). This config keeps 127.0.0.1 when the viewer settings it receives
still carry that default, unless the command line names a host
(``--viewer.websocket-host``), so our checkpoints are served on loopback by
nerfstudio's own ``ns-viewer`` too.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from typing import Any

from nerfstudio.configs.base_config import ViewerConfig
from nerfstudio.engine.trainer import TrainerConfig

VIEWER_HOST = "127.0.0.1"
"""Where the viewer listens unless told otherwise."""
_NERFSTUDIO_DEFAULT_HOST = ViewerConfig.websocket_host
_HOST_FLAGS = ("--viewer.websocket-host", "--viewer.websocket_host")


def host_on_command_line() -> bool:
    """Whether this process's command line sets the viewer host."""
    # nerfstudio gives a config no public way to tell nerfstudio's default host from the same host named on the
    # command line (ns-viewer parses its own ViewerConfig), so the command line is read here.
    return any(arg.split("=", 1)[0] in _HOST_FLAGS for arg in sys.argv[1:])


@dataclass
class LoopbackTrainerConfig(TrainerConfig):
    """:class:`TrainerConfig` whose viewer listens on :data:`VIEWER_HOST` unless a host is asked for."""

    def __setattr__(self, name: str, value: Any) -> None:
        if (
            name == "viewer"
            and isinstance(value, ViewerConfig)
            and value.websocket_host == _NERFSTUDIO_DEFAULT_HOST
            and not host_on_command_line()
        ):
            value = dataclasses.replace(value, websocket_host=VIEWER_HOST)
        super().__setattr__(name, value)
