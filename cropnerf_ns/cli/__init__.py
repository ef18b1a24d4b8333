"""Command-line tools: ``cropnerf-check``, ``cropnerf-synth``, ``ns-cropcount``.

Importing nerfstudio under today's torch prints deprecation notices about torch's own API (``custom_fwd``,
``torch.jit.script``) that no user of these tools can act on; they are silenced here, for these tools only.
"""

import warnings

warnings.filterwarnings("ignore", category=FutureWarning, module=r"(nerfstudio|torch)(\.|$)")
