"""CropNeRF's nerfstudio model: Nerfacto plus a semantic crop field."""
