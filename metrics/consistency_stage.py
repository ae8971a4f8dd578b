"""Demo stage `consistency` (thesis Fig. 4.6, quantitative): every method's maps along the
envmap stage's path, against the Cycles truth, by the temporal-difference error.

The `envmap` stage draws a path across one room (12 points at 1.4 m), renders the room's cuboid
map (lights from truth.json) and the thesis's blend along it and the true maps (Cycles, the
generator's scene). It runs before the methods are trained, so their curves are drawn here,
after `predict`: each registered method answers one query per path point through the method
interface (`baselines.method`: the pair whose destination is the path's room, the point moved
along the path), its maps are brought to the path's size (area-averaged) and all sequences are
compared with `metrics.temporal.compare` against the truth.

Which methods: every registered one that the demo can run, in the registry's order. Adapters
(maps from an outside folder) have nothing to read in the demo; methods that read the
generator's truth (`ground-truth`) would render the truth itself again, which is drawn already;
a trainable method without a run (not trained, or its training failed) is listed under
`skipped` with the reason.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from cuboidmaps import durable, hdrio, schema
from cuboidmaps.baselines import method as mt
from cuboidmaps.errors import CuboidmapsError

from . import temporal

#: The envmap stage's sequences under the names this stage shows them by (the method `cuboid`
#: is the trained model; the envmap stage's `cuboid` is the room's own cuboid from truth.json).
ENVMAP_SEQUENCES = {"cuboid": "room cuboid (truth.json)", "blended": "thesis blend (truth.json)"}
TRUTH = "truth (Cycles)"
#: The figures of each sequence the table and the summary carry.
FIGURES = ("td_map_error_mean", "td_irradiance_error_mean", "map_error_mean", "irradiance_error_mean")


def path_pair(pairs_dir: Path, home: str, room: str) -> dict | None:
    """The pairs.parquet row (a dict) whose destination is `room` of `home`, test split first,
    then by source panorama and passageway; None when no pair looks into that room."""
    table = schema.read_table(Path(pairs_dir) / "pairs.parquet", ["home", "dest_room", "source", "passageway", "split"],
                              "pairs", "run the pair stage first")
    rows = table[(table["home"].astype(str) == str(home)) & (table["dest_room"].astype(str) == str(room))]
    if not len(rows):
        return None
    rows = rows.assign(_order=(rows["split"] != "test").astype(int))
    rows = rows.sort_values(["_order", "source", "passageway"], kind="mergesort")
    return rows.drop(columns="_order").iloc[0].to_dict()


def area_resize(m: np.ndarray, height: int, width: int) -> np.ndarray:
    """An (H, W, 3) float32 map at (height, width) by area averaging (exact box averaging when
    the sizes divide); unchanged when it already has that size."""
    import cv2

    if m.shape[:2] == (height, width):
        return m
    return np.ascontiguousarray(cv2.resize(m, (width, height), interpolation=cv2.INTER_AREA), dtype=np.float32)


def _load_method(cls, name: str, ctx):
    """(method, run config) of a registered method for the demo, or raise CuboidmapsError
    saying why it cannot run (no trained run)."""
    from cuboidmaps.baselines.training import CONFIG_JSON, read_config

    if cls.info.trains:
        runs = (ctx.results.get("train") or {}).get("runs", {})
        run = Path(ctx.out) / runs.get(name, f"train/{name}")
        if not (run / CONFIG_JSON).is_file():
            raise CuboidmapsError(run, "run", f"not trained (no {CONFIG_JSON})")
        return cls.load(run), read_config(run)
    return cls.create(cls.demo_options.get(ctx.preset, {})), {}


def method_sequences(ctx, pair: dict, points: np.ndarray, out: Path, height: int, width: int):
    """Every runnable method's maps at `points` for `pair`: ({name: [(height, width, 3)
    float32]}, {name: seconds per query (median)}, {name: why it was skipped}). Predictions go
    to out/<name>/ (`predict_queries`: resumed, a killed run keeps what it answered)."""
    from cuboidmaps.baselines.cli import predict_queries

    queries = [mt.Query(query_id=f"path_{k:04d}", dataset=Path(ctx.dataset), pairs_dir=Path(ctx.out) / "pairs",
                        pair=pair, point=tuple(float(v) for v in pt)) for k, pt in enumerate(points)]
    seqs, seconds, skipped = {}, {}, {}
    for name in mt.names():
        cls = mt.get(name)
        if cls.info.kind == "adapter":
            skipped[name] = "an adapter: its maps come from an outside folder"
            continue
        if "truth" in cls.info.inputs:
            skipped[name] = "reads the generator's truth: the Cycles truth is drawn already"
            continue
        try:
            method, run_cfg = _load_method(cls, name, ctx)
            index = predict_queries(name, method, queries, out / name, run_config=run_cfg, dataset=ctx.dataset,
                                    progress=False)
        except CuboidmapsError as e:
            skipped[name] = str(e)
            continue
        ok = index[index["status"] == "ok"].set_index("query_id")
        missing = [q.query_id for q in queries if q.query_id not in ok.index]
        if missing:
            skipped[name] = f"{len(missing)} of {len(queries)} path points failed"
            continue
        seqs[name] = [area_resize(hdrio.read_rgb(out / name / ok.loc[q.query_id, "map"]), height, width)
                      for q in queries]
        seconds[name] = round(float(ok["seconds"].median()), 6)
    return seqs, seconds, skipped


def _table(report: dict, seconds: dict) -> list[str]:
    """The Markdown table: one row per sequence against the truth, best temporal-difference
    error first."""
    rows = []
    for name, r in report["sequences"].items():
        if "vs_truth" not in r:
            continue
        v = r["vs_truth"]
        rows.append((v["td_map_error_mean"] if v["td_map_error_mean"] is not None else float("inf"), name, v,
                     r["map_change_mean"]))
    rows.sort(key=lambda x: (x[0], x[1]))

    def f(x):
        return "n/a" if x is None else f"{x:.3f}"

    lines = ["| sequence | TD error, map | TD error, irradiance | per-frame error, map | per-frame error, irradiance "
             "| own change per step | s / query |", "|---|---|---|---|---|---|---|"]
    for _, name, v, change in rows:
        sec = seconds.get(name)
        lines.append(f"| {name} | {f(v['td_map_error_mean'])} | {f(v['td_irradiance_error_mean'])} | "
                     f"{f(v['map_error_mean'])} | {f(v['irradiance_error_mean'])} | {f(change)} | "
                     f"{'' if sec is None else f'{sec:.4f}'} |")
    return lines


def demo_stage(ctx) -> dict:
    """Demo: the envmap stage's path with every runnable method's maps beside the room's cuboid,
    the thesis blend and the Cycles truth, under ctx.out / "consistency": consistency.png (per
    step change and temporal-difference error of each), consistency.md (the table),
    consistency.json (the `compare` report). Returns a small JSON summary."""
    out = Path(ctx.out) / "consistency"
    env = ctx.results.get("envmap")
    path_json = Path(ctx.out) / "envmap" / "path" / "consistency.json"
    if not env or not path_json.is_file():
        raise CuboidmapsError(path_json, "envmap", "the envmap stage's path is missing (run the envmap stage first)")
    rep, problems = schema.read_json(path_json)
    if problems or "sequence_paths" not in rep:
        raise CuboidmapsError(path_json, "sequence_paths", "not an envmap path report of this version (run the "
                                                           "envmap stage again)")
    points = np.asarray(rep["points"], dtype=np.float64)
    height, width = int(rep["height"]), int(rep["width"])
    seqs = {ENVMAP_SEQUENCES.get(k, k) if k != "truth" else TRUTH: [hdrio.read_rgb(p) for p in paths]
            for k, paths in rep["sequence_paths"].items()}
    summary = {"home": env["home"], "room": env["room"], "frames": len(points)}
    pair = path_pair(Path(ctx.out) / "pairs", env["home"], env["room"])
    seconds, skipped = {}, {}
    if pair is None:
        summary["methods_note"] = f"no pair looks into room {env['room']} of {env['home']}: no method can answer there"
    else:
        summary["pair"] = {k: str(pair[k]) for k in ("source", "passageway", "split")}
        ms, seconds, skipped = method_sequences(ctx, pair, points, out, height, width)
        seqs.update(ms)
    truth = TRUTH if TRUTH in seqs else None
    if truth is not None:  # the truth drawn last, as in the envmap stage's plot
        seqs[truth] = seqs.pop(truth)
    report = temporal.compare(seqs, positions=points, truth=truth)
    plot = temporal.plot(report, out / "consistency.png",
                         title=f"{env['home']} room {env['room']}: every method along {len(points)} points")
    schema.write_json(out / "consistency.json", {"points": points.tolist(), "seconds_per_query": seconds,
                                                 "skipped": skipped, "consistency": report})
    files = [plot]
    if truth is not None:
        md = out / "consistency.md"
        lines = [f"# Temporal consistency along the path ({env['home']}, room {env['room']})", "",
                 "Against the true maps rendered by Cycles at the same points. TD error = sum of solid angle x "
                 "|dM - dG| over sum of solid angle x |dG| per step (0: the truth's own changes; a frozen "
                 "sequence scores 1). docs/cuboidmaps.md, \"Temporal consistency\".", "", *_table(report, seconds), ""]
        if skipped:
            lines += ["Not drawn: " + "; ".join(f"{k} ({v})" for k, v in skipped.items()), ""]
        durable.write_text(md, "\n".join(lines))
        files.append(md)
    else:
        summary["truth_note"] = env.get("path", {}).get("truth_note") or "no true maps along the path"
    summary["sequences"] = {name: ({m: (None if r["vs_truth"].get(m) is None else round(r["vs_truth"][m], 5))
                                    for m in FIGURES} if "vs_truth" in r else
                                   {"map_change_mean": round(r["map_change_mean"], 5)})
                            for name, r in report["sequences"].items()}
    summary["seconds_per_query"] = seconds
    summary["skipped"] = skipped
    summary["files"] = [str(Path(p).relative_to(ctx.out)) for p in files]
    print(f"[consistency] {len(seqs)} sequences along {len(points)} points -> {plot}", file=sys.stderr, flush=True)
    return summary
