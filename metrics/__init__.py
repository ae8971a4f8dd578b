"""cuboidmaps.metrics: the Blender render harness for object insertion, image metrics,
temporal consistency, result records, the leaderboard, accuracy-vs-time benchmarks."""
from cuboidmaps._subpackage import guard as _guard

_guard(__name__, "metrics")
