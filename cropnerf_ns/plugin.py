"""nerfstudio entry points of cropnerf_ns: the methods ``cropnerf``, ``cropnerf-big``,
``cropnerf-cpu`` and the dataparser ``cropnerf-data``.

nerfstudio loads every plugin's entry points in every ``ns-*`` command and
lets their exceptions through, so a plugin that fails to import would break
all of nerfstudio. This module therefore never raises: it imports nothing
heavy, builds the specifications on first access (module ``__getattr__``,
which also keeps it out of import cycles with nerfstudio's trainer), and if
that fails it hands nerfstudio an object that is not a specification, which
nerfstudio skips with a warning that prints this plugin's name and the cause.

Building the specifications also allow-lists, for torch's weights-only
checkpoint loading, the numpy types that nerfstudio checkpoints hold, so
nerfstudio's own ``ns-viewer``, ``ns-eval`` and ``ns-render`` load ours.
"""

from __future__ import annotations

from typing import Any, Dict

ENTRY_POINTS = {
    "cropnerf": "cropnerf",
    "cropnerf_big": "cropnerf-big",
    "cropnerf_cpu": "cropnerf-cpu",
}
"""Attribute of this module -> nerfstudio method name."""
DATAPARSER = "cropnerf_data"

_loaded: Dict[str, Any] = {}
"""Built specifications, or PluginUnavailable, by attribute name."""


class PluginUnavailable:
    """What nerfstudio gets instead of a specification when this plugin cannot load."""

    def __init__(self, name: str, error: BaseException) -> None:
        self.name = name
        self.error = error

    def __repr__(self) -> str:
        cause = f"{type(self.error).__name__}: {self.error}".replace("[", "(").replace("]", ")")
        return f"'{self.name}' of plugin cropnerf_ns: it failed to load ({cause}). Other methods work; reinstall cropnerf-ns"


def _method_specs() -> Dict[str, Any]:
    """The method specifications, by attribute name."""
    from nerfstudio.plugins.types import MethodSpecification

    from cropnerf_ns.method_configs import METHODS
    from cropnerf_ns.model.checkpoints import allow_nerfstudio_checkpoints

    allow_nerfstudio_checkpoints()
    return {
        attribute: MethodSpecification(config=METHODS[name][0], description=METHODS[name][1])
        for attribute, name in ENTRY_POINTS.items()
    }


def _dataparser_spec() -> Dict[str, Any]:
    """The dataparser specification. nerfstudio asks for it while its datamanager module is
    still importing, so this must not import the trainer, pipelines or datamanagers."""
    from nerfstudio.plugins.registry_dataparser import DataParserSpecification

    from cropnerf_ns.data.dataparser import CropDataParserConfig

    description = "Nerfstudio scenes with per-view crop instance masks (instances/*.png) or FruitNeRF semantic masks."
    return {DATAPARSER: DataParserSpecification(config=CropDataParserConfig(), description=description)}


def __getattr__(attribute: str) -> Any:
    if attribute not in ENTRY_POINTS and attribute != DATAPARSER:
        raise AttributeError(f"module {__name__!r} has no attribute {attribute!r}")
    if attribute not in _loaded:
        build, names = (_dataparser_spec, {DATAPARSER: "cropnerf-data"}) if attribute == DATAPARSER else (_method_specs, ENTRY_POINTS)
        try:
            _loaded.update(build())
        except Exception as error:  # noqa: BLE001 - any failure must leave nerfstudio usable
            _loaded.update({key: PluginUnavailable(name, error) for key, name in names.items()})
    return _loaded[attribute]
