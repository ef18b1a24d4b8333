"""Reading a run's ``config.yml`` without running code from it.

nerfstudio writes ``config.yml`` with ``yaml.dump`` and reads it back with
``yaml.Loader``, which builds whatever Python object a tag names: a config
holding ``!!python/object/apply:os.system [...]`` runs that command as it is
read. Runs are shared between people, so :func:`read_run_config` builds only
what nerfstudio's own configs hold: instances of nerfstudio's and this
package's config classes, references to their classes and functions (the
``_target`` fields, torch optimisers), paths, enums of those packages, tuples,
and generic aliases of those classes. Any other tag is refused with
:class:`UnsafeConfigError`, before anything is imported from the file.
"""

from __future__ import annotations

import enum
import importlib
import operator
import pathlib
from pathlib import Path

import yaml

TRUSTED_PACKAGES = ("nerfstudio", "cropnerf_ns")
"""Packages whose config classes, enums, classes and functions a config.yml may name."""
TRUSTED_NAME_PACKAGES = TRUSTED_PACKAGES + ("torch.optim",)
"""... and packages whose classes it may reference without building them (optimisers are ``_target`` values)."""
PATH_CLASSES = {"pathlib.PosixPath": pathlib.PosixPath, "pathlib.WindowsPath": pathlib.WindowsPath,
                "pathlib.Path": pathlib.Path, "pathlib.PurePosixPath": pathlib.PurePosixPath}
"""The path classes ``yaml.dump`` writes for a ``Path`` value (built from strings only)."""


class UnsafeConfigError(ValueError):
    """A config.yml names something other than nerfstudio's config values; the message says which tag."""


def _in_packages(dotted: str, packages: tuple[str, ...]) -> bool:
    return any(dotted == p or dotted.startswith(p + ".") for p in packages)


def _resolve(dotted: str, packages: tuple[str, ...], tag: str) -> object:
    """The object named ``module.attribute`` when its module lies in ``packages``; else refuse ``tag``."""
    module, _, attribute = dotted.rpartition(".")
    if not module or not _in_packages(module, packages):
        raise UnsafeConfigError(f"tag {tag}{dotted} names something outside {', '.join(packages)}")
    try:
        return getattr(importlib.import_module(module), attribute)
    except (ImportError, AttributeError):
        raise UnsafeConfigError(f"tag {tag}{dotted} names nothing this installation has") from None


class RunConfigLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` plus the tags nerfstudio's ``config.yml`` uses, each checked against the packages."""


def _name(loader: RunConfigLoader, suffix: str, node: yaml.Node) -> object:
    found = _resolve(suffix, TRUSTED_NAME_PACKAGES, "!!python/name:")
    if not callable(found):
        raise UnsafeConfigError(f"tag !!python/name:{suffix} is not a class or function")
    return found


def _config_object(loader: RunConfigLoader, suffix: str, node: yaml.Node) -> object:
    from nerfstudio.configs.base_config import PrintableConfig

    cls = _resolve(suffix, TRUSTED_PACKAGES, "!!python/object:")
    if not (isinstance(cls, type) and issubclass(cls, PrintableConfig)):
        raise UnsafeConfigError(f"tag !!python/object:{suffix} is not a nerfstudio config class")
    instance = cls.__new__(cls)
    yield instance
    state = loader.construct_mapping(node, deep=True) if isinstance(node, yaml.MappingNode) else {}
    instance.__dict__.update(state)


def _apply(loader: RunConfigLoader, suffix: str, node: yaml.Node) -> object:
    tag = f"!!python/object/apply:{suffix}"
    if not isinstance(node, yaml.SequenceNode):
        raise UnsafeConfigError(f"tag {tag} with keyword arguments is not a nerfstudio config value")
    args = loader.construct_sequence(node, deep=True)
    if suffix in PATH_CLASSES:
        if all(isinstance(a, str) for a in args):
            return PATH_CLASSES[suffix](*args)
    elif suffix == "_operator.getitem":
        if len(args) == 2 and all(_trusted_class(a) for a in _flatten(args)):
            return operator.getitem(*args)  # a generic alias such as ParallelDataManager[CropDataset]
    else:
        cls = _resolve(suffix, TRUSTED_PACKAGES, "!!python/object/apply:")
        if isinstance(cls, type) and issubclass(cls, enum.Enum) and len(args) == 1:
            return cls(args[0])
    raise UnsafeConfigError(f"tag {tag} is not a nerfstudio config value")


def _flatten(args: list) -> list:
    return [b for a in args for b in (a if isinstance(a, tuple) else (a,))]


def _trusted_class(value: object) -> bool:
    return isinstance(value, type) and _in_packages(value.__module__, TRUSTED_PACKAGES)


def _refuse(loader: RunConfigLoader, suffix: str, node: yaml.Node) -> object:
    raise UnsafeConfigError(f"tag {node.tag.replace('tag:yaml.org,2002:', '!!')} is not a nerfstudio config value")


RunConfigLoader.add_constructor(
    "tag:yaml.org,2002:python/tuple", lambda loader, node: tuple(loader.construct_sequence(node, deep=True))
)
RunConfigLoader.add_multi_constructor("tag:yaml.org,2002:python/name:", _name)
RunConfigLoader.add_multi_constructor("tag:yaml.org,2002:python/object:", _config_object)
RunConfigLoader.add_multi_constructor("tag:yaml.org,2002:python/object/apply:", _apply)
RunConfigLoader.add_multi_constructor("tag:yaml.org,2002:python/", _refuse)
RunConfigLoader.add_multi_constructor("!", _refuse)


def read_run_config(path: Path) -> object:
    """The config object of ``path`` (a nerfstudio ``config.yml``), built without running code from the file.

    :class:`UnsafeConfigError` for a tag outside what nerfstudio's configs hold; ``yaml.YAMLError`` and
    ``UnicodeDecodeError`` for a file that is not YAML text.
    """
    return yaml.load(Path(path).read_text(), Loader=RunConfigLoader)


def missing_config(path: Path) -> str | None:
    """The one-line error for a ``config.yml`` path that is not a file, or None."""
    path = Path(path).absolute()
    if path.is_file():
        return None
    return f"{path}: not found; give the config.yml of a run (outputs/<scene>/<method>/<time>/config.yml)"
