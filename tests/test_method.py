"""The nerfstudio plugin without training: registration, robustness, dataparser, model pieces."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from nerfstudio.engine.callbacks import TrainingCallbackLocation

import cropnerf_ns
from cropnerf_ns.data.dataset import UNKNOWN
from cropnerf_ns.data.sampler import RAY_WEIGHT

BIN = Path(sys.executable).parent
W, H = 32, 24
NUM_FRAMES = 10


def run(*args: str, env: dict | None = None, cwd: Path | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run an installed command of this environment, capturing its text output."""
    return subprocess.run(
        [str(BIN / args[0]), *args[1:]], capture_output=True, text=True, timeout=timeout, env=env, cwd=cwd
    )


def make_scene(root: Path, masked: tuple[int, ...] = tuple(range(NUM_FRAMES)), semantic: bool = False) -> Path:
    """A tiny scene: frame i has a 32x24 image and, if i is in ``masked``, a mask with a crop at rows 2i..2i+3.

    ``semantic`` writes the masks FruitNeRF's way instead: RGB, white = crop, named by ``semantic_path``.
    """
    (root / "images").mkdir(parents=True)
    (root / ("semantics" if semantic else "instances")).mkdir()
    frames = []
    for i in range(NUM_FRAMES):
        Image.fromarray(np.full((H, W, 3), 20 * i, np.uint8)).save(root / "images" / f"f{i}.png")
        frame = {"file_path": f"images/f{i}.png", "transform_matrix": [[1, 0, 0, 0.1 * i], [0, 1, 0, 0], [0, 0, 1, 2], [0, 0, 0, 1]]}
        if i in masked:
            labels = np.zeros((H, W), np.uint8)
            labels[2 * i : 2 * i + 4, :5] = 7
            if semantic:
                Image.fromarray(np.repeat((labels > 0)[..., None] * 255, 3, -1).astype(np.uint8)).save(root / "semantics" / f"f{i}.png")
                frame["semantic_path"] = f"semantics/f{i}.png"
            else:
                Image.fromarray(labels).save(root / "instances" / f"f{i}.png")
        frames.append(frame)
    meta = {"fl_x": 30.0, "fl_y": 30.0, "cx": 16.0, "cy": 12.0, "w": W, "h": H, "frames": frames}
    (root / "transforms.json").write_text(json.dumps(meta))
    return root


def crop_masks(scene: Path, **parser_args) -> dict[str, np.ndarray]:
    """Image stem -> the (H, W) ``crop_mask`` the training dataset yields for it."""
    from cropnerf_ns.data.dataparser import CropDataParserConfig
    from cropnerf_ns.data.dataset import CropDataset

    outputs = CropDataParserConfig(data=scene, **parser_args).setup().get_dataparser_outputs("train")
    dataset = CropDataset(outputs)
    return {Path(dataset.image_filenames[i]).stem: dataset[i]["crop_mask"][..., 0].numpy() for i in range(len(dataset))}


