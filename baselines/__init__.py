"""cuboidmaps.baselines: every method that turns a query into an environment map, behind one
interface and one registry (cuboid model, Neural Illumination++, adapters, references)."""
from cuboidmaps._subpackage import guard as _guard

_guard(__name__, "baselines")
