"""`cuboidmaps bench envmap`: cuboid map -> environment map speed on one core.

The bench cuboid is a thesis-like prediction: a medium room (4.5 x 4.5 x 3 m, Table 3.1 bins)
with six ambient values, a medium ceiling light and a large window-like light on the back wall;
each timed call renders from a new point on a path through the room (nothing is reused but the
per-resolution direction tables, which are the cache the renderer keeps). The renderer is numpy
ufuncs and numba-compiled loops (`cuboidmaps.cuboid_render_jit`; no BLAS, no OpenCV, no threads),
so it runs on one core; cpu_over_wall checks that (process CPU time / wall time while timing,
~1.0 on one core).

The process is pinned to one core (os.sched_setaffinity, the first core it may use; restored
after) for the whole run: `pinned_core` says which.

- envmap_128x256_ms (target <= 1), envmap_512x1024_ms (target <= 20): median wall ms per map
  of the two-light cuboid; five_light_128x256_ms / five_light_512x1024_ms the same for the
  five-light one; `targets_hold` is true only if all four hold. `_cpu_ms` beside them: the
  median process CPU time per map (robust when other processes share the core: report the
  wall figures from a run whose cpu_over_wall is about 1).
- the table adds an ambient-only cuboid and a five-light one (the thesis's worst case: a light on
  the ceiling and every wall).
- reference_128x256_ms: the brute-force `render_envmap_reference` (ray_box per pixel, one ray
  per pixel), for scale.
- jit_compile_s / jit_load_s: the first render_envmap call of a fresh process (the compiled
  loops built from nothing, then loaded from numba's on-disk cache), measured in child processes
  with a private cache folder; the timed calls above come after it (warm-up), so it is reported
  here and not inside any figure above.
- Neural Illumination++'s cost per query against the cuboid model's is a method-level figure:
  `cuboidmaps bench methods` reports it (`ni_pp_over_cuboid`), since the kernel imports no
  method; `ni_pp_ratio_note` says so.
"""
from __future__ import annotations

import time

import numpy as np

from .bench import timeit
from .cuboidmap import CuboidMap, render_envmap, render_envmap_reference


def bench_cuboid() -> CuboidMap:
    """The bench's cuboid, looking along +y into the room: what the thesis's classes medium
    size, ambients (dark, intermediate x 3, bright back, dark right), a medium bright ceiling
    light and a large intermediate back-wall light give with Table 3.1's values
    (labeling.classes_to_cuboid; written out here because the kernel never imports a stage)."""
    labels = {"width": 4.5, "depth": 4.5, "height": 3.0,
              "ambient": {"floor": 250.0, "ceiling": 1250.0, "front": 1250.0, "back": 3500.0, "left": 1250.0,
                          "right": 250.0},
              "lights": [{"face": "ceiling", "size": 0.175, "strength": 42500.0},
                         {"face": "back", "size": 0.925, "strength": 22000.0}]}
    return CuboidMap.from_labels(labels, view_dir=(0.0, 1.0), anchor=(0.0, 0.0, 0.0))


def five_light_cuboid() -> CuboidMap:
    """The worst case of the thesis's classes: a medium bright light on the ceiling and on all
    four walls, intermediate ambients (Table 3.1's values, as in `bench_cuboid`)."""
    faces = ("ceiling", "front", "back", "left", "right")
    labels = {"width": 4.5, "depth": 4.5, "height": 3.0, "ambient": {f: 1250.0 for f in ("floor",) + faces},
              "lights": [{"face": f, "size": 0.175 if f == "ceiling" else 0.5, "strength": 42500.0} for f in faces]}
    return CuboidMap.from_labels(labels, view_dir=(0.0, 1.0), anchor=(0.0, 0.0, 0.0))


def _points(cmap: CuboidMap, n: int = 64) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    a = np.array([-1.4, -0.9, -0.2])
    b = np.array([1.2, 1.1, 0.3])
    return cmap.to_world(a + t * (b - a))


def _cpu_median(fn, repeat: int) -> float:
    """Median process CPU time (s) per call: what a call costs on one core even when other
    processes take the core away now and then (wall time then over-counts)."""
    import statistics

    fn()
    ts = []
    for _ in range(repeat):
        c = time.process_time()
        fn()
        ts.append(time.process_time() - c)
    return statistics.median(ts)


def _cpu_ratio(fn, seconds: float = 0.3) -> float:
    w0, c0 = time.perf_counter(), time.process_time()
    while time.perf_counter() - w0 < seconds:
        fn()
    return (time.process_time() - c0) / (time.perf_counter() - w0)


