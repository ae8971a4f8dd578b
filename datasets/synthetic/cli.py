"""`cuboidmaps synth`: generate the embedded default dataset (procedural homes, Cycles renders).

    cuboidmaps synth --out DIR [--preset tiny|demo|paper] [--homes N] [--seed S]
                     [--resolution W] [--samples N] [--plan-height-error M]
                     [--executor serial|local|ray] [--workers N]
                     [--threads N] [--verify hashes|sizes]
                     [--noise-target E]

Prints a JSON summary on stdout. Rerunning the same command resumes: finished homes are kept,
the rest are rendered. Exit 0 when every home is complete, 1 when some home failed every
attempt (the others are complete), 2 for bad flags (nothing is written).
"""
from __future__ import annotations

import json
import os
import sys

from cuboidmaps.errors import CuboidmapsError

from .generate import PRESETS, generate, resolve_config


def register(sub) -> None:
    p = sub.add_parser("synth", help="generate the synthetic homes dataset (Blender Cycles)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="dataset folder (created; resumed if it holds this dataset)")
    p.add_argument("--preset", default="demo", choices=tuple(PRESETS),
                   help="tiny: 2 small homes at 128x64 (tests); demo: 8 homes at 256x128 (the main job); "
                        "paper: 1000 homes at 8192x4096, 512 samples (a cluster run)")
    p.add_argument("--homes", type=int, help="number of homes (default: the preset's)")
    p.add_argument("--seed", type=int, default=0, help="dataset seed, >= 0 (default 0)")
    p.add_argument("--resolution", type=int, help="panorama width in pixels, even (height = width / 2)")
    p.add_argument("--samples", type=int, help="Cycles samples per pixel")
    p.add_argument("--plan-height-error", type=float, metavar="M",
                   help="home.json's floor and ceiling heights off by up to M metres (seeded; truth.json keeps "
                        "the real ones; default: the preset's, 0.2 for demo, 0 otherwise)")
    p.add_argument("--noise-target", type=float, metavar="E",
                   help="stop each panorama's render when its faces' ambient and fixtures' strengths are within "
                        "relative error E (e.g. 0.01): short pilots choose its samples, at most --samples "
                        "(docs/accuracy_time.md); default: --samples for every panorama")
    p.add_argument("--executor", default="local", choices=("serial", "local", "ray"),
                   help="serial: one home at a time with all workers' threads; local: one subprocess per "
                        "home, --workers at a time; ray: Ray tasks in fresh workers (RAY_ADDRESS for a cluster)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel homes (default: CPU count)")
    p.add_argument("--threads", type=int, help="Cycles threads per home job (default: all workers' for serial, "
                                               "1 for local and ray); the bytes do not depend on it")
    p.add_argument("--verify", default="hashes", choices=("hashes", "sizes"),
                   help="how a resume checks finished homes against their manifests: every file's sha256 "
                        "(default) or only sizes (cheap at paper scale)")
    p.add_argument("--retries", type=int, default=2, help="extra attempts for a home whose render crashes")
    p.add_argument("--timeout", type=float, help="seconds per home attempt (default: no limit)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def main(args) -> int:
    cfg = resolve_config(args.preset, homes=args.homes, seed=args.seed, resolution=args.resolution,
                         samples=args.samples, plan_height_error=args.plan_height_error,
                         noise_target=args.noise_target)
    try:
        summary = generate(args.out, cfg, executor=args.executor, workers=args.workers, retries=args.retries,
                           timeout=args.timeout, progress=not args.no_progress, threads=args.threads,
                           verify=args.verify)
    except CuboidmapsError as e:
        if getattr(e, "summary", None) is not None:
            print(json.dumps(e.summary, indent=1))
            sys.stdout.flush()
        raise
    print(json.dumps(summary, indent=1))
    return 0
