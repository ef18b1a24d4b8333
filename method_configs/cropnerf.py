"""The ``ns-train`` presets of CropNeRF: Nerfacto plus the semantic crop field.

- ``cropnerf``: a plant about 1 m across; the paper's 30k iterations with
  FruitNeRF's (= nerfacto's) settings.
- ``cropnerf-big``: whole trees; FruitNeRF-Big's network (hash max resolution
  4096, 2^21 table, 128 NeRF and (512, 256) proposal samples, 8192 rays per
  batch, 100k iterations).
- ``cropnerf-cpu``: a small network that trains in a few minutes on a CPU, for
  the demo and the tests (runs on the CPU, no camera refinement, schedules
  shortened to match).

All three draw half of each batch's rays from around the masked crops
(:class:`~cropnerf_ns.data.sampler.CropPixelSamplerConfig`; bolls cover about
1-2% of a view, too few rays for the crop head when sampling uniformly), with
importance-weighted colour loss, read scenes with the ``cropnerf-data``
dataparser and bind the viewer
to 127.0.0.1, in ``ns-train`` and in ``ns-viewer`` (pass
``--viewer.websocket-host 0.0.0.0`` to serve it to the network); every value can
be overridden on the ``ns-train`` command line.
"""

from __future__ import annotations

from typing import Dict, Tuple

from nerfstudio.cameras.camera_optimizers import CameraOptimizerConfig
from nerfstudio.configs.base_config import MachineConfig, ViewerConfig
from nerfstudio.data.datamanagers.parallel_datamanager import ParallelDataManager, ParallelDataManagerConfig
from nerfstudio.engine.optimizers import AdamOptimizerConfig
from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig
from nerfstudio.pipelines.base_pipeline import VanillaPipelineConfig

from cropnerf_ns.data.dataparser import CropDataParserConfig
from cropnerf_ns.data.dataset import CropDataset
from cropnerf_ns.data.sampler import CropPixelSamplerConfig
from cropnerf_ns.model.model import CropNerfModelConfig
from cropnerf_ns.model.trainer_config import VIEWER_HOST, LoopbackTrainerConfig


def _trainer(
    method_name: str,
    model: CropNerfModelConfig,
    iterations: int,
    rays_per_batch: int,
    crop_fraction: float = CropPixelSamplerConfig.crop_fraction,
    lr_decay_steps: int = 200000,
    camera_decay_steps: int = 5000,
    **trainer_args,
) -> LoopbackTrainerConfig:
    """A trainer config laid out as nerfstudio's nerfacto preset, with our data, model and loopback viewer."""
    return LoopbackTrainerConfig(
        method_name=method_name,
        max_num_iterations=iterations,
        pipeline=VanillaPipelineConfig(
            datamanager=ParallelDataManagerConfig(
                _target=ParallelDataManager[CropDataset],
                dataparser=CropDataParserConfig(),
                train_num_rays_per_batch=rays_per_batch,
                eval_num_rays_per_batch=4096,
                pixel_sampler=CropPixelSamplerConfig(crop_fraction=crop_fraction),
            ),
            model=model,
        ),
        optimizers={
            "proposal_networks": {
                "optimizer": AdamOptimizerConfig(lr=1e-2, eps=1e-15),
                "scheduler": ExponentialDecaySchedulerConfig(lr_final=1e-4, max_steps=lr_decay_steps),
            },
            "fields": {
                "optimizer": AdamOptimizerConfig(lr=1e-2, eps=1e-15),
                "scheduler": ExponentialDecaySchedulerConfig(lr_final=1e-4, max_steps=lr_decay_steps),
            },
            "camera_opt": {
                "optimizer": AdamOptimizerConfig(lr=1e-3, eps=1e-15),
                "scheduler": ExponentialDecaySchedulerConfig(lr_final=1e-4, max_steps=camera_decay_steps),
            },
        },
        viewer=ViewerConfig(num_rays_per_chunk=1 << 15, websocket_host=VIEWER_HOST),
        vis="viewer",
        **trainer_args,
    )


cropnerf = _trainer(
    "cropnerf",
    CropNerfModelConfig(
        eval_num_rays_per_chunk=1 << 15,
        average_init_density=0.01,
        camera_optimizer=CameraOptimizerConfig(mode="SO3xR3"),
    ),
    iterations=30000,
    rays_per_batch=4096,
    steps_per_eval_batch=500,
    steps_per_save=2000,
    mixed_precision=True,
)

cropnerf_big = _trainer(
    "cropnerf-big",
    CropNerfModelConfig(
        eval_num_rays_per_chunk=1 << 15,
        average_init_density=0.01,
        max_res=4096,
        log2_hashmap_size=21,
        num_nerf_samples_per_ray=128,
        num_proposal_samples_per_ray=(512, 256),
        proposal_weights_anneal_max_num_iters=5000,
        camera_optimizer=CameraOptimizerConfig(mode="SO3xR3"),
    ),
    iterations=100000,
    rays_per_batch=8192,
    steps_per_eval_batch=500,
    steps_per_save=2000,
    mixed_precision=True,
)

CPU_ITERATIONS = 1000
cropnerf_cpu = _trainer(
    "cropnerf-cpu",
    CropNerfModelConfig(
        eval_num_rays_per_chunk=1 << 13,
        average_init_density=0.01,
        num_levels=12,
        max_res=1024,
        log2_hashmap_size=16,
        num_nerf_samples_per_ray=24,
        num_proposal_samples_per_ray=(48, 24),
        proposal_net_args_list=[
            {"hidden_dim": 16, "log2_hashmap_size": 15, "num_levels": 5, "max_res": 128, "use_linear": False},
            {"hidden_dim": 16, "log2_hashmap_size": 15, "num_levels": 5, "max_res": 256, "use_linear": False},
        ],
        proposal_warmup=CPU_ITERATIONS // 4,
        proposal_weights_anneal_max_num_iters=CPU_ITERATIONS // 4,
        camera_optimizer=CameraOptimizerConfig(mode="off"),
    ),
    iterations=CPU_ITERATIONS,
    rays_per_batch=512,
    lr_decay_steps=CPU_ITERATIONS,
    steps_per_eval_batch=500,
    steps_per_eval_image=CPU_ITERATIONS,
    steps_per_save=CPU_ITERATIONS,
    machine=MachineConfig(device_type="cpu"),
)

METHODS: Dict[str, Tuple[LoopbackTrainerConfig, str]] = {
    "cropnerf": (cropnerf, "CropNeRF: Nerfacto plus a semantic crop field, for a plant about 1 m across (30k iterations)."),
    "cropnerf-big": (cropnerf_big, "CropNeRF with FruitNeRF-Big's network, for whole trees (100k iterations)."),
    "cropnerf-cpu": (cropnerf_cpu, "CropNeRF, small network that trains in minutes on a CPU (demo and tests)."),
}
"""Method name -> (TrainerConfig, description shown by ``ns-train --help``)."""