def expected_mask(i: int, scale: int = 1) -> np.ndarray:
    """Frame i's crop mask, downscaled by taking the source pixel nearest each output pixel's centre."""
    mask = np.zeros((H, W), np.uint8)
    mask[2 * i : 2 * i + 4, :5] = 1
    return mask[scale // 2 :: scale, scale // 2 :: scale]


# --- registration and plugin robustness -------------------------------------------------------


def test_ns_train_lists_the_methods_and_their_dataparser() -> None:
    listing = run("ns-train", "--help")
    assert listing.returncode == 0, listing.stderr
    for method in ("cropnerf", "cropnerf-big", "cropnerf-cpu"):
        assert f"• {method} " in listing.stdout or f"• {method}\n" in listing.stdout
    method_help = run("ns-train", "cropnerf", "--help")
    assert method_help.returncode == 0, method_help.stderr
    assert "(default: cropnerf-data)" in method_help.stdout
    assert "websocket-host" in method_help.stdout and "127.0.0.1" in method_help.stdout


def test_a_broken_plugin_leaves_nerfstudio_working(tmp_path: Path) -> None:
    """Shadow the package with a copy whose scene module fails to import: every ns-* command must still run."""
    copy = tmp_path / "cropnerf_ns"
    shutil.copytree(Path(cropnerf_ns.__file__).parent, copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "data" / "scene.py").write_text('raise ImportError("sabotaged for the test")\n')
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    listing = run("ns-train", "--help", env=env, cwd=tmp_path)
    assert listing.returncode == 0, listing.stderr
    methods = re.search(r"usage: \S+ \[-h\] \{([^}]*)\}", listing.stdout).group(1).split(",")
    assert "nerfacto" in methods and "cropnerf-cpu" not in methods
    warnings = " ".join((listing.stdout + listing.stderr).split())
    for name in ("'cropnerf' of plugin cropnerf_ns", "'cropnerf-data' of plugin cropnerf_ns", "sabotaged for the test"):
        assert name in warnings
    assert "Traceback" not in listing.stdout + listing.stderr
    nerfacto_help = run("ns-train", "nerfacto", "--help", env=env, cwd=tmp_path)
    assert nerfacto_help.returncode == 0, nerfacto_help.stderr


def test_the_presets_ship_inside_the_package() -> None:
    from cropnerf_ns.method_configs import METHODS

    big = METHODS["cropnerf-big"][0]
    model = big.pipeline.model
    assert (model.max_res, model.log2_hashmap_size, model.num_nerf_samples_per_ray) == (4096, 21, 128)
    assert tuple(model.num_proposal_samples_per_ray) == (512, 256)
    assert big.pipeline.datamanager.train_num_rays_per_batch == 8192 and big.max_num_iterations == 100000
    assert METHODS["cropnerf"][0].max_num_iterations == 30000
    assert all(config.viewer.websocket_host == "127.0.0.1" for config, _ in METHODS.values())
    assert METHODS["cropnerf-cpu"][0].machine.device_type == "cpu"
    from cropnerf_ns.data.sampler import CropPixelSamplerConfig

    assert all(isinstance(c.pipeline.datamanager.pixel_sampler, CropPixelSamplerConfig) for c, _ in METHODS.values())


def test_an_installed_wheel_finds_the_presets(tmp_path: Path) -> None:
    """Build a wheel from a copy of the sources, install it (not editable) and load the presets from it."""
    repo = Path(cropnerf_ns.__file__).parent.parent
    source = tmp_path / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(repo / name, source / name)
    for name in ("cropnerf_ns", "method_configs"):
        shutil.copytree(repo / name, source / name, symlinks=True, ignore=shutil.ignore_patterns("__pycache__"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    built = subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "dist"), str(source)],
                           capture_output=True, text=True, timeout=300)  # fmt: skip
    assert built.returncode == 0, built.stderr
    wheel = next((tmp_path / "dist").glob("cropnerf_ns-*.whl"))
    site = tmp_path / "site"
    installed = subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)], capture_output=True, text=True, timeout=300)
    assert installed.returncode == 0, installed.stderr
    probe = "import cropnerf_ns.plugin as p; s = p.cropnerf_cpu; print(p.__file__, type(s).__name__, s.config.method_name)"
    shutil.rmtree(source)  # nothing may come from the sources
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                            env={**os.environ, "PYTHONPATH": str(site)})  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == [str(site / "cropnerf_ns" / "plugin.py"), "MethodSpecification", "cropnerf-cpu"]


def test_ns_viewer_settings_keep_loopback_unless_the_command_line_names_a_host(monkeypatch) -> None:
    """ns-viewer assigns its own viewer settings (default host 0.0.0.0) to the loaded config."""
    import copy

    from nerfstudio.configs.base_config import ViewerConfig

    from cropnerf_ns.method_configs import METHODS

    config = copy.deepcopy(METHODS["cropnerf"][0])
    monkeypatch.setattr(sys, "argv", ["ns-viewer", "--load-config", "config.yml"])
    config.viewer = ViewerConfig()
    assert config.viewer.websocket_host == "127.0.0.1"
    monkeypatch.setattr(sys, "argv", ["ns-viewer", "--load-config", "config.yml", "--viewer.websocket-host", "0.0.0.0"])
    config.viewer = ViewerConfig()
    assert config.viewer.websocket_host == "0.0.0.0"


# --- dataparser and dataset --------------------------------------------------------------------


def test_instance_masks_become_semantic_masks_and_unmasked_views_are_unknown(tmp_path: Path) -> None:
    masks = crop_masks(make_scene(tmp_path / "s", masked=(0, 2, 4, 6, 8)))
    assert len(masks) == 9  # nerfstudio's default split keeps 90% for training
    for name, mask in masks.items():
        i = int(name[1:])
        if i % 2 == 0:
            np.testing.assert_array_equal(mask, expected_mask(i))
        else:
            assert (mask == UNKNOWN).all()


