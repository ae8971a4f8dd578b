"""The insertion render harness (contract 7): objects lit only by a method's environment map,
on a shadow catcher, composited over the query camera's background with S' = S^2."""
from cuboidmaps.insertion import OBJECTS

from .composite import composite, darken_shadow
from .harness import DEMO_HEIGHT, DEMO_SAMPLES, DEMO_WIDTH, background_view, query_camera, query_jobs, render_insertions

__all__ = ["DEMO_HEIGHT", "DEMO_SAMPLES", "DEMO_WIDTH", "OBJECTS", "background_view", "composite", "darken_shadow",
           "query_camera", "query_jobs", "render_insertions"]
