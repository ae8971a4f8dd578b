"""`cuboidmaps bench envmap`: cuboid map -> environment map speed on one core.

The bench cuboid is a thesis-like prediction: a medium room (4.5 x 4.5 x 3 m, Table 3.1 bins)
with six ambient values, a medium ceiling light and a large window-like light on the back wall;
each timed call renders from a new point on a path through the room (nothing is reused but the
per-resolution direction tables, which are the cache the renderer keeps). The renderer is numpy
ufuncs only (no BLAS, no OpenCV, no threads), so it runs on one core; cpu_over_wall checks that
(process CPU time / wall time while timing, ~1.0 on one core).

- envmap_128x256_ms (target <= 1), envmap_512x1024_ms (target <= 20): median ms per map.
- reference_128x256_ms: the brute-force `render_envmap_reference` (ray_box per pixel, one ray
  per pixel), for scale.
- ni_pp_ratio: the ratio to Neural Illumination++'s per-query inference at the same
  resolution, once that baseline exists (a later issue); null until then.
"""
from __future__ import annotations

import time

import numpy as np

from .bench import timeit
from .cuboidmap import CuboidMap, render_envmap, render_envmap_reference


def bench_cuboid() -> CuboidMap:
    """The bench's cuboid: thesis classes -> Table 3.1 values, looking along +y into the room."""
    classes = {"size": "medium",
               "ambient": {"floor": "dark", "ceiling": "intermediate", "front": "intermediate",
                           "back": "bright", "left": "intermediate", "right": "dark"},
               "light_presence": {"ceiling": True, "back": True, "front": False, "left": False, "right": False},
               "light_size": {"ceiling": "medium", "back": "large"},
               "light_strength": {"ceiling": "bright", "back": "intermediate"}}
    return CuboidMap.from_classes(classes, view_dir=(0.0, 1.0), anchor=(0.0, 0.0, 0.0))


def _points(cmap: CuboidMap, n: int = 64) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    a = np.array([-1.4, -0.9, -0.2])
    b = np.array([1.2, 1.1, 0.3])
    return cmap.to_world(a + t * (b - a))


def _cpu_ratio(fn, seconds: float = 0.3) -> float:
    w0, c0 = time.perf_counter(), time.process_time()
    while time.perf_counter() - w0 < seconds:
        fn()
    return (time.process_time() - c0) / (time.perf_counter() - w0)


def run(args) -> dict:
    import cv2

    cv2.setNumThreads(1)  # imported with the kernel's geometry module; the renderer never calls it
    quick = getattr(args, "quick", False)
    cmap = bench_cuboid()
    pts = _points(cmap)
    k = {"i": 0}

    def at(h, w, fn=render_envmap, **kw):
        def call():
            k["i"] += 1
            return fn(cmap, pts[k["i"] % len(pts)], h, w, **kw)
        return call

    rep = 30 if quick else 300
    t_small = timeit(at(128, 256), repeat=rep, warmup=5)
    t_large = timeit(at(512, 1024), repeat=max(10, rep // 10), warmup=2)
    t_ref = timeit(at(128, 256, render_envmap_reference), repeat=max(3, rep // 60), warmup=1)
    t_small_ambient = timeit(lambda: render_envmap(cmap.with_lights(()), pts[3], 128, 256), repeat=rep, warmup=5)
    cpu = _cpu_ratio(at(512, 1024), 0.2 if quick else 0.5)
    table = [
        {"case": "128x256", "impl": "render_envmap (2 lights)", "ms": t_small * 1e3},
        {"case": "128x256", "impl": "render_envmap (ambient only)", "ms": t_small_ambient * 1e3},
        {"case": "128x256", "impl": "render_envmap_reference (1 ray/px)", "ms": t_ref * 1e3},
        {"case": "512x1024", "impl": "render_envmap (2 lights)", "ms": t_large * 1e3},
    ]
    return {
        "envmap_128x256_ms": t_small * 1e3,
        "envmap_128x256_ms_target": 1.0,
        "envmap_512x1024_ms": t_large * 1e3,
        "envmap_512x1024_ms_target": 20.0,
        "reference_128x256_ms": t_ref * 1e3,
        "speedup_vs_reference_128x256": t_ref / t_small,
        "cpu_over_wall": cpu,
        "ni_pp_ratio": None,
        "ni_pp_ratio_note": "not yet available: Neural Illumination++ is a later issue",
        "table": table,
    }
