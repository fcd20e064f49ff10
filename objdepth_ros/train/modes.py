"""The training modes (the paper's Table II rows) and object sources, importable without torch (CLI parsing)."""

MODES = ("baseline", "no-scale", "no-joint", "full")
OBJECT_SOURCES = ("objectnet", "gt")
