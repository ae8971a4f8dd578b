"""The insertion render harness (contract 7): objects lit only by a method's environment map,
on a shadow catcher, composited over the query camera's background with S' = S^2."""
from cuboidmaps.insertion import OBJECTS

from .composite import composite, darken_shadow
from .harness import background_view, render_insertions

__all__ = ["OBJECTS", "background_view", "composite", "darken_shadow", "render_insertions"]
