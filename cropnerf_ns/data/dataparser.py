"""nerfstudio dataparser ``cropnerf-data``: nerfstudio's own, plus the semantic crop masks.

Reads a scene in the dataset convention (see :mod:`cropnerf_ns.data.scene`)
and validates it with :func:`load_scene` first, so bad input stops at load with
one line per problem instead of a traceback. Poses, intrinsics, the train/eval
split and ``images_N`` downscaling are nerfstudio's (this subclasses its
``Nerfstudio`` parser, so every ``--pipeline.datamanager.dataparser`` option
keeps its meaning). Each image's crop mask is, in order of precedence: its
instance mask (crop where label > 0), a FruitNeRF-style binary mask named by the
frame's ``"semantic_path"``, or none (the view then trains colour and density
only). Masks are stored at full resolution and resized to the loaded image with
nearest-neighbour (:class:`cropnerf_ns.data.dataset.CropDataset`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Type

from PIL import Image, UnidentifiedImageError

from nerfstudio.data.dataparsers.base_dataparser import DataparserOutputs
from nerfstudio.data.dataparsers.nerfstudio_dataparser import Nerfstudio, NerfstudioDataParserConfig
from nerfstudio.utils.rich_utils import CONSOLE

from cropnerf_ns.data.scene import Scene, SceneError, load_scene

SEMANTIC_PATH = "semantic_path"
"""Frame key of a FruitNeRF-style binary semantic mask (non-black = crop)."""


@dataclass
class CropDataParserConfig(NerfstudioDataParserConfig):
    """nerfstudio's dataparser for scenes with (some) crop masks."""

    _target: Type = field(default_factory=lambda: CropDataParser)


@dataclass
class CropDataParser(Nerfstudio):
    """:class:`Nerfstudio` that validates the scene and lists each image's crop mask in the metadata."""

    config: CropDataParserConfig
    _scene: Optional[Scene] = None

    def _generate_dataparser_outputs(self, split: str = "train") -> DataparserOutputs:
        scene = self._load_scene()
        factor = self.config.downscale_factor
        if factor is not None and float(factor).is_integer():
            self.config.downscale_factor = int(factor)  # ns-render passes 4.0: the folder is images_4
        outputs = super()._generate_dataparser_outputs(split)
        masks = {view.name: (view.mask_path, "instance") for view in scene.views if view.mask_path is not None}
        for frame in scene.metadata["frames"]:
            name = Path(frame["file_path"]).stem
            if name not in masks and frame.get(SEMANTIC_PATH):
                masks[name] = (scene.root / frame[SEMANTIC_PATH], "semantic")
        chosen = [masks.get(Path(image).stem, (None, "none")) for image in outputs.image_filenames]
        if split == "train" and not any(path for path, _ in chosen):
            CONSOLE.print(f"[bold yellow]cropnerf-data: no training view of {scene.root} has a crop mask; the crop field learns nothing")
        outputs.metadata["crop_masks"] = [path for path, _ in chosen]
        outputs.metadata["crop_mask_kinds"] = [kind for _, kind in chosen]
        return outputs

    def _load_scene(self) -> Scene:
        """The validated scene (read once); exits with one line per problem if it breaks the convention."""
        if self._scene is None:
            try:
                scene = load_scene(self.config.data)
                _check_semantic_masks(scene)
            except SceneError as err:
                raise SystemExit(f"cropnerf-data: cannot load the scene at {self.config.data}:\n{err}") from None
            self._scene = scene
        return self._scene


def _check_semantic_masks(scene: Scene) -> None:
    """Raise :class:`SceneError` for ``semantic_path`` masks that are missing, unreadable or mis-sized."""
    sizes = {view.name: (view.camera.width, view.camera.height) for view in scene.views}
    problems = []
    for index, frame in enumerate(scene.metadata["frames"]):
        if not frame.get(SEMANTIC_PATH):
            continue
        path = scene.root / frame[SEMANTIC_PATH]
        expected = sizes[Path(frame["file_path"]).stem]
        try:
            with Image.open(path) as img:
                size = img.size
        except (FileNotFoundError, UnidentifiedImageError, OSError) as err:
            problems.append(f"{path}: semantic mask cannot be read ({err.__class__.__name__}; named by frame {index})")
            continue
        if size != expected:
            problems.append(
                f"{path}: semantic mask is {size[0]}x{size[1]} but its image is {expected[0]}x{expected[1]};"
                " masks must match the image size"
            )
    if problems:
        raise SceneError(problems)
