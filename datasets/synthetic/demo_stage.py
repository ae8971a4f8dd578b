"""Demo stage "synth": generate the embedded default dataset into ctx.dataset (resumable)."""
from __future__ import annotations

from .generate import calibration, generate, resolve_config


def run(ctx) -> dict:
    """Generate ctx.preset's homes with ctx.seed on ctx.workers local workers (serial for one),
    then summarise where the stored values fall (see generate.calibration)."""
    cfg = resolve_config(ctx.preset, seed=ctx.seed)
    executor = "local" if ctx.workers > 1 else "serial"
    summary = generate(ctx.dataset, cfg, executor=executor, workers=ctx.workers)
    cal = calibration(ctx.dataset)
    return {
        "dataset": str(ctx.dataset), "homes": summary["homes"], "rendered": summary["rendered"],
        "skipped": summary["skipped"], "panoramas": cal["panoramas"], "pairs": cal["pairs"],
        "resolution": summary["resolution"], "samples": summary["samples"],
        "median_panorama_seconds": summary["median_panorama_seconds"],
        "face_ambient_percentiles_5_25_50_75_95": cal["face_ambient_percentiles_5_25_50_75_95"],
        "face_ambient_share_in_250_3500": cal["face_ambient_share_in_250_3500"],
        "light_pixel_mean_percentiles_5_25_50_75_95": cal["light_pixel_mean_percentiles_5_25_50_75_95"],
    }
