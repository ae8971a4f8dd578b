"""cuboidmaps.metrics.leaderboard: the evaluation's records as tables with bootstrap intervals
and paired tests, in Markdown, JSON and a static HTML page (docs/evaluation.md).

`write_leaderboard(results_dir, out_dir)` reads RESULTS/records.parquet, results.json and
renders.parquet (written by `cuboidmaps evaluate`) and writes OUT/leaderboard.json,
OUT/leaderboard.md and OUT/leaderboard.html (default OUT: RESULTS/leaderboard).
"""
from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from cuboidmaps import durable
from cuboidmaps import schema
from cuboidmaps.errors import CuboidmapsError

from . import markdown, page, stats, tables

RECORDS = "records.parquet"
RENDERS = "renders.parquet"
RESULTS_JSON = "results.json"
DEFAULT_OUT = "leaderboard"
FILES = ("leaderboard.json", "leaderboard.md", "leaderboard.html")


def _write_text(path: Path, text: str) -> None:
    durable.write_text(path, text)  # fsynced, renamed; removed on failure


def load_results(results_dir: Path) -> tuple[pd.DataFrame, dict, pd.DataFrame | None]:
    """(records, results.json dict, renders or None) of an evaluation folder; a missing or
    unreadable file is a CuboidmapsError naming it."""
    results_dir = Path(results_dir)
    rec_path = results_dir / RECORDS
    records = schema.read_table(rec_path, tables.RECORD_COLUMNS, "records",
                                "run `cuboidmaps evaluate DATASET --out RESULTS` first")
    meta: dict = {}
    rj = results_dir / RESULTS_JSON
    if rj.is_file():
        meta, problems = schema.read_json(rj)
        if problems:
            raise CuboidmapsError(rj, problems[0].field, problems[0].message)
    renders = None
    rp = results_dir / RENDERS
    if rp.is_file():
        renders = pd.read_parquet(rp)
    return records, meta, renders


def write_leaderboard(results_dir: str | os.PathLike, out_dir: str | os.PathLike | None = None, *, seed: int = 0,
                      resamples: int = stats.RESAMPLES) -> dict:
    """Build and write the leaderboard; returns the board dict (what leaderboard.json holds)."""
    results_dir = Path(results_dir)
    out_dir = Path(out_dir) if out_dir is not None else results_dir / DEFAULT_OUT
    records, meta, renders = load_results(results_dir)
    board = tables.build(records, meta, renders, seed=seed, resamples=resamples)
    out_dir.mkdir(parents=True, exist_ok=True)
    schema.write_json(out_dir / FILES[0], board)
    _write_text(out_dir / FILES[1], markdown.render(board))
    _write_text(out_dir / FILES[2], page.render(board, out_dir, results_dir))
    return board


def summary(board: dict) -> dict:
    """A small JSON-able digest of a board: headline cells (strict object/full MSE over all
    queries, per render table), timing and the references' order."""
    head = {}
    for t in board["tables"]:
        if not t["id"].startswith("render-"):
            continue
        head[t["truth"]] = {r["method"]: {m: r["cells"][tables.cell_key(m, "all")].get("value")
                                          for m in tables.HEADLINE_METRICS if m in t["metrics"]}
                            for r in t["rows"]}
    return {"queries": board["queries"], "headline": head,
            "timing": {t["method"]: {k: t[k] for k in ("predict_s_per_query", "render_s_per_query", "renders_per_s")}
                       for t in board["timing"]},
            "reference_order": [{k: o[k] for k in ("truth", "order", "expected_holds")} for o in board["reference_order"]]}


__all__ = ["write_leaderboard", "load_results", "summary", "FILES"]


def demo_stage(ctx) -> dict:
    """Demo stage `leaderboard`: the evaluate stage's records as ctx.out/leaderboard/
    leaderboard.{md,json,html}; returns the headline cells, timing and the references' order."""
    results = ctx.out / str((ctx.results.get("evaluate") or {}).get("results", "evaluate"))
    out = ctx.out / "leaderboard"
    board = write_leaderboard(results, out, seed=ctx.seed)
    return {**summary(board), "files": [f"leaderboard/{f}" for f in (FILES[2], FILES[1], FILES[0])]}
