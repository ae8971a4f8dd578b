"""The leaderboard as data: tables of bootstrap intervals, paired tests, timing, the paper's
Table 4.2 beside ours, the order of the references; one JSON-able dict that the Markdown and
HTML writers only format.

Input: the records of `cuboidmaps evaluate` (RESULTS/records.parquet, one row per method, query,
object, truth and metric; docs/evaluation.md) and RESULTS/results.json (methods with their kind,
the queries with their difficulty). A query's value for a method is the mean of its records over
objects; a cell is the mean over queries with its bootstrap interval. Headline figures are the
strict ones: a method that did not answer every query of a column has strict = False and is not
ranked there (its mean over the queries it answered is still shown, marked).
"""
from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pandas as pd

from . import stats

SCHEMA = "cuboidmaps-leaderboard/1"
DIFFICULTIES = ("Easy", "Hard", "all")
#: The thesis's render metrics first (Table 4.2), then any other render metric the records hold.
HEADLINE_METRICS = ("object-mse", "full-mse")
TRUTH_TITLES = {
    "envmap": "lit by the true environment map at the point (the thesis's pseudo ground truth)",
    "physical": "the object physically inside the synthetic room (near-field effects included)",
}
#: Thesis Table 4.2 (METHOD.md §7): object-only and full-image MSE, its data and HDR scale.
PAPER_LABEL = "paper (thesis Table 4.2, its data and scale; not comparable in absolute value)"
PAPER_ROWS = (
    ("Lighthouse", 1.98, 0.078),
    ("UCSD (Li et al. 2020)", 1.64, 0.053),
    ("Neural Illumination++", 0.58, 0.025),
    ("cuboid maps", 0.31, 0.017),
    ("cuboid maps from ground-truth labels", 0.29, 0.014),
)
#: What one expects of the references on object MSE (reported, never forced).
EXPECTED_REFERENCE_ORDER = ("ground-truth", "cuboid-gt", "constant-ambient")
RECORD_COLUMNS = ("method", "query_id", "difficulty", "object", "truth", "metric", "value", "higher_is_better",
                  "kind", "seconds_predict", "seconds_render")


def cell_key(metric: str, difficulty: str) -> str:
    return f"{metric}|{difficulty}"


def per_query_values(records: pd.DataFrame) -> dict:
    """(truth, metric) -> method -> {query_id: value averaged over objects} (float64).

    A record whose value is NaN (a metric undefined there, e.g. the directional error of a map
    without lights, which its protocol skips) still marks the query as answered: the query's
    value is the mean of its finite values, or NaN when it has none."""
    g = records.groupby(["truth", "metric", "method", "query_id"], sort=True)["value"].mean()  # skips NaN
    out: dict = defaultdict(lambda: defaultdict(dict))
    for (truth, metric, method, qid), v in g.items():
        out[(truth, metric)][method][qid] = float(v)
    return out


def _finite(per: dict[str, float]) -> dict[str, float]:
    return {q: v for q, v in per.items() if math.isfinite(v)}


def _queries_by_difficulty(queries: list[dict]) -> dict[str, list[str]]:
    by = {d: [] for d in DIFFICULTIES}
    for q in queries:
        by["all"].append(q["query_id"])
        d = str(q.get("difficulty", "")).capitalize()  # pairs.parquet says "easy" / "hard"
        if d in ("Easy", "Hard"):
            by[d].append(q["query_id"])
    return {d: sorted(v) for d, v in by.items()}


def _metric_order(names) -> list[str]:
    head = [m for m in HEADLINE_METRICS if m in names]
    return head + sorted(m for m in names if m not in head)


