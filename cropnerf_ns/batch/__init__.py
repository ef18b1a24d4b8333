"""Counting a whole field: the manifest of plants (:mod:`.manifest`), each plant's results folder (:mod:`.plant`)
and the field's tables and picture (:mod:`.field`). ``ns-cropcount-batch`` (:mod:`cropnerf_ns.cli.batch`)
schedules the plants on Ray."""

from cropnerf_ns.batch.manifest import MANIFEST_COLUMNS, ManifestError, Plant, read_manifest, select_plants

__all__ = ["MANIFEST_COLUMNS", "ManifestError", "Plant", "read_manifest", "select_plants"]