def run(args) -> dict:
    import os

    before = os.sched_getaffinity(0)
    core = min(before)
    os.sched_setaffinity(0, {core})
    try:
        rep = _run(args)
    finally:
        os.sched_setaffinity(0, before)
    rep["pinned_core"] = core
    return rep


def _first_call_s(cache_dir: str) -> float:
    """Seconds of the first render_envmap call (128 x 256) in a fresh child process whose numba
    cache is cache_dir (pinned to this process's core, as the parent is)."""
    import os
    import subprocess
    import sys

    code = ("import time; from cuboidmaps.envmap_bench import bench_cuboid; "
            "from cuboidmaps.cuboidmap import render_envmap; m = bench_cuboid(); "
            "t = time.perf_counter(); render_envmap(m, (0.2, 0.3, 1.1), 128, 256); "
            "print(time.perf_counter() - t)")
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return float(done.stdout.strip().splitlines()[-1])


def _run(args) -> dict:
    import tempfile

    import cv2

    cv2.setNumThreads(1)  # imported with the kernel's geometry module; the renderer never calls it
    quick = getattr(args, "quick", False)
    cmap = bench_cuboid()
    pts = _points(cmap)
    k = {"i": 0}

    def at(h, w, fn=render_envmap, m=cmap, **kw):
        def call():
            k["i"] += 1
            return fn(m, pts[k["i"] % len(pts)], h, w, **kw)
        return call

    rep = 30 if quick else 300
    t_small = timeit(at(128, 256), repeat=rep, warmup=5)
    t_large = timeit(at(512, 1024), repeat=max(10, rep // 10), warmup=2)
    t_ref = timeit(at(128, 256, render_envmap_reference), repeat=max(3, rep // 60), warmup=1)
    t_small_ambient = timeit(at(128, 256, m=cmap.with_lights(())), repeat=rep, warmup=5)
    five = five_light_cuboid()
    t_small_5 = timeit(at(128, 256, m=five), repeat=rep, warmup=5)
    t_large_5 = timeit(at(512, 1024, m=five), repeat=max(10, rep // 10), warmup=2)
    cpu = _cpu_ratio(at(512, 1024), 0.2 if quick else 0.5)
    with tempfile.TemporaryDirectory(prefix="envmap-bench-numba-") as cache:
        jit_compile = _first_call_s(cache)
        jit_load = _first_call_s(cache)
    c_small = _cpu_median(at(128, 256), rep)
    c_large = _cpu_median(at(512, 1024), max(10, rep // 10))
    c_small_5 = _cpu_median(at(128, 256, m=five), rep)
    c_large_5 = _cpu_median(at(512, 1024, m=five), max(10, rep // 10))
    table = [
        {"case": "128x256", "impl": "render_envmap (2 lights)", "ms": t_small * 1e3},
        {"case": "128x256", "impl": "render_envmap (ambient only)", "ms": t_small_ambient * 1e3},
        {"case": "128x256", "impl": "render_envmap_reference (1 ray/px)", "ms": t_ref * 1e3},
        {"case": "128x256", "impl": "render_envmap (5 lights, worst case)", "ms": t_small_5 * 1e3},
        {"case": "512x1024", "impl": "render_envmap (2 lights)", "ms": t_large * 1e3},
        {"case": "512x1024", "impl": "render_envmap (5 lights, worst case)", "ms": t_large_5 * 1e3},
    ]
    return {
        "envmap_128x256_ms": t_small * 1e3,
        "envmap_128x256_ms_target": 1.0,
        "envmap_512x1024_ms": t_large * 1e3,
        "envmap_512x1024_ms_target": 20.0,
        "envmap_128x256_cpu_ms": c_small * 1e3,
        "envmap_512x1024_cpu_ms": c_large * 1e3,
        "five_light_128x256_ms": t_small_5 * 1e3,
        "five_light_512x1024_ms": t_large_5 * 1e3,
        "five_light_128x256_cpu_ms": c_small_5 * 1e3,
        "five_light_512x1024_cpu_ms": c_large_5 * 1e3,
        "targets_hold": bool(t_small <= 1e-3 and t_small_5 <= 1e-3 and t_large <= 20e-3 and t_large_5 <= 20e-3),
        "reference_128x256_ms": t_ref * 1e3,
        "speedup_vs_reference_128x256": t_ref / t_small,
        "cpu_over_wall": cpu,
        "jit_compile_s": jit_compile,
        "jit_load_s": jit_load,
        "ni_pp_ratio_note": "per query, NI++ against the cuboid model: `cuboidmaps bench methods` "
                            "(ni_pp_over_cuboid; the kernel imports no method)",
        "table": table,
    }
