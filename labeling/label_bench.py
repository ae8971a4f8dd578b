"""`cuboidmaps bench label`: light detection on a synthetic 8192x4096 HDR panorama.

Figures (docs/labels.md): emitter_detection_8k_s (lights.detect_emitters from the raw panorama,
median wall seconds, target <= 0.5; emitter_detection_8k_cpu_s the median CPU seconds of the
same calls, which moves far less with a shared machine's load), emitter_detection_prepared_s (on
a prepared panorama, as labelling runs it after the rule's preparation), emitter_resolution (the
8K panorama box-filtered to 1K, 2K, 4K: count, direction and energy-share differences, per
emitter with its rim share); light_detection_8k_s (the thesis rule's fast detection, median of
several runs, target <= 0.5), light_speedup_vs_reference (the reference's single run over the
fast median, same panorama, same process, target >= 20) with identical_masks (every candidate,
light or rejected, pixel for pixel), and peak_rss_gb (target <= 3): the peak resident memory of
a child process that reads the panorama from an EXR with hdrio.read_rgb and runs the fast
detection, as `cuboidmaps lights` does (the parent's own peak holds the generator and both
detections).

The whole-label figures (label_8k_s, its peak RSS, throughput against the number of homes) are
measured by labeling/label_pipeline_bench.py in the same run.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from cuboidmaps.bench import timeit
from cuboidmaps.schema import THESIS_THRESHOLDS

from . import lights as L

#: The bench panorama's lights: (x0, y0, width, height) at 8192x4096 (scaled for other sizes),
#: scalar strength, RGB tint. Two windows (daylight, bluish; one across the seam) and a ceiling
#: light near the zenith (stretched by the equirect) hold more than 1.5 % of the panorama and
#: are lights; two small ceiling lights (warm), a wall lamp near the thesis's lowest strength
#: bin and a few highlights are candidates that are not (the whole panorama is the region).
BENCH_LIGHTS = (
    ((1500, 1450, 820, 700), 22000.0, (0.92, 1.0, 1.10)),
    ((7800, 1550, 780, 700), 30000.0, (0.95, 1.0, 1.05)),
    ((5600, 40, 2000, 270), 38000.0, (1.0, 1.0, 0.97)),
    ((3000, 700, 250, 120), 45000.0, (1.10, 1.0, 0.82)),
    ((5200, 760, 200, 100), 42000.0, (1.08, 1.0, 0.85)),
    ((4300, 1900, 110, 130), 14500.0, (1.15, 1.0, 0.75)),
    ((2600, 2500, 6, 5), 18000.0, (1.0, 1.0, 1.0)),
    ((5600, 2700, 4, 4), 25000.0, (1.0, 1.0, 1.0)),
    ((900, 2900, 8, 3), 16500.0, (1.0, 1.0, 1.0)),
)


def synthetic_panorama(height: int = 4096, width: int = 8192, seed: int = 0) -> np.ndarray:
    """A plausible HDR equirect panorama: (H, W, 3) float32 in the thesis's HDR units.

    Ambient: a smooth random field, brighter towards the ceiling, 250..3500, slightly tinted;
    lights (BENCH_LIGHTS, scaled to the size): plateaus 8 % brighter at the centre than at the
    edges, with soft edges (Gaussian, 3 px at 8K) and a faint glow; multiplicative noise (3 %).
    Same seed, same pixels.
    """
    rng = np.random.default_rng(seed)
    sy, sx = height / 4096, width / 8192
    coarse = rng.random((24, 48)).astype(np.float32)
    coarse = ndimage.gaussian_filter(coarse, 2.0, mode=("nearest", "wrap"))  # no seam in the ambient
    coarse = (coarse - coarse.min()) / max(float(np.ptp(coarse)), 1e-6)
    lat = np.linspace(1.0, 0.0, 24, dtype=np.float32)[:, None]
    coarse = np.clip(0.65 * coarse + 0.35 * lat, 0, 1)
    amb = cv2.resize(250.0 + 3250.0 * coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    amb = np.clip(amb, 250.0, 3500.0).astype(np.float32)
    light = np.zeros((height, width), np.float32)
    tint = np.ones((height, width, 3), np.float32)
    sigma = max(0.6, 3.0 * sx)
    for (x0, y0, w, h), strength, col in BENCH_LIGHTS:
        x0, y0 = int(round(x0 * sx)), int(round(y0 * sy))
        w, h = max(2, int(round(w * sx))), max(2, int(round(h * sy)))
        pad = int(6 * sigma) + 2
        ys = np.arange(max(0, y0 - pad), min(height, y0 + h + pad))
        xs = np.mod(np.arange(x0 - pad, x0 + w + pad), width)
        box = np.zeros((ys.size, xs.size), np.float32)
        by = 1.0 - np.abs(np.linspace(-1.0, 1.0, h, dtype=np.float32))
        bx = 1.0 - np.abs(np.linspace(-1.0, 1.0, w, dtype=np.float32))
        box[y0 - ys[0]: y0 - ys[0] + h, pad: pad + w] = 1.0 + 0.08 * np.minimum(by[:, None], bx[None, :])
        soft = cv2.GaussianBlur(box, (0, 0), sigma)
        glow = cv2.GaussianBlur(np.minimum(box, 1.0), (0, 0), 4 * sigma) * 0.08
        patch = strength * np.maximum(soft, glow)
        light[np.ix_(ys, xs)] = np.maximum(light[np.ix_(ys, xs)], patch)
        sub = tint[np.ix_(ys, xs)]
        sub[soft > 0.02] = np.array(col, np.float32)
        tint[np.ix_(ys, xs)] = sub
    scalar = np.maximum(amb, light)
    del amb, light
    scalar *= 1.0 + 0.03 * rng.standard_normal((height, width), dtype=np.float32)
    np.maximum(scalar, 0, out=scalar)
    base = np.array([1.02, 1.0, 0.95], np.float32)
    rgb = tint
    rgb *= base
    w = np.array(L.LUMINANCE_WEIGHTS, np.float32)
    norm = rgb @ w  # keep the scalar (luminance) as designed whatever the tint
    rgb *= (scalar / norm)[..., None]
    return rgb


_CHILD = r"""
import json, resource, sys, time
from cuboidmaps import hdrio
from cuboidmaps.labeling import lights as L
rgb = hdrio.read_rgb(sys.argv[1], allow_nonfinite=True)
after_read = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
det = L.detect_lights(rgb, None, L.get_profile(sys.argv[2]))
dt = time.perf_counter() - t
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"peak_kb": peak, "after_read_kb": after_read, "lights": len(det.lights), "seconds": dt}))
"""


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b), -1.0, 1.0))))


def emitter_resolution(full: "L.EmitterDetection", rgb: np.ndarray, widths) -> list[dict]:
    """The bench panorama at lower resolutions, each the same scene: `rgb` (the full-size
    panorama) averaged over blocks of pixels (cv2.INTER_AREA), i.e. rendered with bigger pixels
    (a box filter; drawing the scene again at each width would change it: its soft edges are
    clamped to 0.6 px). Its emitters against those of `full`, each paired with the nearest in
    direction. Per width: emitters found, whether the count matches, the largest direction
    difference (degrees) and relative energy-share difference over all emitters, and per
    emitter (share at full size, relative difference, pixels and rim share at this width)."""
    out = []
    for w in widths:
        d = L.detect_emitters(cv2.resize(rgb, (w, w // 2), interpolation=cv2.INTER_AREA))
        dirs, rel, per = [], [], []
        for e in full.emitters:
            b = min(d.emitters, key=lambda f: _angle_deg(e.direction, f.direction), default=None)
            if b is None:
                continue
            dirs.append(_angle_deg(e.direction, b.direction))
            rel.append(abs(b.energy_share - e.energy_share) / e.energy_share)
            per.append({"share": round(e.energy_share, 6), "rel_diff": round(rel[-1], 6), "pixels": b.pixels,
                        "rim_share": round(b.rim_share, 6)})
        out.append({"width": w, "emitters": len(d.emitters), "same_count": len(d.emitters) == len(full.emitters),
                    "max_direction_diff_deg": max(dirs, default=None), "max_energy_rel_diff": max(rel, default=None),
                    "per_emitter": per})
    return out


def _cpu_median(fn, repeat: int) -> float:
    """Median CPU seconds of this process (all its threads) over `repeat` calls of fn: on a
    shared machine it moves far less with the load than the wall time beside it."""
    out = []
    for _ in range(repeat):
        t = time.process_time()
        fn()
        out.append(time.process_time() - t)
    return float(np.median(out))


def _child_rss(rgb: np.ndarray, profile: str) -> dict:
    from cuboidmaps import hdrio

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pano.exr"
        hdrio.write_exr(path, {"RGB": rgb}, compression="none")
        env = dict(os.environ)
        r = subprocess.run([sys.executable, "-c", _CHILD, str(path), profile], capture_output=True, text=True,
                           env=env, timeout=900)
    if r.returncode != 0:
        raise RuntimeError(f"peak-RSS child failed: {r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def run(args) -> dict:
    quick = getattr(args, "quick", False)
    h, w = (1024, 2048) if quick else (4096, 8192)
    th = THESIS_THRESHOLDS
    t0 = time.perf_counter()
    rgb = synthetic_panorama(h, w, seed=0)
    t_gen = time.perf_counter() - t0
    fast = L.detect_lights(rgb, None, th, method="fast")
    t_fast = timeit(lambda: L.detect_lights(rgb, None, th, method="fast"), repeat=3 if quick else 7, warmup=1)
    t = time.perf_counter()
    ref = L.detect_lights(rgb, None, th, method="reference")
    t_ref = time.perf_counter() - t
    t_fast2 = timeit(lambda: L.detect_lights(rgb, None, th, method="fast"), repeat=3 if quick else 7, warmup=0)
    t_fast = min(t_fast, t_fast2)  # bracket the reference: drift on a shared machine shows here
    same = L.same_candidates(fast, ref)
    emitters = L.detect_emitters(rgb)
    t_emit = timeit(lambda: L.detect_emitters(rgb), repeat=3 if quick else 5, warmup=0)
    cpu_emit = _cpu_median(lambda: L.detect_emitters(rgb), repeat=3 if quick else 5)
    prepared = L.prepare(rgb)
    t_emit_prep = timeit(lambda: L.detect_emitters(prepared), repeat=3 if quick else 5, warmup=1)
    resolution = emitter_resolution(emitters, rgb, (512, 1024) if quick else (1024, 2048, 4096))
    child = _child_rss(rgb, th.name)
    size = f"{w}x{h}"
    table = [
        {"case": f"lights {size}", "impl": "reference (thesis text)", "s": t_ref,
         "lights": len(ref.lights), "rejected": len(ref.rejected)},
        {"case": f"lights {size}", "impl": "fast", "s": t_fast,
         "lights": len(fast.lights), "rejected": len(fast.rejected)},
        {"case": f"lights {size}", "impl": "fast, child after EXR read", "s": child["seconds"],
         "lights": child["lights"], "rejected": ""},
    ]
    key = "light_detection_8k_s" if not quick else "light_detection_s"
    from .label_pipeline_bench import throughput, whole_label

    whole = whole_label(quick)
    thr = throughput(quick)
    table.append({"case": f"label {whole['label_size']}", "impl": "label_home per panorama, all cores",
                  "s": whole["label_8k_s" if not quick else "label_s"], "lights": "", "rejected": ""})
    table.append({"case": f"label {whole['label_size']}", "impl": "label_home per panorama, one core",
                  "s": whole["label_8k_pinned_s" if not quick else "label_pinned_s"], "lights": "", "rejected": ""})
    for r in thr["label_throughput"]:
        table.append({"case": f"label_dataset {r['homes']} homes {thr['label_throughput_size']}",
                      "impl": "serial", "s": r["s"], "lights": "", "rejected": ""})
    return {
        **whole, **thr,
        "panorama": f"synthetic {size} RGB float32 (labeling/label_bench.py, seed 0)",
        "quick": bool(quick),
        key: t_fast,
        "light_detection_target_s": 0.5,
        ("emitter_detection_8k_s" if not quick else "emitter_detection_s"): t_emit,
        ("emitter_detection_8k_cpu_s" if not quick else "emitter_detection_cpu_s"): cpu_emit,
        "emitter_detection_prepared_s": t_emit_prep,
        "emitters": len(emitters.emitters),
        "emitter_resolution": resolution,
        "light_reference_s": t_ref,
        "light_speedup_vs_reference": t_ref / t_fast,
        "light_speedup_target": 20.0,
        "identical_masks": bool(same),
        "lights": len(fast.lights),
        "rejected_candidates": len(fast.rejected),
        "peak_rss_gb": child["peak_kb"] / 2**20,
        "rss_after_read_gb": child["after_read_kb"] / 2**20,
        "peak_rss_target_gb": 3.0,
        "generate_s": t_gen,
        "table": table,
    }
