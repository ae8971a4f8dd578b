"""`cuboidmaps bench render`: what an insertion render costs and what fewer samples cost in
accuracy.

The map: an analytic box room (cuboidmaps.testing: a ceiling panel and a wall lamp, stored units
like a synthetic dataset's), seen from a camera 2 m away looking down at the object on the
floor, 160 x 120. Per object and sample count (with and without the denoiser) one render; the
error is the relative RMSE of the composite against a reference of the same object at
REFERENCE_SAMPLES (no denoiser), on the object's pixels and on the whole image. Throughput: the
demo's shape, 8 maps (8 methods) of one query per object in one batch on the local executor
with 2 workers: renders per second including the Blender children's start.
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from cuboidmaps import geometry, hdrio, insertion
from cuboidmaps.testing import TINY_CAMERAS, TINY_HOME, TINY_LIGHTS, TINY_OPENINGS, box_panorama

from .harness import render_insertions

REFERENCE_SAMPLES = 512
SAMPLES = (8, 16, 32, 64)
SIZE = (160, 120)


def _scene(tmp: Path) -> tuple[str, str, dict, list[float]]:
    """(map path, background path, camera, point): room r0 of the analytic home, the object on
    its floor at the camera's position, the map in the room's stored units."""
    room = TINY_HOME["floors"][0]["rooms"][0]
    poly = np.asarray(room["polygon"], dtype=float)
    lo = [poly[:, 0].min(), poly[:, 1].min(), room["floor_z"]]
    hi = [poly[:, 0].max(), poly[:, 1].max(), room["ceiling_z"]]
    pos, _ = TINY_CAMERAS["k0"]
    point = [pos[0] + 0.6, pos[1], room["floor_z"] + 0.15]
    pose = np.eye(4)
    pose[:3, 3] = point
    rgb, _ = box_panorama(lo, hi, pose, 128, 256, openings=TINY_OPENINGS["r0"], lights=TINY_LIGHTS["r0"])
    env = str(hdrio.write_rgb(tmp / "map.exr", (rgb * 1000.0).astype(np.float32)))
    cam_pos = [point[0] - 1.4, point[1] - 0.6, 1.2]
    v = np.asarray(point) - np.asarray(cam_pos)
    cam = {"position": cam_pos, "yaw": math.atan2(v[1], v[0]), "pitch": math.atan2(v[2], math.hypot(v[0], v[1])),
           "fov": 1.0}
    bg = geometry.perspective_crop(rgb * 1000.0, cam["yaw"], cam["pitch"], cam["fov"], SIZE[1], SIZE[0])
    return env, str(hdrio.write_rgb(tmp / "bg.exr", bg)), cam, point


def _rel_rmse(a: np.ndarray, b: np.ndarray, m: np.ndarray | None = None) -> float:
    if m is not None:
        a, b = a[m], b[m]
    return float(np.sqrt(np.mean((a - b) ** 2)) / max(float(np.sqrt(np.mean(b ** 2))), 1e-12))


def run(args) -> dict:
    quick = bool(getattr(args, "quick", False))
    objects = ["diffuse-sphere"] if quick else list(insertion.OBJECTS)
    samples = (8, 32) if quick else SAMPLES
    ref_spp = 128 if quick else REFERENCE_SAMPLES
    rows = []
    with tempfile.TemporaryDirectory(prefix="cuboidmaps-bench-render-") as tmp:
        tmp = Path(tmp)
        env, bg, cam, point = _scene(tmp)
        base = {"envmap": env, "point": point, "radius": 0.15, "floor_z": 0.0, "camera": cam, "background": bg,
                "width": SIZE[0], "height": SIZE[1], "hdr_scale": 1000.0}
        jobs = []
        for obj in objects:
            jobs.append({**base, "id": f"{obj}-ref", "object": obj, "samples": ref_spp, "denoise": False})
            for spp in samples:
                for dn in (False, True):
                    jobs.append({**base, "id": f"{obj}-{spp}-{'dn' if dn else 'raw'}", "object": obj, "samples": spp,
                                 "denoise": dn})
        res = {r["id"]: r for r in render_insertions(jobs, tmp / "acc", executor="serial", workers=2, progress=False)}
        for obj in objects:
            ref = hdrio.read_rgb(res[f"{obj}-ref"]["composite"])
            mask = cv2.imread(res[f"{obj}-ref"]["mask"], cv2.IMREAD_UNCHANGED) > 127
            for spp in samples:
                for dn in (False, True):
                    r = res[f"{obj}-{spp}-{'dn' if dn else 'raw'}"]
                    c = hdrio.read_rgb(r["composite"])
                    rows.append({"object": obj, "samples": spp, "denoise": dn, "seconds_2_threads": r["seconds"],
                                 "object_rel_rmse": _rel_rmse(c, ref, mask), "image_rel_rmse": _rel_rmse(c, ref)})
            rows.append({"object": obj, "samples": ref_spp, "denoise": False,
                         "seconds_2_threads": res[f"{obj}-ref"]["seconds"], "object_rel_rmse": 0.0,
                         "image_rel_rmse": 0.0})
        # throughput in the demo's shape: 8 maps of one query per object, 32 spp, 2 workers
        maps = []
        for k in range(8):
            p = tmp / f"map{k}.exr"
            hdrio.write_rgb(p, hdrio.read_rgb(env) * np.float32(0.6 + 0.1 * k))
            maps.append(str(p))
        tjobs = [{**base, "id": f"{obj}-m{k}", "object": obj, "envmap": m, "samples": 32}
                 for obj in objects for k, m in enumerate(maps)]
        t = time.perf_counter()
        tres = render_insertions(tjobs, tmp / "thr", executor="local", workers=2, progress=False)
        wall = time.perf_counter() - t
    per_render = [r["seconds"] for r in tres]
    return {
        "table": rows,
        "reference_samples": ref_spp, "size": list(SIZE),
        "throughput_renders": len(tjobs),
        "throughput_wall_seconds": round(wall, 2),
        "renders_per_second_2_workers": round(len(tjobs) / wall, 3),
        "median_render_seconds_1_thread": round(float(np.median(per_render)), 3),
        "note": "seconds are wall time on a shared machine; throughput includes each Blender child's start",
    }
