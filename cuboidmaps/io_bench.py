"""`cuboidmaps bench io`: HDR read overhead and perspective-crop speed, side by side.

- exr_read_overhead: `hdrio.read_rgb` (full decode, layout checks, finite check) over a bare
  OpenEXR decode of the same 2048x1024 float32 RGB file (target <= 1.15).
- crop_speedup_vs_py360convert: a 256x256 90-degree crop from a 2048x1024 panorama, ours vs
  py360convert.e2p with the same rays (its fov adjusted for its pixel-centre spacing), over 64
  level views at different yaws, as model-input generation does (target >= 10). The cold figure
  is ours on a new pitch (the yaw-0 pixel map not yet cached). crop_max_abs_diff on a smooth
  image in [0, 1] (target <= 1e-3).
"""
from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import OpenEXR

from . import conventions as cv
from . import geometry, hdrio
from .bench import timeit


def smooth_panorama(height: int, width: int) -> np.ndarray:
    """(H, W, 3) float32 in [0, 1], smooth on the sphere (no seam), for crop comparisons."""
    d = cv.equirect_directions(height, width, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    img = np.stack([0.5 + 0.45 * x, 0.5 + 0.45 * y * z, 0.5 + 0.4 * np.sin(3 * z) * np.cos(2 * x)], axis=-1)
    return img.astype(np.float32)


def run(args) -> dict:
    quick = getattr(args, "quick", False)
    H, W = 1024, 2048
    rng = np.random.default_rng(0)
    hdr = (rng.random((H, W, 3), dtype=np.float32) * 3000.0).astype(np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pano.exr"
        hdrio.write_rgb(path, hdr)

        def bare():
            return OpenEXR.File(str(path)).parts[0].channels["RGB"].pixels

        def ours():
            return hdrio.read_rgb(path)

        rep = 5 if quick else 25
        t_bare = timeit(bare, repeat=rep)
        t_ours = timeit(ours, repeat=rep)
        t_bare2 = timeit(bare, repeat=rep)  # bracket ours: drift on a shared machine shows here
        t_bare = min(t_bare, t_bare2)

    import py360convert

    img = smooth_panorama(H, W)
    fov, size = math.pi / 2, 256
    yaws = np.linspace(-math.pi, math.pi, 64, endpoint=False) + 0.0137
    fov360 = cv.py360convert_fov(fov, size)
    max_diff = 0.0
    for yaw in yaws[:8]:
        for pitch in (0.0, 0.4, -1.2):
            a = geometry.perspective_crop(img, yaw, pitch, fov, size)
            u, v = cv.py360convert_view_angles(yaw, pitch)
            b = py360convert.e2p(img, fov360, u, v, (size, size))
            max_diff = max(max_diff, float(np.abs(a - b).max()))
    k = {"i": 0}

    def ours_crop():
        k["i"] += 1
        return geometry.perspective_crop(img, yaws[k["i"] % 64], 0.0, fov, size)

    def theirs_crop():
        k["i"] += 1
        u, v = cv.py360convert_view_angles(yaws[k["i"] % 64], 0.0)
        return py360convert.e2p(img, fov360, u, v, (size, size))

    pitches = iter(np.linspace(-0.3, 0.3, 10000))

    def ours_cold():
        return geometry.perspective_crop(img, 0.3, float(next(pitches)), fov, size)

    rep = 20 if quick else 200
    t_crop = timeit(ours_crop, repeat=rep)
    t_py = timeit(theirs_crop, repeat=max(5, rep // 10))
    t_cold = timeit(ours_cold, repeat=max(5, rep // 4))
    t_exact = timeit(lambda: geometry.perspective_crop(img, 0.3, 0.0, fov, size, exact=True), repeat=max(5, rep // 10))
    table = [
        {"case": "EXR read 2048x1024 RGB f32", "impl": "OpenEXR bare decode", "ms": t_bare * 1e3},
        {"case": "EXR read 2048x1024 RGB f32", "impl": "cuboidmaps read_rgb (validated)", "ms": t_ours * 1e3},
        {"case": "crop 256x256 fov 90", "impl": "py360convert.e2p", "ms": t_py * 1e3},
        {"case": "crop 256x256 fov 90", "impl": "cuboidmaps (pitch map cached)", "ms": t_crop * 1e3},
        {"case": "crop 256x256 fov 90", "impl": "cuboidmaps (cold, new pitch)", "ms": t_cold * 1e3},
        {"case": "crop 256x256 fov 90", "impl": "cuboidmaps exact=True", "ms": t_exact * 1e3},
    ]
    return {
        "exr_read_overhead": t_ours / t_bare,
        "exr_read_overhead_target": 1.15,
        "crop_speedup_vs_py360convert": t_py / t_crop,
        "crop_speedup_vs_py360convert_cold": t_py / t_cold,
        "crop_speedup_target": 10.0,
        "crop_max_abs_diff": max_diff,
        "crop_max_abs_diff_target": 1e-3,
        "table": table,
    }