def test_fruitnerf_semantic_masks_load(tmp_path: Path) -> None:
    masks = crop_masks(make_scene(tmp_path / "s", semantic=True))
    for name, mask in masks.items():
        np.testing.assert_array_equal(mask, expected_mask(int(name[1:])))


def test_masks_follow_downscaled_images_with_nearest_neighbour(tmp_path: Path) -> None:
    scene = make_scene(tmp_path / "s")
    (scene / "images_2").mkdir()
    for image in (scene / "images").iterdir():
        Image.open(image).resize((W // 2, H // 2)).save(scene / "images_2" / image.name)
    masks = crop_masks(scene, downscale_factor=2)
    for name, mask in masks.items():
        assert mask.shape == (H // 2, W // 2)
        assert set(np.unique(mask)) <= {0, 1}
        np.testing.assert_array_equal(mask, expected_mask(int(name[1:]), scale=2))


def test_a_bad_mask_stops_at_load_with_one_line_naming_it(tmp_path: Path) -> None:
    scene = make_scene(tmp_path / "s")
    bad = scene / "instances" / "f3.png"
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(bad)  # colour, not labels
    result = run("ns-train", "cropnerf-cpu", "--data", str(scene), "--vis", "tensorboard", cwd=tmp_path)
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if str(bad) in line]
    assert len(lines) == 1 and "mode RGB" in lines[0], result.stderr


# --- model ----------------------------------------------------------------------------------------


def build_model(num_images: int = 2):
    from nerfstudio.data.scene_box import SceneBox

    from cropnerf_ns.method_configs import METHODS

    config = METHODS["cropnerf-cpu"][0].pipeline.model
    box = SceneBox(aabb=torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]))
    return config.setup(scene_box=box, num_train_data=num_images, metadata={})


def ray_bundle(num_rays: int = 64):
    from nerfstudio.cameras.rays import RayBundle

    generator = torch.Generator().manual_seed(0)
    directions = torch.nn.functional.normalize(torch.randn(num_rays, 3, generator=generator), dim=-1)
    return RayBundle(
        origins=-2.0 * directions,
        directions=directions,
        pixel_area=torch.full((num_rays, 1), 1e-4),
        camera_indices=torch.zeros(num_rays, 1, dtype=torch.long),
    )


def _crop_loss_grads(model, shapes_density: str, truth=None, density_gradient: float = 1.0) -> tuple[float, float, float]:
    """Gradient magnitudes of the crop loss on (crop head, crop grid, density network) with the switch set."""
    model.zero_grad()
    model.field.crop_shapes_density = shapes_density
    model.field.crop_density_gradient = density_gradient
    torch.manual_seed(0)  # the same stratified samples on every call
    outputs = model(ray_bundle())
    probability = outputs["crop_probability"]
    assert probability.shape == (64, 1) and bool(((probability >= 0) & (probability <= 1)).all())
    truth = (torch.arange(64) % 2).to(torch.uint8)[:, None] if truth is None else truth
    batch = {"image": torch.rand(64, 3), "crop_mask": truth}
    loss = model.get_loss_dict(outputs, batch, model.get_metrics_dict(outputs, batch))["crop_loss"]
    assert loss > 0
    unknown = {"image": batch["image"], "crop_mask": torch.full_like(truth, UNKNOWN)}
    assert model.get_loss_dict(outputs, unknown, model.get_metrics_dict(outputs, unknown))["crop_loss"] == 0
    loss.backward()
    return tuple(
        float(sum(p.grad.abs().sum() for p in module.parameters() if p.grad is not None))
        for module in (model.field.mlp_crop, model.field.crop_encoding, model.field.mlp_base)
    )


