"""cuboidmaps: the shared kernel (conventions, HDR I/O, geometry, the raw format, the command
line) that the stage packages cuboidmaps.datasets / labeling / baselines / metrics / userstudy
build on. See docs/architecture.md."""

__version__ = "0.1.0"