def build(records: pd.DataFrame, results: dict, renders: pd.DataFrame | None = None, *, seed: int = 0,
          resamples: int = stats.RESAMPLES) -> dict:
    """The leaderboard dict (see module doc). records: the columns in RECORD_COLUMNS (more are
    ignored); results: results.json's dict ("methods": [{"name", "kind"}], "queries":
    [{"query_id", "difficulty"}], provenance); renders: renders.parquet or None."""
    missing = [c for c in RECORD_COLUMNS if c not in records.columns]
    if missing:
        raise ValueError(f"records lack columns {missing}")
    method_kind = {m["name"]: m.get("kind", "") for m in results.get("methods", [])}
    methods = [m["name"] for m in results.get("methods", [])] or sorted(records["method"].unique())
    by_diff = _queries_by_difficulty(results.get("queries", []))
    if not by_diff["all"]:  # no query list: the queries the records name
        qd = records.drop_duplicates("query_id")[["query_id", "difficulty"]].to_dict("records")
        by_diff = _queries_by_difficulty(qd)
    pq = per_query_values(records)
    hib = records.groupby("metric")["higher_is_better"].first().to_dict()
    # how the metric's protocol summarises a method: "mean", or "median" (Weber et al.)
    agg = records.groupby("metric")["aggregate"].first().to_dict() if "aggregate" in records else {}

    tables = []
    for truth in sorted(records.loc[records["kind"] == "render", "truth"].unique(),
                        key=lambda t: (t != "envmap", t)):
        sub = records[(records["kind"] == "render") & (records["truth"] == truth)]
        metrics = _metric_order(set(sub["metric"]))
        tables.append(_table(f"render-{truth}", f"Renders vs the truth {TRUTH_TITLES.get(truth, truth)}", truth,
                             metrics, DIFFICULTIES, methods, pq, by_diff, hib, agg, seed,
                             resamples))
    for k, title in (("envmap", "Environment maps vs the true map at the point"),
                     ("sphere", "Sphere protocols (StyleLight's three spheres, Weber et al.'s nine)")):
        sub = records[records["kind"] == k]
        if len(sub):
            truth = sorted(sub["truth"].unique())[0]
            metrics = _metric_order(set(sub["metric"]))
            tables.append(_table(f"{k}", title, truth, metrics, ("all",), methods, pq, by_diff, hib, agg, seed,
                                  resamples))

    tests = []
    for t in tables:
        for metric in t["metrics"]:
            for d in t["difficulties"]:
                qs = set(by_diff[d])
                per = {m: {q: v for q, v in _finite(pq[(t["truth"], metric)].get(m, {})).items() if q in qs}
                       for m in methods}
                per = {m: v for m, v in per.items() if v}
                for r in stats.paired_tests(per, higher_is_better=bool(hib[metric])):
                    tests.append({"table": t["id"], "truth": t["truth"], "metric": metric, "difficulty": d, **r})
        _mark_significance(t, tests)

    return {
        "schema": SCHEMA,
        "dataset": results.get("dataset"),
        "code_version": results.get("code_version"),
        "methods": [{"name": m, "kind": method_kind.get(m, "")} for m in methods],
        "queries": {d: len(v) for d, v in by_diff.items()},
        "statistics": {
            "query_value": "mean of the query's records over objects",
            "cell": "the metric's aggregate over queries: the mean, or the median where its protocol reports "
                    "medians (Weber et al.'s nine spheres)",
            "interval": f"{int(stats.LEVEL * 100)} % percentile bootstrap of that aggregate over queries",
            "resamples": resamples, "seed": seed,
            "test": "Wilcoxon signed-rank (scipy, two-sided, zero differences dropped) on per-query values "
                    "over the queries both methods answered",
            "correction": "Holm over every pair of methods within one table, metric and difficulty",
            "alpha": stats.ALPHA,
            "strict": "a cell is strict when the method answered every query of its difficulty; only strict "
                      "cells are ranked",
        },
        "tables": tables,
        "tests": tests,
        "timing": timing(records, methods),
        "paper": {"label": PAPER_LABEL, "metrics": list(HEADLINE_METRICS), "difficulty": "all",
                  "rows": [{"method": n, "object-mse": o, "full-mse": f} for n, o, f in PAPER_ROWS]},
        "reference_order": reference_order(tables, method_kind),
        "gallery": gallery(renders, methods, by_diff) if renders is not None else [],
    }


def _table(tid, title, truth, metrics, difficulties, methods, pq, by_diff, hib, agg, seed, resamples) -> dict:
    rows = []
    for m in methods:
        cells = {}
        for metric in metrics:
            vals = pq[(truth, metric)].get(m, {})
            for d in difficulties:
                qs = by_diff[d]
                answered = [q for q in qs if q in vals]
                got = [vals[q] for q in answered if math.isfinite(vals[q])]
                strict = len(answered) == len(qs)
                if not got:
                    cells[cell_key(metric, d)] = {"n": 0, "n_total": len(qs), "answered": len(answered),
                                                  "strict": False, "value": None, "mean": None}
                    continue
                iv = stats.bootstrap(got, statistic=agg.get(metric, "mean"), seed=seed, resamples=resamples)
                cells[cell_key(metric, d)] = {**iv.to_json(), "n_total": len(qs), "answered": len(answered),
                                              "strict": strict}
        if any(c["n"] for c in cells.values()):
            rows.append({"method": m, "cells": cells})
    return {"id": tid, "title": title, "truth": truth, "metrics": metrics, "difficulties": list(difficulties),
            "higher_is_better": {k: bool(hib[k]) for k in metrics},
            "statistic": {k: agg.get(k, "mean") for k in metrics},
            "columns": [{"key": cell_key(k, d), "metric": k, "difficulty": d} for k in metrics for d in difficulties],
            "rows": rows}