def test_the_crop_loss_reaches_the_density_only_after_its_warm_up_and_ignores_unmasked_pixels() -> None:
    torch.manual_seed(0)
    model = build_model()
    model.train()
    head, grid, density = _crop_loss_grads(model, "off")
    assert head > 0 and grid > 0 and density == 0  # during the warm-up only the crop head learns
    head, grid, density = _crop_loss_grads(model, "crop")
    assert head > 0 and grid > 0 and density > 0  # then the masks also carve the density
    assert model.config.crop_shapes_density == "crop"
    model.config.crop_density_warmup = 100  # the presets need none; a warm-up is an option
    switch = model.get_training_callbacks(None)[-1]
    switch.run_callback_at_location(99, TrainingCallbackLocation.BEFORE_TRAIN_ITERATION)
    assert model.field.crop_shapes_density == "off"
    switch.run_callback_at_location(100, TrainingCallbackLocation.BEFORE_TRAIN_ITERATION)
    assert model.field.crop_shapes_density == "crop"


def test_only_crop_pixels_shape_the_density_and_by_the_configured_share() -> None:
    torch.manual_seed(0)
    model = build_model()
    model.train()
    background = torch.zeros(64, 1, dtype=torch.uint8)
    assert _crop_loss_grads(model, "crop", truth=background)[2] == 0  # background rays cannot add fog in front
    assert _crop_loss_grads(model, "all", truth=background)[2] > 0
    head, _, density = _crop_loss_grads(model, "crop")
    small_head, _, small_density = _crop_loss_grads(model, "crop", density_gradient=0.02)
    assert small_head == pytest.approx(head, rel=1e-4)  # the crop head learns as fast
    assert small_density == pytest.approx(0.02 * density, rel=1e-3)


def test_the_colour_loss_is_weighted_by_the_samplers_importance_weights() -> None:
    torch.manual_seed(0)
    model = build_model()
    model.train()
    outputs = model(ray_bundle())
    batch = {"image": torch.rand(64, 3), "crop_mask": torch.zeros(64, 1, dtype=torch.uint8)}
    plain = model.get_loss_dict(outputs, batch, model.get_metrics_dict(outputs, batch))["rgb_loss"]
    ones = {**batch, RAY_WEIGHT: torch.ones(64, 1)}
    assert float(model.get_loss_dict(outputs, ones, model.get_metrics_dict(outputs, ones))["rgb_loss"]) == pytest.approx(float(plain))
    only_first = {**batch, RAY_WEIGHT: torch.cat([torch.ones(1, 1), torch.zeros(63, 1)])}
    weighted = model.get_loss_dict(outputs, only_first, model.get_metrics_dict(outputs, only_first))["rgb_loss"]
    expected = float(((outputs["rgb"][0] - batch["image"][0]) ** 2).mean())
    assert float(weighted) == pytest.approx(expected, rel=1e-4)


def test_lpips_is_built_only_from_weights_on_disk_and_stays_out_of_checkpoints(tmp_path: Path, monkeypatch, capsys) -> None:
    from torchvision.models import alexnet

    from cropnerf_ns.model.model import lpips_weights_path

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty"))
    without = build_model()
    assert not without.has_lpips
    assert "LPIPS skipped" in " ".join(capsys.readouterr().out.split())

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "home"))
    lpips_weights_path().parent.mkdir(parents=True)
    torch.save(alexnet(weights=None).state_dict(), lpips_weights_path())  # stands in for the real download
    with_lpips = build_model()
    assert with_lpips.has_lpips and not any("lpips" in key for key in with_lpips.state_dict())
    without.load_state_dict(with_lpips.state_dict())  # strict: a checkpoint moves between both machines
    with_lpips.load_state_dict(without.state_dict())


def test_auto_implementation_is_torch_without_cuda() -> None:
    from cropnerf_ns.model.model import resolve_implementation

    expected = "tcnn" if torch.cuda.is_available() and _tcnn_exists() else "torch"
    assert resolve_implementation("auto") == expected
    assert resolve_implementation("torch") == "torch"


def _tcnn_exists() -> bool:
    from nerfstudio.utils.external import TCNN_EXISTS

    return TCNN_EXISTS


def test_weights_only_loading_accepts_nerfstudio_optimizer_state(tmp_path: Path) -> None:
    import cropnerf_ns.plugin  # noqa: F401 - importing alone must not change torch
    from cropnerf_ns.model.checkpoints import allow_nerfstudio_checkpoints

    parameter = torch.nn.Parameter(torch.zeros(2))
    optimizer = torch.optim.Adam([parameter], lr=np.float64(1e-2))  # nerfstudio's schedulers store numpy floats
    torch.save({"optimizers": optimizer.state_dict()}, tmp_path / "step.ckpt")
    allow_nerfstudio_checkpoints()
    loaded = torch.load(tmp_path / "step.ckpt", map_location="cpu", weights_only=True)
    assert loaded["optimizers"]["param_groups"][0]["lr"] == pytest.approx(1e-2)


