"""The whole-label figures of `cuboidmaps bench label`: an 8192x4096 home labelled end to end by
the label stage's own per-home job, and throughput against the number of homes.

- label_8k_s (target <= 3, per panorama) and label_peak_rss_gb (target <= 3, the whole
  labelling): a child process runs `label.label_home` (the job `cuboidmaps label` maps over
  homes: EXR reads, floor fusion and the plan's alignment, the height fit, segmentation with the
  measured heights, face masks, lights per face fused over the room's panoramas, emitters,
  ambient, light geometry, the mask, legend and overlay files, labels.json) on a one-room home
  with BENCH_PANOS panoramas at 8192x4096. The room is 6 x 4.5 x 2.8 m with a window; each
  panorama is the light-detection bench's (lights, windows, highlights) over the exact depth of
  the room seen from its camera. label_8k_s = the job's wall time / panoramas (best of 3 runs,
  the child on all the process's cores: EXRs decoded on them); label_8k_pinned_s the
  same with the child pinned to one core (as `taskset -c 0`), run alternately with the unpinned
  ones so both see the same load (label_load_average: before and after); label_home_s the whole;
  label_cpu_per_panorama_s the child's CPU seconds per panorama (imports included; what a shared
  machine inflates least); peak RSS is the children's largest, each over its whole life.
- label_throughput: `label_dataset` on 1, 2 and 4 analytic homes (two rooms each, 1024x512),
  seconds per home, and `label_linearity` = (time for 4 homes / 4) / (time for 1 home): 1.0 is
  linear (no work grows with the dataset but the split and bins, which are small).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import hdrio, schema

#: The bench home's cameras: (position, yaw) in the room.
BENCH_CAMERAS = {"k0": ((2.2, 1.9, 1.5), 0.4), "k1": ((4.1, 2.9, 1.4), 2.2)}
BENCH_PANOS = len(BENCH_CAMERAS)
ROOM = {"format_version": cv.FORMAT_VERSION, "home_id": "bench",
        "panoramas": [{"id": k, "floor": "f0", "room": "r0"} for k in BENCH_CAMERAS],
        "floors": [{"id": "f0", "rooms": [{"id": "r0", "kind": "room", "polygon": [[0, 0], [6, 0], [6, 4.5], [0, 4.5], [0, 0]],
                                           "floor_z": 0.0, "ceiling_z": 2.8}],
                    "passageways": [], "windows": [{"id": "w0", "room": "r0", "segment": [[1.5, 0], [3.5, 0]],
                                                    "sill_z": 0.9, "head_z": 2.1}]}]}

_CHILD = r"""
import json, os, resource, sys, time
if sys.argv[3] == "pinned":  # one core, as `taskset -c N`: label_home then runs on one thread
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
from cuboidmaps.labeling import label as lb
t0 = time.perf_counter()
res = lb.label_home(sys.argv[1], "bench", sys.argv[2])
dt = time.perf_counter() - t0
use = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"seconds": dt, "peak_kb": use.ru_maxrss, "cpu_s": use.ru_utime + use.ru_stime,
                  "lights": {f: (v["light"] or {}).get("count") for f, v in res["rooms"]["r0"]["faces"].items()},
                  "problems": len(res["problems"])}))
"""


def write_bench_home(root: Path, h: int, w: int) -> Path:
    """The bench dataset under `root` (dataset.json, homes/bench/...): ROOM with BENCH_CAMERAS'
    panoramas at h x w: the light bench's panorama (seeded per camera) over the room's exact
    depth (segmentation's model distance). Returns root."""
    from cuboidmaps.testing import dataset_meta_json

    from . import label_bench
    from .segmentation import segment_panorama

    schema.write_json(root / schema.DATASET_JSON, dataset_meta_json("bench"))
    hd = root / schema.HOMES_DIR / "bench"
    schema.write_json(hd / schema.HOME_JSON, ROOM)
    home, _ = schema.parse_home(ROOM, "home.json")
    for k, (pos, yaw) in sorted(BENCH_CAMERAS.items()):
        pose = cv.pose_from_position_yaw(pos, yaw)
        pd = hd / schema.PANOS_DIR / k
        depth = segment_panorama(home, "r0", np.full((h, w), np.inf, np.float32), pose).model_distance
        hdrio.write_depth(pd / schema.DEPTH_EXR, depth)
        del depth
        hdrio.write_rgb(pd / schema.RGB_EXR, label_bench.synthetic_panorama(h, w, seed=int(k[1:])))
        schema.write_json(pd / schema.POSE_JSON, schema.pose_json(pose))
    return root


def whole_label(quick: bool = False) -> dict:
    """The whole-label figures (module doc): each child run unpinned (the process's cores, as
    `cuboidmaps label` runs) and pinned to one core, alternately (the same load for both), best
    of 3 each; the load average before and after."""
    h, w = (1024, 2048) if quick else (4096, 8192)
    load = [round(os.getloadavg()[0], 2)]
    with tempfile.TemporaryDirectory() as tmp:
        root = write_bench_home(Path(tmp) / "ds", h, w)
        runs = {"unpinned": [], "pinned": []}
        for i in range(1 if quick else 3):
            for mode, got in runs.items():
                r = subprocess.run([sys.executable, "-c", _CHILD, str(root), str(Path(tmp) / f"out-{mode}{i}"), mode],
                                   capture_output=True, text=True, timeout=900, env=dict(os.environ))
                if r.returncode != 0:
                    raise RuntimeError(f"label bench child failed: {r.stderr[-2000:]}")
                got.append(json.loads(r.stdout.strip().splitlines()[-1]))
    load.append(round(os.getloadavg()[0], 2))
    best = min(runs["unpinned"], key=lambda x: x["seconds"])
    pinned = min(runs["pinned"], key=lambda x: x["seconds"])
    key = "label_8k_s" if not quick else "label_s"
    return {key: best["seconds"] / BENCH_PANOS, "label_target_s": 3.0, "label_home_s": best["seconds"],
            f"{key[:-2]}_pinned_s": pinned["seconds"] / BENCH_PANOS,
            # CPU seconds of the child (imports included) per panorama: what a shared machine
            # inflates least (wall time there waits for the other jobs' cores)
            "label_cpu_per_panorama_s": best["cpu_s"] / BENCH_PANOS,
            "label_pinned_cpu_per_panorama_s": pinned["cpu_s"] / BENCH_PANOS,
            "label_runs_s": {m: [round(x["seconds"], 2) for x in v] for m, v in runs.items()},
            "label_load_average": load, "label_cores": len(os.sched_getaffinity(0)),
            "label_panoramas": BENCH_PANOS,
            "label_peak_rss_gb": max(x["peak_kb"] for v in runs.values() for x in v) / 2**20,
            "label_peak_rss_target_gb": 3.0, "label_lights_per_face": best["lights"], "label_size": f"{w}x{h}"}


def throughput(quick: bool = False) -> dict:
    from cuboidmaps.testing import make_tiny_dataset

    from .label_stage import label_dataset

    h = 128 if quick else 512
    rows = []
    for n in (1, 2, 4):
        with tempfile.TemporaryDirectory() as tmp:
            root = make_tiny_dataset(Path(tmp) / "ds", height=h, width=2 * h, homes=n)
            t = time.perf_counter()
            label_dataset(root, progress=False)
            dt = time.perf_counter() - t
        rows.append({"homes": n, "s": dt, "s_per_home": dt / n})
    return {"label_throughput": rows, "label_linearity": rows[-1]["s_per_home"] / rows[0]["s_per_home"],
            "label_throughput_size": f"{2 * h}x{h}"}