def _mark_significance(table: dict, tests: list[dict]) -> None:
    """Per column: rank 1 = the best strict mean; each other strict cell is "worse" when the
    paired test against the best is significant after Holm, else "tied" (not distinguishable
    from the best on these queries)."""
    sig = {(t["metric"], t["difficulty"], frozenset((t["a"], t["b"]))): t["significant"]
           for t in tests if t["table"] == table["id"]}
    for col in table["columns"]:
        k, metric, d = col["key"], col["metric"], col["difficulty"]
        strict = [(r["method"], r["cells"][k]["value"]) for r in table["rows"] if r["cells"][k]["strict"]]
        if not strict:
            continue
        sign = -1.0 if table["higher_is_better"][metric] else 1.0
        best = min(strict, key=lambda mv: (sign * mv[1], mv[0]))[0]
        col["best"] = best
        for r in table["rows"]:
            c = r["cells"][k]
            if not c["strict"]:
                c["mark"] = "incomplete"
            elif r["method"] == best:
                c["mark"] = "best"
            else:
                c["mark"] = "worse" if sig.get((metric, d, frozenset((best, r["method"]))), False) else "tied"


def timing(records: pd.DataFrame, methods: list[str]) -> list[dict]:
    """Per method: queries answered, mean predict seconds per query, mean render seconds per
    query (sum over the query's objects of the method's renders), renders and renders per
    second of render time. Render seconds come from the render records (kind "render")."""
    out = []
    for m in methods:
        sub = records[records["method"] == m]
        if not len(sub):
            continue
        per_q = sub.drop_duplicates("query_id")
        # one render per (query, object), compared with every truth: count it once
        rend = sub[sub["kind"] == "render"].drop_duplicates(["query_id", "object"])
        render_s = float(rend["seconds_render"].sum())
        out.append({
            "method": m, "queries": int(per_q["query_id"].nunique()),
            "predict_s_per_query": float(per_q["seconds_predict"].mean()),
            "render_s_per_query": float(render_s / max(1, rend["query_id"].nunique())) if len(rend) else None,
            "renders": int(len(rend)),
            "renders_per_s": float(len(rend) / render_s) if render_s > 0 else None,
        })
    return out


def reference_order(tables: list[dict], method_kind: dict) -> list[dict]:
    """For each render table: the references present ranked by strict object-MSE over all
    queries, and whether that order is the expected ground-truth <= cuboid-gt <= constant-ambient
    (restricted to those present). Reported, never enforced."""
    out = []
    k = cell_key("object-mse", "all")
    for t in tables:
        if not t["id"].startswith("render-") or "object-mse" not in t["metrics"]:
            continue
        vals = {r["method"]: r["cells"][k]["value"] for r in t["rows"]
                if r["cells"][k]["strict"] and (r["method"] in EXPECTED_REFERENCE_ORDER
                                                or method_kind.get(r["method"]) == "reference")}
        ranked = sorted(vals, key=lambda m: (vals[m], m))
        expected = [m for m in EXPECTED_REFERENCE_ORDER if m in vals]
        observed = [m for m in ranked if m in expected]
        holds = all(vals[a] <= vals[b] for a, b in zip(expected, expected[1:]))
        out.append({"table": t["id"], "truth": t["truth"], "metric": "object-mse", "order": ranked,
                    "values": {m: vals[m] for m in ranked}, "expected": expected,
                    "expected_holds": bool(holds) if len(expected) > 1 else None, "observed": observed})
    return out


def gallery(renders: pd.DataFrame, methods: list[str], by_diff: dict) -> list[dict]:
    """One entry per (query, object): the renders side by side, the truths first ("physical",
    then the ground-truth reference), then the methods in leaderboard order. png paths stay
    relative to RESULTS."""
    if renders is None or not len(renders):
        return []
    order = {"physical": 0, "ground-truth": 1}
    rank = {m: i + 2 for i, m in enumerate(m for m in methods if m not in order)}
    out = []
    for (qid, obj), g in renders.groupby(["query_id", "object"], sort=True):
        g = g.assign(_r=[order.get(m, rank.get(m, math.inf)) for m in g["method"]]).sort_values(["_r", "method"])
        first = g.iloc[0]
        out.append({"query_id": str(qid), "object": str(obj), "home": str(first.get("home", "")),
                    "difficulty": str(first.get("difficulty", "")),
                    "renders": [{"method": str(r.method), "png": str(r.png),
                                 "truth": r.method in order} for r in g.itertuples()]})
    return out


def format_value(v) -> str:
    """How a number appears in Markdown and HTML: 4 significant digits (the JSON keeps all)."""
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    return f"{v:.4g}"
