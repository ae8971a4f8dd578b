"""The whole-label figures of `cuboidmaps bench label`: one 8192x4096 panorama labelled end to
end, and throughput against the number of homes.

- label_8k_s (target <= 3) and label_peak_rss_gb (target <= 3): a child process reads an 8K
  rgb.exr and depth.exr, segments the panorama with its room's plan, builds the six face masks,
  detects lights and ambient on each face and measures each light on its face plane — what
  `label_home` does per panorama. The panorama is the light-detection bench's (lights, windows,
  highlights) over the exact depth of a 6 x 4.5 x 2.8 m room seen from (2.2, 1.9, 1.5). Time is
  from the files being read to the face summaries; peak RSS is the child's whole life.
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

ROOM = {"format_version": 1, "home_id": "bench", "panoramas": [{"id": "k0", "floor": "f0", "room": "r0"}],
        "floors": [{"id": "f0", "rooms": [{"id": "r0", "kind": "room", "polygon": [[0, 0], [6, 0], [6, 4.5], [0, 4.5], [0, 0]],
                                           "floor_z": 0.0, "ceiling_z": 2.8}],
                    "passageways": [], "windows": [{"id": "w0", "room": "r0", "segment": [[1.5, 0], [3.5, 0]],
                                                    "sill_z": 0.9, "head_z": 2.1}]}]}
POSE = cv.pose_from_position_yaw((2.2, 1.9, 1.5), 0.4)

_CHILD = r"""
import json, resource, sys, time
import numpy as np
from cuboidmaps import hdrio, schema
from cuboidmaps.labeling import cuboids as cb, label as lb, lights as lt, segmentation as sg
home, _ = schema.parse_home(json.loads(sys.argv[3]), "home.json")
pose = np.asarray(json.loads(sys.argv[4]))
t0 = time.perf_counter()
rgb = hdrio.read_rgb(sys.argv[1], allow_nonfinite=True)
depth = hdrio.read_depth(sys.argv[2], allow_nonfinite=True)
t_read = time.perf_counter() - t0
t = time.perf_counter()
room = home.rooms()["r0"]
cuboid = cb.plan_cuboid(room)
seg = sg.segment_panorama(home, "r0", depth, pose)
t_seg = time.perf_counter() - t
masks = lb.face_masks(seg, room, cuboid)
prep = lt.prepare(rgb)
dets = lt.detect_faces(prep, masks, schema.THESIS_THRESHOLDS)
summ = {f: lt.face_summary(d) for f, d in dets.items()}
geo = {f: lb.light_geometry(d, cuboid, f, pose) for f, d in dets.items() if f in lb.LIT_FACES}
dt = time.perf_counter() - t
print(json.dumps({"seconds": dt, "segment_s": t_seg, "read_s": t_read,
                  "peak_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "lights": {f: s["count"] for f, s in summ.items()}}))
"""


def _bench_panorama(h: int, w: int):
    from . import label_bench
    from .segmentation import segment_panorama

    home, _ = schema.parse_home(ROOM, "home.json")
    rgb = label_bench.synthetic_panorama(h, w, seed=0)
    seg = segment_panorama(home, "r0", np.full((h, w), np.inf, np.float32), POSE)
    return rgb, seg.model_distance  # exact depth of the room's own surfaces


def whole_label(quick: bool = False) -> dict:
    h, w = (1024, 2048) if quick else (4096, 8192)
    rgb, depth = _bench_panorama(h, w)
    with tempfile.TemporaryDirectory() as tmp:
        rp, dp = Path(tmp) / "rgb.exr", Path(tmp) / "depth.exr"
        hdrio.write_rgb(rp, rgb)
        hdrio.write_depth(dp, depth)
        del rgb, depth
        runs = []
        for _ in range(1 if quick else 3):
            r = subprocess.run([sys.executable, "-c", _CHILD, str(rp), str(dp), json.dumps(ROOM), json.dumps(POSE.tolist())],
                               capture_output=True, text=True, timeout=900, env=dict(os.environ))
            if r.returncode != 0:
                raise RuntimeError(f"label bench child failed: {r.stderr[-2000:]}")
            runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    best = min(runs, key=lambda x: x["seconds"])
    key = "label_8k_s" if not quick else "label_s"
    return {key: best["seconds"], "label_target_s": 3.0, "label_segment_s": best["segment_s"],
            "label_read_s": best["read_s"], "label_peak_rss_gb": max(x["peak_kb"] for x in runs) / 2**20,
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
