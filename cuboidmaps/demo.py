"""`cuboidmaps demo --out DIR`: the main job. Runs every stage that exists, in order, on the
embedded default (procedural synthetic homes), writing what each produced under DIR and a
summary (DIR/summary.json and DIR/summary.md).

A stage is `fn(ctx) -> dict` registered in STAGES by "module:function"; it writes under
`ctx.out / <stage name>` (or reads what earlier stages left in `ctx.results`) and returns a
small JSON-able summary. Stages resume: rerunning the demo skips work already done.
"""
from __future__ import annotations

import importlib
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import UsageError
from .schema import write_json

#: (name, "module:function"), in the order they run. Each stage issue appends its own.
STAGES: list[tuple[str, str]] = [
    ("synth", "cuboidmaps.datasets.synthetic.demo_stage:run"),
    ("validate", "cuboidmaps.validate:demo_stage"),
    ("label", "cuboidmaps.labeling.label_stage:demo_stage"),
    ("pair", "cuboidmaps.labeling.pair_stage:demo_stage"),
    ("cuboidmap", "cuboidmaps.metrics.cuboidmap_stage:demo_stage"),
    ("envmap", "cuboidmaps.metrics.envmap_stage:demo_stage"),
    ("train", "cuboidmaps.baselines.cuboid.demo_stage:train_stage"),
    ("predict", "cuboidmaps.baselines.cuboid.demo_stage:predict_stage"),
    ("consistency", "cuboidmaps.metrics.consistency_stage:demo_stage"),
    ("evaluate", "cuboidmaps.metrics.evaluate:demo_stage"),
    ("leaderboard", "cuboidmaps.metrics.leaderboard:demo_stage"),
    ("study", "cuboidmaps.userstudy.demo_stage:run"),
    # keep "index" last: it links what every stage before it wrote
    ("index", "cuboidmaps.metrics.leaderboard.demo_index:demo_stage"),
]


@dataclass
class DemoContext:
    out: Path
    seed: int = 0
    preset: str = "demo"
    workers: int = 2
    results: dict = field(default_factory=dict)

    @property
    def dataset(self) -> Path:
        """The embedded default dataset the synth stage writes and later stages read."""
        return self.out / "dataset"


def run_demo(ctx: DemoContext, stages=None) -> dict:
    ctx.out.mkdir(parents=True, exist_ok=True)
    summary = {"seed": ctx.seed, "preset": ctx.preset, "stages": []}
    for name, target in (stages or STAGES):
        mod, fn = target.split(":")
        print(f"[demo] stage {name} ...", file=sys.stderr, flush=True)
        t = time.perf_counter()
        res = getattr(importlib.import_module(mod), fn)(ctx)
        dt = time.perf_counter() - t
        ctx.results[name] = res
        summary["stages"].append({"name": name, "seconds": round(dt, 2), "result": res})
        print(f"[demo] stage {name} done in {dt:.1f} s", file=sys.stderr, flush=True)
        write_json(ctx.out / "summary.json", summary)
    _write_markdown(ctx.out / "summary.md", summary)
    return summary


def _write_markdown(path: Path, summary: dict) -> None:
    lines = ["# cuboidmaps demo", "", f"seed {summary['seed']}, preset {summary['preset']}", ""]
    for s in summary["stages"]:
        lines += [f"## {s['name']} ({s['seconds']} s)", "", "```json",
                  json.dumps(s["result"], indent=1, sort_keys=True), "```", ""]
    path.write_text("\n".join(lines), encoding="utf-8")


def register(sub) -> None:
    p = sub.add_parser("demo", help="run every stage on the embedded default dataset")
    p.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preset", default="demo", choices=("tiny", "demo"),
                   help="size of the synthetic dataset (tiny: seconds, demo: minutes)")
    p.add_argument("--workers", type=int, default=2, help="parallel render workers")
    p.set_defaults(func=main)


def main(args) -> int:
    if args.workers < 1:
        raise UsageError(None, "--workers", f"must be >= 1, got {args.workers}")
    ctx = DemoContext(out=Path(args.out), seed=args.seed, preset=args.preset, workers=args.workers)
    summary = run_demo(ctx)
    print(json.dumps({"out": str(ctx.out), "stages": [s["name"] for s in summary["stages"]]}))
    return 0
