"""cuboidmaps.labeling: floors from depth, floor-plan projection, face segmentation, lights,
ambient, cuboid sizes, bin search, pairing through passageways, splits, model inputs."""
from cuboidmaps._subpackage import guard as _guard

_guard(__name__, "labeling")
