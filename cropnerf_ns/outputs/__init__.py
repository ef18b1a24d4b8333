"""What the commands write: the count folder (its names, writers and reader), ``instances.png``, ``report.html``,
and atomic writes of files and folders. Below the model (the viewer's overlay reads a count folder) and the CLI."""
