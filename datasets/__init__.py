"""cuboidmaps.datasets: everything that brings raw data in — the synthetic home generator
(floor plans + Blender Cycles renders) and converters from public formats into the raw format."""
from cuboidmaps._subpackage import guard as _guard

_guard(__name__, "datasets")
