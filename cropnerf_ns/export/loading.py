"""Load a trained CropNeRF run (its ``config.yml``) from any working directory.

nerfstudio's ``config.yml`` stores the scene path and the output folder
relative to where ``ns-train`` ran. :func:`load_trained` finds the training
folder from the run folder's own place (``<cwd>/<output_dir>/<experiment>/
<method>/<timestamp>/config.yml``), resolves the scene there unless a scene is
given, checks that the run is a CropNeRF method with a checkpoint and that the
scene's cameras are still those the model was trained on, and loads the
pipeline with nerfstudio's :func:`eval_setup` (on the GPU if there is one, else
the CPU). Every refusal is an :class:`ExportError` with one line that names the
file and the fix.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import yaml

from cropnerf_ns.data.scene import TRANSFORMS_FILE, Scene, SceneError, load_scene
from cropnerf_ns.data.frame import FrameError, SceneFrame, fit_scene_frame
from cropnerf_ns.export.run_config import UnsafeConfigError, missing_config, read_run_config

CHECKPOINT_GLOB = "step-*.ckpt"
DATAPARSER_TRANSFORMS = "dataparser_transforms.json"


class ExportError(Exception):
    """A trained run cannot be loaded or exported; the message is one line naming the file and the fix."""


@dataclass
class TrainedModel:
    """A loaded CropNeRF pipeline and what it was resolved from."""

    pipeline: "object"
    """nerfstudio ``VanillaPipeline`` in eval mode, on :attr:`device`."""
    config_path: Path
    scene: Scene
    """The scene (all views, held-out ones too) in the transforms.json frame."""
    scene_source: str
    """How the scene was found (``--data``, or the config's path resolved against the training folder)."""
    frame: SceneFrame
    """Maps the model's normalised frame to the transforms.json frame of :attr:`scene`."""
    checkpoint: Path
    step: int
    device: str


@dataclass(frozen=True)
class RunInfo:
    """What ``config.yml`` says, resolved to absolute paths, before anything heavy is loaded."""

    config: object
    """nerfstudio ``TrainerConfig``."""
    config_path: Path
    checkpoint: Path
    scene_path: Path
    scene_source: str


def inspect_run(config_path: Path, data: Optional[Path] = None) -> RunInfo:
    """Read ``config.yml`` (building nothing but nerfstudio's config values, :func:`read_run_config`) and resolve
    its checkpoint and scene; :class:`ExportError` if unusable."""
    config_path = Path(config_path).absolute()
    missing = missing_config(config_path)
    if missing:
        raise ExportError(missing)
    from nerfstudio.engine.trainer import TrainerConfig

    from cropnerf_ns.model.model import CropNerfModelConfig

    try:
        config = read_run_config(config_path)
    except UnsafeConfigError as err:
        raise ExportError(
            f"{config_path}: refused, as loading it could run code ({err}); count only runs that ns-train wrote"
        ) from None
    except (yaml.YAMLError, UnicodeDecodeError, AttributeError, TypeError) as err:
        raise ExportError(f"{config_path}: not a readable nerfstudio config.yml ({err.__class__.__name__}); give the config.yml that ns-train wrote") from None
    if not isinstance(config, TrainerConfig):
        raise ExportError(f"{config_path}: not a nerfstudio config.yml; give the config.yml that ns-train wrote")
    model = getattr(config.pipeline, "model", None)
    if not isinstance(model, CropNerfModelConfig):
        raise ExportError(
            f"{config_path}: method {config.method_name!r} has no crop field; train with ns-train cropnerf"
            " (or cropnerf-cpu, cropnerf-big) to count crops"
        )
    checkpoints = sorted((config_path.parent / config.relative_model_dir).glob(CHECKPOINT_GLOB))
    if not checkpoints:
        folder = config_path.parent / config.relative_model_dir
        raise ExportError(f"{folder}: no checkpoint ({CHECKPOINT_GLOB}); train the run to the end or copy its nerfstudio_models/ beside config.yml")
    scene_path, source = _resolve_scene(config, config_path, data)
    return RunInfo(config=config, config_path=config_path, checkpoint=checkpoints[-1], scene_path=scene_path, scene_source=source)


def load_trained(info: RunInfo) -> TrainedModel:
    """Load the pipeline of ``info`` with nerfstudio's :func:`eval_setup` (GPU if there is one, else CPU).

    :class:`ExportError` if the scene does not fit the checkpoint.
    """
    from nerfstudio.utils import eval_utils
    from nerfstudio.utils.rich_utils import CONSOLE as NS_CONSOLE

    from cropnerf_ns.model.checkpoints import allow_nerfstudio_checkpoints

    try:
        scene = load_scene(info.scene_path)
    except SceneError as err:
        raise ExportError(f"{info.scene_path}: the scene cannot be loaded: {err.problems[0]}") from None
    _check_cameras_unchanged(info)
    allow_nerfstudio_checkpoints()
    model_dir = (info.config_path.parent / info.config.relative_model_dir).absolute()
    trained_on_cpu = getattr(info.config.machine, "device_type", "cuda") == "cpu"

    def update(config):
        config.pipeline.datamanager.data = info.scene_path
        config.pipeline.datamanager.dataparser.data = info.scene_path
        config.relative_model_dir = model_dir  # absolute: eval_setup joins it to the output folder
        config.load_step = int(info.checkpoint.stem.split("-")[1])
        if trained_on_cpu and config.pipeline.model.implementation == "auto":
            config.pipeline.model.implementation = "torch"  # the weights' layout; tcnn's differs
        return config

    quiet, NS_CONSOLE.quiet = NS_CONSOLE.quiet, True
    try:
        # nerfstudio has no public way to pass it a loaded config: eval_setup reads config.yml again with
        # yaml.Loader, the file inspect_run has just read with read_run_config.
        with contextlib.redirect_stdout(io.StringIO()):
            _, pipeline, checkpoint, step = eval_utils.eval_setup(
                info.config_path, test_mode="inference", update_config_callback=update
            )
    except RuntimeError as err:
        text = str(err)
        if "embedding_appearance" in text:  # one appearance code per training image
            raise ExportError(
                f"{info.checkpoint}: was trained on another set of views than {info.scene_path} has now;"
                " pass --data with the scene the model was trained on, or train again"
            ) from None
        raise ExportError(
            f"{info.checkpoint}: does not fit this version's CropNeRF model ({_first_mismatch(text)});"
            " it was trained with another version of cropnerf_ns: train again, or count with that version"
        ) from None
    except SystemExit as err:
        raise ExportError(f"{info.scene_path}: nerfstudio cannot load the run ({str(err).splitlines()[0] if str(err) else 'exit'}); check the scene with cropnerf-check") from None
    finally:
        NS_CONSOLE.quiet = quiet
    frame = _model_frame(pipeline, scene, info)
    return TrainedModel(
        pipeline=pipeline, config_path=info.config_path, scene=scene, scene_source=info.scene_source,
        frame=frame, checkpoint=Path(checkpoint), step=int(step), device=str(pipeline.device),
    )


def _first_mismatch(text: str) -> str:
    """The first parameter a state-dict error names, for a one-line message."""
    found = re.search(r"size mismatch for ([\w.]+)", text)
    if found:
        return f"{found.group(1)} has another shape"
    found = re.search(r"(Missing|Unexpected) key\(s\) in state_dict: \"([\w.]+)\"", text)
    if found:
        return f"{found.group(1).lower()} {found.group(2)}"
    return text.strip().splitlines()[0][:160] if text.strip() else "state dict mismatch"


def _resolve_scene(config, config_path: Path, data: Optional[Path]) -> tuple[Path, str]:
    """The scene folder: ``data`` if given, else the config's data path resolved against the training folder."""
    if data is not None:
        data = Path(data).absolute()
        if not (data / TRANSFORMS_FILE).is_file() and not (data.suffix == ".json" and data.is_file()):
            raise ExportError(f"{data}: no {TRANSFORMS_FILE}; --data must be the scene folder the model was trained on")
        return data, "--data"
    stored = Path(config.pipeline.datamanager.data or config.pipeline.datamanager.dataparser.data)
    candidates: list[tuple[Path, str]] = []
    if stored.is_absolute():
        candidates.append((stored, "config.yml (absolute path)"))
    else:
        train_dir = training_folder(config, config_path)
        if train_dir is not None:
            candidates.append((train_dir / stored, f"config.yml's {stored} relative to the training folder {train_dir}"))
        candidates.append((Path.cwd() / stored, f"config.yml's {stored} relative to the working folder"))
    for path, source in candidates:
        if (path / TRANSFORMS_FILE).is_file() or (path.suffix == ".json" and path.is_file()):
            return path.resolve(), source
    raise ExportError(
        f"{config_path}: its scene {stored} is not at {candidates[0][0]}; pass --data with the scene folder"
    )


def training_folder(config, config_path: Path) -> Optional[Path]:
    """The folder ``ns-train`` ran in: the run folder minus ``output_dir/experiment/method/timestamp``."""
    output_dir = Path(config.output_dir)
    if output_dir.is_absolute():
        return None
    tail = output_dir / config.experiment_name / config.method_name / config.timestamp
    run_dir = config_path.parent
    if tuple(run_dir.parts[-len(tail.parts):]) != tail.parts:
        return None
    return Path(*run_dir.parts[: -len(tail.parts)])


def _check_cameras_unchanged(info: RunInfo) -> None:
    """:class:`ExportError` unless the scene's poses normalise as they did in training."""
    saved = info.config_path.parent / DATAPARSER_TRANSFORMS
    if not saved.is_file():
        return
    try:
        stored = json.loads(saved.read_text())
        transform, scale = np.asarray(stored["transform"], dtype=np.float64), float(stored["scale"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError):
        raise ExportError(f"{saved}: unreadable; copy it back from the training run") from None
    parser = info.config.pipeline.datamanager.dataparser
    parser.data = info.scene_path
    with contextlib.redirect_stdout(io.StringIO()):
        outputs = parser.setup().get_dataparser_outputs(split="train")
    now = outputs.dataparser_transform.numpy().astype(np.float64)
    if not (np.allclose(now, transform, atol=1e-4) and np.isclose(float(outputs.dataparser_scale), scale, rtol=1e-4)):
        raise ExportError(
            f"{info.scene_path}: its cameras are not those the model was trained on ({saved} differs);"
            " pass --data with the training scene, or train again on this one"
        )


def _model_frame(pipeline, scene: Scene, info: RunInfo) -> SceneFrame:
    """Fit the model frame to the scene's poses over the training views (matched by image stem)."""
    outputs = pipeline.datamanager.train_dataparser_outputs
    by_name = {view.name: view.camera.camera_to_world for view in scene.views}
    names = [Path(p).stem for p in outputs.image_filenames]
    missing = [n for n in names if n not in by_name]
    if missing:
        raise ExportError(f"{info.scene_path}: the model's view {missing[0]!r} is not in the scene; pass --data with the training scene")
    model_poses = outputs.cameras.camera_to_worlds.cpu().numpy().astype(np.float64)
    try:
        return fit_scene_frame(np.stack([by_name[n] for n in names]), model_poses)
    except FrameError as err:
        raise ExportError(f"{info.scene_path}: {err}; pass --data with the training scene") from None
