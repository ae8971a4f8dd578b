"""`cuboidmaps bench warp --dataset DATASET [--pairs DIR] [--json] [--quick]`: the NI++ warp's
fidelity with true depth and its cost against mesh resolution, beside a point-splat warp.

For every pair (with --quick, every sixth), the source panorama is warped to its destination
panorama's camera centre, where the true map is that panorama itself (world-aligned,
`queries.dest_pano_envmap`, at the method's 128 x 256 output). Per warp variant (the mesh at
16 x 32 .. 128 x 256 vertices, the 64 x 128 mesh without cleaning, the naive point splat):
- coverage: the solid-angle fraction of the sphere the warp covers, mean over queries;
- median_rel_error and p90_rel_error over every covered pixel of every query, the pixel's
  relative error |warp - true| / true (means over RGB); bad_fraction: covered pixels off by more
  than 50 % (smearing or see-through, not noise);
- build_ms: median time to build (and clean) the mesh of one source panorama; warp_ms: median
  time of one query's z-buffer and colour lookup (a pair's queries share the source's mesh);
  each as wall time and as this process's CPU time (`*_cpu_ms`, single-threaded numpy: on a
  shared machine the wall time also holds the other processes' turns).
The truth is a 16-sample Cycles render, so a few percent of per-pixel noise is the floor; the
source's own view of a glossy surface differs from the destination's, the rest of the floor.
"""
from __future__ import annotations

import statistics
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cuboidmaps.errors import UsageError

from ..queries import dest_pano_envmap, training_queries
from . import method as nim
from . import warp as wp

H, W = nim.OUTPUT
MESH_ROWS = (16, 32, 64, 128)
BAD = 0.5


def _variants():
    out = [(f"mesh {r}x{2 * r}", r, wp.MeshOptions(rows=r, cols=2 * r)) for r in MESH_ROWS]
    out.append(("mesh 64x128 uncleaned", 64, wp.MeshOptions(rows=64, cols=128, clean=False)))
    out.append(("splat", None, None))
    return out


@contextmanager
def _timed(stats: dict, key: str):
    """Appends the block's wall seconds to stats[key] and its CPU seconds to stats[key_cpu]."""
    wall, cpu = time.perf_counter(), time.process_time()
    yield
    stats[key].append(time.perf_counter() - wall)
    stats[f"{key}_cpu"].append(time.process_time() - cpu)


def run(args) -> dict:
    dataset = getattr(args, "dataset", None)
    if not dataset:
        raise UsageError(None, "--dataset", "the warp bench reads a rendered dataset: cuboidmaps bench warp "
                                            "--dataset DATASET [--pairs DIR] (e.g. a demo output's dataset/ "
                                            "and pairs/)")
    dataset = Path(dataset)
    pairs = Path(getattr(args, "pairs", None) or dataset / "derived" / "pairs")
    quick = bool(getattr(args, "quick", False))
    queries = training_queries(dataset, pairs, "train") + training_queries(dataset, pairs, "test")
    queries = sorted(queries, key=lambda q: q.query_id)[::6 if quick else 1]
    if not queries:
        raise UsageError(pairs, "pairs", "no pairs to warp")
    stats = {name: {"err": [], "cov": [], "build": [], "warp": [], "build_cpu": [], "warp_cpu": []}
             for name, _, _ in _variants()}
    for q in tqdm(queries, desc="bench warp", unit="query", file=sys.stderr):
        truth = dest_pano_envmap(q, H, W)
        colours = nim.colour_source(q.panorama)
        depth, pose, point = q.depth, q.pose, q.point_array
        for name, _, opts in _variants():
            s = stats[name]
            if opts is None:
                with _timed(s, "warp"):
                    w = wp.splat(colours, depth, pose, point, H, W)
            else:
                with _timed(s, "build"):
                    mesh = wp.build_mesh(depth, pose, opts)
                with _timed(s, "warp"):
                    w = wp.mesh_warp(mesh, colours, pose, point, H, W)
            s["cov"].append(w.coverage())
            tm = truth[w.mask]
            err = np.abs(w.rgb[w.mask] - tm).mean(axis=-1) / np.maximum(tm.mean(axis=-1), 1e-6)
            s["err"].append(err.astype(np.float32))
    rows = []
    for name, rows_, _ in _variants():
        s = stats[name]
        err = np.concatenate(s["err"]) if s["err"] else np.zeros(0, np.float32)
        rows.append({"warp": name, "mesh_rows": rows_ or "",
                     "coverage": round(float(np.mean(s["cov"])), 4),
                     "median_rel_error": round(float(np.median(err)), 4) if len(err) else float("nan"),
                     "p90_rel_error": round(float(np.percentile(err, 90)), 4) if len(err) else float("nan"),
                     "bad_fraction": round(float((err > BAD).mean()), 4) if len(err) else float("nan"),
                     **{f"{k}_ms": round(1000 * statistics.median(s[k]), 2) if s[k] else ""
                        for k in ("build", "warp", "build_cpu", "warp_cpu")}})
    by = {r["warp"]: r for r in rows}
    default = by["mesh 64x128"]
    return {"table": rows, "queries": len(queries), "output": [H, W],
            "mesh_coverage": default["coverage"], "splat_coverage": by["splat"]["coverage"],
            "mesh_median_rel_error": default["median_rel_error"],
            "splat_median_rel_error": by["splat"]["median_rel_error"],
            "mesh_ms_per_query": round(default["build_ms"] + default["warp_ms"], 2),
            "mesh_cpu_ms_per_query": round(default["build_cpu_ms"] + default["warp_cpu_ms"], 2),
            "splat_cpu_ms_per_query": by["splat"]["warp_cpu_ms"],
            "dataset": str(dataset), "quick": quick,
            "note": "source warped to its destination panorama's centre, compared with that panorama where the "
                    "warp covers; build_ms per source (shared by its queries), warp_ms per query"}
