"""The dataset convention: scene folders, cameras and instance masks."""

from cropnerf_ns.data.cameras import Camera
from cropnerf_ns.data.scene import Scene, SceneError, View, load_scene, read_instance_mask

__all__ = ["Camera", "Scene", "SceneError", "View", "load_scene", "read_instance_mask"]
