"""Demo stages `train` and `predict` (after `pair`), looping over the method REGISTRY.

train: every registered method whose info.trains is True, with its `demo_options[ctx.preset]`,
    into ctx.out/train/<method>/ (the run folder; rerunning resumes and trains nothing more);
    returns {"runs": {name: dir}, name: its headline figures, "files": [...]}.
predict: the test queries (`baselines.queries.make_queries`, seed ctx.seed; the preset's seeded
    subset `queries.DEMO_QUERIES`, Easy and Hard both, which every later stage takes) into
    ctx.out/predict/queries.parquet, then for every registered method except adapters
    (kind == "adapter": they read another program's output) `baselines.cli.predict_queries`
    into ctx.out/predict/<method>/; returns {"queries", "predictions": {name: dir},
    "seconds_per_query": {name: median seconds}, "files": [maps.png]}. A method that fails (a
    CuboidmapsError) is reported under "errors" and the others go on.
Paths in the summaries are relative to ctx.out (the demo's index links them).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cuboidmaps import durable
from cuboidmaps.errors import CuboidmapsError

from .. import method as mt
from .. import queries as qs


def _rel(ctx, p) -> str:
    p = Path(p)
    try:
        return str(p.resolve().relative_to(Path(ctx.out).resolve()))
    except ValueError:
        return str(p)


def _scalars(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if isinstance(v, (int, float, str, bool)) or v is None}


def train_stage(ctx) -> dict:
    out = Path(ctx.out) / "train"
    res: dict = {"runs": {}, "files": [], "errors": {}}
    for name in mt.names():
        cls = mt.get(name)
        if not cls.info.trains:
            continue
        # no "labels" option: not every method takes one; the cuboid model finds ctx.out/labels
        # beside ctx.out/pairs (data.default_labels_dir)
        options = {**cls.demo_options.get(ctx.preset, {}), "seed": ctx.seed}
        run = out / name
        try:
            summary = cls.train(ctx.dataset, Path(ctx.out) / "pairs", run, options)
        except CuboidmapsError as e:
            res["errors"][name] = str(e)
            continue
        res["runs"][name] = _rel(ctx, run)
        figures = _scalars(summary)
        for key in ("table", "run"):
            if isinstance(figures.get(key), str):
                figures[key] = _rel(ctx, figures[key])
        res[name] = figures
        res["files"] += [_rel(ctx, f) for f in summary.get("files", [])]
    if not res["errors"]:
        del res["errors"]
    return res


def _tone(m: np.ndarray, white: float) -> np.ndarray:
    return (255 * np.clip(m / white, 0, 1) ** (1 / 2.2)).astype(np.uint8)


def maps_sheet(path: Path, pred_dirs: dict, query_ids: list[str]) -> Path | None:
    """A PNG for people: rows = queries, columns = methods, each map tone-mapped with one white
    point per row (its 99th percentile over the row's maps), so methods compare by brightness."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd
    from cuboidmaps import hdrio
    names = [n for n, d in pred_dirs.items() if (Path(d) / "predictions.parquet").is_file()]
    if not names or not query_ids:
        return None
    idx = {n: pd.read_parquet(Path(pred_dirs[n]) / "predictions.parquet").set_index("query_id") for n in names}
    fig, axes = plt.subplots(len(query_ids), len(names), figsize=(2.4 * len(names), 1.4 * len(query_ids) + 0.4),
                             squeeze=False)
    for i, qid in enumerate(query_ids):
        maps = {}
        for n in names:
            r = idx[n].loc[qid] if qid in idx[n].index else None
            if r is not None and r["status"] == "ok":
                maps[n] = hdrio.read_rgb(Path(pred_dirs[n]) / r["map"])
        white = float(np.percentile(np.concatenate([m.ravel() for m in maps.values()]), 99)) if maps else 1.0
        for j, n in enumerate(names):
            ax = axes[i][j]
            ax.axis("off")
            if n in maps:
                ax.imshow(_tone(maps[n], max(white, 1e-6)))
            if i == 0:
                ax.set_title(n, fontsize=8)
        axes[i][0].text(-0.05, 0.5, qid, transform=axes[i][0].transAxes, fontsize=5, ha="right", va="center")
    fig.subplots_adjust(left=0.16, right=0.99, top=0.93, bottom=0.01, wspace=0.05, hspace=0.08)
    try:
        with durable.atomic_path(path, suffix=".png") as tmp:  # fsynced, renamed; removed on failure
            fig.savefig(tmp, dpi=90)
    finally:
        plt.close(fig)
    return path


def predict_stage(ctx) -> dict:
    from ..cli import predict_queries
    from ..training import CONFIG_JSON, read_config

    out = Path(ctx.out) / "predict"
    pairs = Path(ctx.out) / "pairs"
    qpath = out / qs.QUERIES_PARQUET
    if qpath.is_file():
        table = qs.read_queries(qpath)
    else:
        table = qs.make_queries(ctx.dataset, pairs, split="test", seed=ctx.seed)
        table = qs.select_queries(table, qs.DEMO_QUERIES.get(ctx.preset), ctx.seed)
        qs.write_queries(qpath, table)
    queries = qs.to_query_objects(table, ctx.dataset, pairs)
    runs = (ctx.results.get("train") or {}).get("runs", {})
    res: dict = {"queries": _rel(ctx, qpath), "predictions": {}, "seconds_per_query": {}, "files": [], "errors": {}}
    for name in mt.names():
        cls = mt.get(name)
        if cls.info.kind == "adapter":
            continue
        try:
            if cls.info.trains:
                run = Path(ctx.out) / runs.get(name, f"train/{name}")
                if not (run / CONFIG_JSON).is_file():
                    res["errors"][name] = f"{run}: not trained (no {CONFIG_JSON})"
                    continue
                method, run_cfg = cls.load(run), read_config(run)
            else:
                # a method that does not train may still have demo settings (ground-truth's samples)
                method, run_cfg = cls.create(cls.demo_options.get(ctx.preset, {})), {}
            index = predict_queries(name, method, queries, out / name, run_config=run_cfg, dataset=ctx.dataset,
                                    progress=False)
        except CuboidmapsError as e:
            res["errors"][name] = str(e)
            continue
        ok = index[index["status"] == "ok"]
        res["predictions"][name] = _rel(ctx, out / name)
        res["seconds_per_query"][name] = round(float(ok["seconds"].median()), 6) if len(ok) else None
        if len(ok) < len(index):
            res["errors"][name] = f"{len(index) - len(ok)} of {len(index)} queries failed"
    sheet = maps_sheet(out / "maps.png", {n: Path(ctx.out) / d for n, d in res["predictions"].items()},
                       sorted(table["query_id"])[:4])
    if sheet is not None:
        res["files"].append(_rel(ctx, sheet))
    res["query_count"] = len(queries)
    if not res["errors"]:
        del res["errors"]
    return res
