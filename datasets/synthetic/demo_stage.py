"""Demo stage "synth": generate the embedded default dataset into ctx.dataset (resumable), and a
table of what its homes hold (synth/homes.md)."""
from __future__ import annotations

import math
import os
from pathlib import Path

from cuboidmaps import durable

from .generate import calibration, generate, resolve_config
from .plan import PlanConfig, generate_home


def homes_table(seed: int, homes: int, plan: PlanConfig) -> str:
    """A Markdown table, one row per home, of the harder features it holds (issue 14): spaces,
    non-convex rooms, the home's world turn (degrees), the panoramas' largest tilt (degrees), the
    interior walls' thicknesses (cm), door leaves (open / half-open), skirting, and how far
    home.json's heights are off (metres, largest). A pure function of the plan config."""
    rows = ["| home | spaces | non-convex rooms | turned (deg) | largest tilt (deg) | walls (cm) | "
            "door leaves open / half-open | skirting | plan heights off by (m) |",
            "|---|---|---|---|---|---|---|---|---|"]
    for i in range(homes):
        p = generate_home(seed, i, plan)
        tilt = max(math.degrees(math.acos(min(1.0, float(c.camera_to_world[2, 2])))) for c in p.cameras)
        off = max(max(abs(f), abs(c - s.height)) for s in p.spaces for f, c in [p.plan_heights.get(s.id, (0.0, s.height))])
        leaves = [d.state for d in p.door_leaves]
        walls = ", ".join(f"{round(t * 100)}" for t in p.wall_thicknesses)
        rows.append(f"| {p.id} | {len(p.spaces)} | {sum(bool(s.notches) for s in p.spaces)} | "
                    f"{math.degrees(p.world_yaw):.1f} | {tilt:.1f} | {walls} | {leaves.count('open')} / "
                    f"{leaves.count('half_open')} | {'yes' if p.skirting else 'no'} | {off:.3f} |")
    return "\n".join(rows) + "\n"


def run(ctx) -> dict:
    """Generate ctx.preset's homes with ctx.seed on ctx.workers local workers (serial for one),
    then summarise where the stored values fall (see generate.calibration) and what the homes
    hold (`homes_table`, written to ctx.out/synth/homes.md)."""
    cfg = resolve_config(ctx.preset, seed=ctx.seed)
    executor = "local" if ctx.workers > 1 else "serial"
    summary = generate(ctx.dataset, cfg, executor=executor, workers=ctx.workers)
    cal = calibration(ctx.dataset)
    table = Path(ctx.out) / "synth" / "homes.md"
    table.parent.mkdir(parents=True, exist_ok=True)
    durable.write_text(table, f"# What the {cfg.homes} homes hold (seed {cfg.seed}, preset {cfg.preset})\n\n"
                              + homes_table(cfg.seed, cfg.homes, cfg.plan))
    return {
        "dataset": str(ctx.dataset), "homes": summary["homes"], "rendered": summary["rendered"],
        "skipped": summary["skipped"], "panoramas": cal["panoramas"], "pairs": cal["pairs"],
        "resolution": summary["resolution"], "samples": summary["samples"],
        "median_panorama_seconds": summary["median_panorama_seconds"],
        "face_ambient_percentiles_5_25_50_75_95": cal["face_ambient_percentiles_5_25_50_75_95"],
        "face_ambient_share_in_250_3500": cal["face_ambient_share_in_250_3500"],
        "light_pixel_mean_percentiles_5_25_50_75_95": cal["light_pixel_mean_percentiles_5_25_50_75_95"],
        "files": [os.path.relpath(table, ctx.out)],
    }