# --- crop-aware ray sampling --------------------------------------------------------------------


def sampler_batch() -> dict:
    """Three 40x60 views: a 4x4 crop in view 0, no crop in view 1, view 2 unmasked."""
    crop_mask = torch.zeros(3, 40, 60, 1, dtype=torch.uint8)
    crop_mask[0, 10:14, 20:24] = 1
    crop_mask[2] = UNKNOWN
    return {"image": torch.rand(3, 40, 60, 3), "crop_mask": crop_mask, "image_idx": torch.tensor([5, 6, 7])}


def in_crop_region(indices: torch.Tensor) -> torch.Tensor:
    """Whether each drawn (image, row, column) lies in :func:`sampler_batch`'s crop region at dilation 0.03."""
    c, y, x = (indices[:, i] for i in range(3))
    return (c == 5) & (y >= 8) & (y < 16) & (x >= 18) & (x < 26)


def test_the_crop_sampler_draws_its_share_from_the_dilated_crops_and_repeats_itself() -> None:
    from cropnerf_ns.data.sampler import CropPixelSamplerConfig, crop_region

    batch = sampler_batch()
    region = crop_region(batch["crop_mask"], dilation=0.03)  # 0.03 * 72 px diagonal = 2 px around the crop
    assert int(region.sum()) == 8 * 8 and bool(region[0, 8:16, 18:26].all())
    config = CropPixelSamplerConfig(crop_fraction=0.25, crop_dilation=0.03, seed=3)
    rays = config.setup(num_rays_per_batch=4000).sample(batch)
    c, y, x = (rays["indices"][:, i] for i in range(3))
    in_region = in_crop_region(rays["indices"])
    uniform_share = 64 / (3 * 40 * 60)
    share = 0.25 * 2 / 3  # two of the three views are masked
    assert abs(float(in_region.float().mean()) - (share + (1 - share) * uniform_share)) < 0.01
    assert set(c.tolist()) == {5, 6, 7}  # camera indices of the dataset, all views still sampled
    assert torch.equal(rays["crop_mask"][:, 0], batch["crop_mask"][c - 5, y, x, 0])
    again = config.setup(num_rays_per_batch=4000).sample(batch)
    assert torch.equal(again["indices"], rays["indices"])
    # importance weights make a per-ray mean what uniform sampling would give: here the region's share
    weights = rays[RAY_WEIGHT][:, 0]
    assert float(weights.mean()) == pytest.approx(1.0)
    assert float((weights * in_region.float()).mean()) == pytest.approx(uniform_share, rel=0.1)
    uniform = CropPixelSamplerConfig(crop_fraction=0.0).setup(num_rays_per_batch=4000).sample(batch)
    assert float(in_crop_region(uniform["indices"]).float().mean()) < 0.01


def test_the_crop_sampler_draws_its_full_share_when_every_view_is_masked() -> None:
    # masks on some views only: the share shrinks with them, so the unmasked views keep the rays that form the
    # plant in them; every view masked: the share is crop_fraction itself
    from cropnerf_ns.data.sampler import CropPixelSamplerConfig

    batch = sampler_batch()
    batch["crop_mask"][2] = 0
    config = CropPixelSamplerConfig(crop_fraction=0.25, crop_dilation=0.03, seed=3)
    rays = config.setup(num_rays_per_batch=4000).sample(batch)
    uniform_share = 64 / (3 * 40 * 60)
    assert abs(float(in_crop_region(rays["indices"]).float().mean()) - (0.25 + 0.75 * uniform_share)) < 0.01


def test_the_crop_sampler_without_masks_samples_uniformly_and_refuses_bad_shares() -> None:
    from cropnerf_ns.data.sampler import CropPixelSamplerConfig

    batch = sampler_batch()
    batch["crop_mask"][:] = UNKNOWN
    rays = CropPixelSamplerConfig(crop_fraction=1.0).setup(num_rays_per_batch=3000).sample(batch)
    assert torch.bincount(rays["indices"][:, 0] - 5).min() > 800
    with pytest.raises(SystemExit, match="crop-fraction must be within 0-1"):
        CropPixelSamplerConfig(crop_fraction=1.5).setup(num_rays_per_batch=10)
