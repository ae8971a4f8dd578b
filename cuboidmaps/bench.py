"""`cuboidmaps bench NAME [--json]`: the speed and memory targets, measured side by side.

A benchmark is a function `run(args) -> dict` registered in BENCHES by "module:function"
(imported only when asked for). The dict holds the headline figures (ratios measured in one
run, targets beside them) and, under "table", rows printed as a table.
"""
from __future__ import annotations

import importlib
import json
import statistics
import time

from .errors import UsageError

BENCHES = {
    "io": "cuboidmaps.io_bench:run",
    "synth": "cuboidmaps.datasets.synthetic.bench:run",
    "synth-paired": "cuboidmaps.datasets.synthetic.paired_bench:run",
    "retry": "cuboidmaps.datasets.synthetic.retry_bench:run",
    "envmap": "cuboidmaps.envmap_bench:run",
    "label": "cuboidmaps.labeling.label_bench:run",
    "render": "cuboidmaps.metrics.render.bench:run",
    "methods": "cuboidmaps.baselines.methods_bench:run",
    "warp": "cuboidmaps.baselines.ni.bench:run",
    "study": "cuboidmaps.userstudy.bench:run",
    "train": "cuboidmaps.baselines.cuboid.bench:run_train",
    "train-sweep": "cuboidmaps.baselines.cuboid.bench:run_sweep",
    "faults": "cuboidmaps.metrics.faults_bench:run",
    "accuracy-time": "cuboidmaps.metrics.accuracy_time:run",
}


def timeit(fn, *, repeat: int = 20, warmup: int = 2, min_time: float = 0.0) -> float:
    """Median wall time of fn() in seconds over `repeat` runs (more while under `min_time`)."""
    for _ in range(warmup):
        fn()
    ts = []
    start = time.perf_counter()
    while len(ts) < repeat or time.perf_counter() - start < min_time:
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def print_table(rows: list[dict]) -> None:
    if not rows:
        return
    cols = list(rows[0])
    for r in rows[1:]:
        cols += [c for c in r if c not in cols]

    def fmt(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    widths = {c: max(len(c), *(len(fmt(r.get(c, ""))) for r in rows)) for c in cols}
    print("  ".join(c.ljust(widths[c]) for c in cols))
    print("  ".join("-" * widths[c] for c in cols))
    for r in rows:
        print("  ".join(fmt(r.get(c, "")).ljust(widths[c]) for c in cols))


def register(sub) -> None:
    p = sub.add_parser("bench", help="measure speed / memory targets and print a table")
    p.add_argument("name", help=f"one of: {', '.join(sorted(BENCHES))}")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run, not for reporting)")
    p.add_argument("--dataset", help="the dataset a bench reads, for benches that read one (warp)")
    p.add_argument("--pairs", help="its pairs folder (default DATASET/derived/pairs)")
    p.add_argument("--out", help="folder for a bench's plots and tables, for benches that write them (accuracy-time)")
    p.add_argument("--train-budget", type=float, help="accuracy-time: run train-sweep's full grid, starting no new "
                                                      "milestone after this many seconds (default: its quick shape)")
    p.add_argument("--seeds", type=int, help="synth-paired: seeds a configuration at 128 wide (default 6)")
    p.add_argument("--homes", type=int, help="synth-paired: the first K demo homes (default 3, bench synth's)")
    p.set_defaults(func=main)


def main(args) -> int:
    if args.name not in BENCHES:
        import difflib
        near = difflib.get_close_matches(args.name, BENCHES, n=1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise UsageError(None, "name", f"unknown benchmark {args.name!r}; expected one of "
                                       f"{', '.join(sorted(BENCHES))}{hint}")
    mod, fn = BENCHES[args.name].split(":")
    result = getattr(importlib.import_module(mod), fn)(args)
    if args.json:
        print(json.dumps(result, indent=1, default=float))
    else:
        table = result.get("table", [])
        print_table(table)
        print()
        for k, v in result.items():
            if k != "table":
                print(f"{k}: {v}")
    return 0
