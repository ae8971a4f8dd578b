"""`cuboidmaps bench retry`: what a failed home costs its retry, before and after per-panorama
progress, measured on a small home and projected to the paper preset.

- measured: one home (64 x 32, 4 samples, one thread) rendered whole; then the same home on a
  "full disk" (the durable writers' fault hook) that fails in its last panorama, and its resume.
  Before per-panorama progress the retry rendered the whole home again (the whole home's job
  seconds); now it renders the missing panorama only (the resumed job's seconds, Blender's start,
  the scene build and reading back the kept panoramas included). The resumed files are checked
  to be bit-identical to the whole run's.
- projected: seconds per paper panorama (8192 x 4096, 512 samples, one thread) from
  `cuboidmaps bench synth`'s cost fit (its quick grid, run here), times the panoramas a home
  loses: half the home on average and all of it at worst before; half a panorama on average and
  one at worst after, plus the resume overhead (reading back each kept panorama's statistics and
  hashing its files, timed at `size` and scaled by pixels).
"""
from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from cuboidmaps import durable, hdrio

from . import bench as synth_bench
from . import progress, render_job
from .generate import LOG_NAME, generate, resolve_config

#: panoramas of a paper-scale home in the issue's example
HOME_PANORAMAS = 13
SMALL = dict(preset="tiny", homes=1, resolution=64, samples=4)


def _log(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / LOG_NAME).read_text(encoding="utf-8").splitlines()]


def _tree(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): progress.file_sha256(p)
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != LOG_NAME}


def measured_retry(tmp: Path) -> dict:
    """The small home: whole run, a run that fails in its last panorama, its resume."""
    cfg = resolve_config(**SMALL)
    whole = tmp / "whole"
    generate(whole, cfg, executor="serial", workers=1, progress=False)
    job = _log(whole)[-1]
    n = job["panoramas"]
    failing = tmp / "failing"
    # the driver writes dataset.json, the job its owner file, then five files per panorama:
    # the disk is "full" at the first file of the last panorama
    os.environ[durable.FAULT_ENV] = str(1 + 5 * (n - 1))
    durable._writes = 0
    try:
        try:
            generate(failing, cfg, executor="serial", workers=1, retries=0, progress=False)
        except Exception as e:  # the expected failure (CuboidmapsError): its summary tells what was kept
            kept = getattr(e, "summary", {}).get("progress_kept", {})
        else:
            raise RuntimeError("the fault hook did not fail the run")
    finally:
        del os.environ[durable.FAULT_ENV]
        durable._writes = 0
    t = time.perf_counter()
    s = generate(failing, cfg, executor="serial", workers=1, progress=False)
    resume_wall = time.perf_counter() - t
    resumed = _log(failing)[-1]
    return {"panoramas": n, "kept_by_the_failed_run": sum(kept.values()),
            "rendered_by_the_resume": s["panoramas_rendered"],
            "retry_seconds_before": job["seconds"], "retry_seconds_after": resumed["seconds"],
            "resume_wall_seconds": round(resume_wall, 3),
            "render_seconds_per_panorama": job["render_seconds"],
            "same_bytes": _tree(failing) == _tree(whole)}


def resume_overhead(tmp: Path, size: int) -> dict:
    """Seconds to read back one kept panorama's statistics and to hash its files, at `size` x
    size/2 (three EXRs written as the render job writes them), best of 3, and scaled by pixels
    to 8192 x 4096."""
    w, h = size, size // 2
    rng = np.random.default_rng(0)
    d = tmp / "overhead" / "pano00"
    ids = (np.arange(w)[None, :] // max(w // 30, 1) + np.zeros((h, 1), np.int64)) % 30
    rgb = (500 + 200 * np.sin(np.arange(w) / 50.0)[None, :, None] + rng.normal(0, 20, (h, w, 3))).astype(np.float32)
    hdrio.write_rgb(d / "rgb.exr", rgb)
    hdrio.write_depth(d / "depth.exr", rng.uniform(1, 5, (h, w)).astype(np.float32))
    hdrio.write_exr(d / render_job.FACES_EXR, {render_job.FACES_CHANNEL: ids.astype(np.float32)})
    best = {}
    for name, fn in (("stats", lambda: render_job.panorama_stats(d)),
                     ("sha256", lambda: [progress.file_sha256(p) for p in sorted(d.iterdir())])):
        ts = []
        for _ in range(3):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        best[name] = min(ts)
    scale = 8192 * 4096 / (w * h)
    return {"size": [w, h], "stats_seconds": round(best["stats"], 4), "sha256_seconds": round(best["sha256"], 4),
            "bytes": sum(p.stat().st_size for p in d.iterdir()),
            "paper_stats_seconds": round(best["stats"] * scale, 1),
            "paper_sha256_seconds": round(best["sha256"] * scale, 1)}


def run(args) -> dict:
    """The bench (module docstring); --quick times the resume overhead at 512 x 256 instead of
    2048 x 1024."""
    quick = bool(getattr(args, "quick", False))
    with tempfile.TemporaryDirectory(prefix="cuboidmaps-bench-retry-") as tmp:
        tmp = Path(tmp)
        small = measured_retry(tmp)
        over = resume_overhead(tmp, 512 if quick else 2048)
        cost = synth_bench._cost(tmp, quick=True)
    per = cost["paper_projection"]["core_seconds_per_panorama"]
    n = HOME_PANORAMAS
    kept_overhead = (n - 1) * (over["paper_stats_seconds"])
    rows = [
        {"scale": "measured 64x32 4 spp", "case": "retry after a failure in the last panorama",
         "before_s": small["retry_seconds_before"], "after_s": small["retry_seconds_after"]},
        {"scale": "paper 8192x4096 512 spp", "case": "expected loss (failure at a uniform moment)",
         "before_s": round(per * n / 2), "after_s": round(per / 2 + kept_overhead / 2)},
        {"scale": "paper 8192x4096 512 spp", "case": "worst loss (failure in the last panorama)",
         "before_s": round(per * n), "after_s": round(per + kept_overhead)},
    ]
    return {"table": rows, "measured": small, "resume_overhead": over,
            "paper_core_seconds_per_panorama": per, "fit_seconds": cost["fit_seconds"],
            "home_panoramas": n,
            "note": "paper rows are projected from the fit of this run's cost grid (one thread); "
                    "after = the panorama in flight plus reading back the kept panoramas"}
