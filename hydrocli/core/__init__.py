"""The lowest layer: foundations every other package may use, importing nothing of hydrocli
above it: display units (``units``), where presets are (``presets``), reading what a user
hands us defensively (``inputs``), the config schema's building blocks (``schema``) and the
compiled kernels' cache and tick composition (``kernels``)."""
