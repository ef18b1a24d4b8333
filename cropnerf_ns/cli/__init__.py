"""Command-line tools: ``cropnerf-check``, ``cropnerf-synth``, ``ns-cropcount``.

Importing nerfstudio under today's torch prints deprecation notices about torch's own API (``custom_fwd``,
``torch.jit.script``) that no user of these tools can act on. Importing this package silences FutureWarnings
raised from torch's and nerfstudio's modules, for the whole process (the tools, and whatever imports them).
"""

import warnings

warnings.filterwarnings("ignore", category=FutureWarning, module=r"(nerfstudio|torch)(\.|$)")
