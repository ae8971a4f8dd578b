"""`cuboidmaps evaluate` and `cuboidmaps leaderboard` (docs/evaluation.md).

evaluate DATASET --methods A,B,... [--runs RUN ...] [--predictions NAME=PRED ...] --out RESULTS:
    records.parquet, renders.parquet, results.json (metrics.evaluate); resumable, parallel
    (--executor, --workers), deterministic (every column but the measured seconds).
leaderboard RESULTS [--out DIR]: leaderboard.md, leaderboard.json, leaderboard.html
    (metrics.leaderboard; default DIR: RESULTS/leaderboard).
"""
from __future__ import annotations

import json
from pathlib import Path

from cuboidmaps.errors import UsageError
from cuboidmaps.executor import EXECUTORS


def _names(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _predictions(items: list[str] | None) -> dict[str, Path]:
    out = {}
    for it in items or []:
        name, sep, path = it.partition("=")
        if not sep or not name or not path:
            raise UsageError(None, "--predictions", f"expected NAME=PRED_DIR, got {it!r}")
        out[name] = Path(path)
    return out


def _method_options(items: list[str] | None) -> dict[str, dict]:
    """["ground-truth:samples=16", ...] -> {"ground-truth": {"samples": 16}} (values as JSON
    when they parse)."""
    from cuboidmaps.baselines.cli import parse_options

    out: dict[str, dict] = {}
    for it in items or []:
        name, sep, kv = it.partition(":")
        if not sep or not name:
            raise UsageError(None, "--method-option", f"expected NAME:KEY=VALUE, got {it!r}")
        out.setdefault(name, {}).update(parse_options([kv]))
    return out


def register(sub) -> None:
    from cuboidmaps import insertion

    p = sub.add_parser("evaluate", help="render every method's predictions into the queries and score them")
    p.add_argument("dataset", metavar="DATASET")
    p.add_argument("--methods", default="", help="comma-separated registry names (ground-truth is always evaluated)")
    p.add_argument("--runs", nargs="*", default=[], metavar="RUN", help="trained methods' run folders")
    p.add_argument("--predictions", nargs="*", default=[], metavar="NAME=PRED", help="existing predictions folders")
    p.add_argument("--method-option", nargs="*", default=[], metavar="NAME:KEY=VALUE",
                   help="an option for a method created here, e.g. ground-truth:samples=16")
    p.add_argument("--pairs", default=None, help="folder of pairs.parquet (default DATASET/derived/pairs)")
    p.add_argument("--queries", default=None, help="queries.parquet (default: make_queries on the test split)")
    p.add_argument("--max-queries", type=int, default=None, help="a seeded subset, Easy and Hard both")
    p.add_argument("--objects", default=",".join(insertion.OBJECTS), help="comma-separated objects")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--samples", type=int, default=64, help="Cycles samples per pixel")
    p.add_argument("--no-spheres", action="store_true", help="skip the sphere protocols")
    p.add_argument("--sphere-scale", type=float, default=1.0, help="fraction of each protocol's resolution")
    p.add_argument("--no-physical", action="store_true", help="skip the physical truth (synthetic datasets)")
    p.add_argument("--executor", default="local", choices=EXECUTORS)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, metavar="RESULTS")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=main_evaluate)

    p = sub.add_parser("leaderboard", help="tables, intervals, paired tests and the HTML page of an evaluation")
    p.add_argument("results", metavar="RESULTS")
    p.add_argument("--out", default=None, help="output folder (default RESULTS/leaderboard)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=main_leaderboard)


def main_evaluate(args) -> int:
    from cuboidmaps.baselines.cli import default_pairs

    from . import evaluate as ev

    dataset = Path(args.dataset)
    if not dataset.is_dir():
        raise UsageError(dataset, "DATASET", "no such folder")
    if args.max_queries is not None and args.max_queries < 1:
        raise UsageError(None, "--max-queries", f"must be >= 1, got {args.max_queries}")
    settings = ev.Settings(objects=tuple(_names(args.objects)), width=args.width, height=args.height,
                           samples=args.samples, spheres=not args.no_spheres, sphere_scale=args.sphere_scale,
                           physical=not args.no_physical)
    res = ev.evaluate(dataset, Path(args.pairs) if args.pairs else default_pairs(dataset), _names(args.methods),
                      Path(args.out), runs=args.runs, predictions=_predictions(args.predictions),
                      method_options=_method_options(args.method_option),
                      queries_path=Path(args.queries) if args.queries else None, max_queries=args.max_queries,
                      settings=settings, seed=args.seed, executor=args.executor, workers=args.workers)
    summary = {"out": args.out, "methods": [m["name"] for m in res["methods"]], "queries": len(res["queries"]),
               "records": res["records"], "renders": res["renders"], "failures": len(res["failures"]),
               "seconds": res["seconds"]}
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    else:
        print(f"{summary['records']} records ({len(summary['methods'])} methods x {summary['queries']} queries) "
              f"in {args.out}/records.parquet; {summary['failures']} failed (method, query); {summary['seconds']} s")
    return 0


def main_leaderboard(args) -> int:
    from . import leaderboard as lb

    if args.resamples < 1:
        raise UsageError(None, "--resamples", f"must be >= 1, got {args.resamples}")
    board = lb.write_leaderboard(Path(args.results), Path(args.out) if args.out else None, seed=args.seed,
                                 resamples=args.resamples)
    out = Path(args.out) if args.out else Path(args.results) / lb.DEFAULT_OUT
    if args.json:
        print(json.dumps({"out": str(out), **lb.summary(board)}, sort_keys=True))
    else:
        print((out / "leaderboard.md").read_text(encoding="utf-8"))
    return 0
