"""Command-line tools: ``cropnerf-check``, ``cropnerf-synth``, ``ns-cropcount``."""
