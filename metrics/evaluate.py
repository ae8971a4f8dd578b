"""`cuboidmaps evaluate`: every method's predictions rendered into every query and scored, as
records with provenance (contract 9; docs/evaluation.md).

Per query (baselines.queries: a point on the destination's floor and a camera looking at it) and
method: the method's map (through `baselines.cli.predict_queries`, or an existing predictions
folder) lights each object in the insertion harness (`metrics.render.render_insertions`,
composited over the camera's view of the destination panorama); the render is scored by every
"render" metric of `metrics.images` against two truths:

- truth "envmap": the same object lit by the true map at the point, i.e. the `ground-truth`
  reference's render (the thesis's pseudo ground truth; always evaluated, whether named or not);
- truth "physical": the object physically inside the synthetic room
  (`datasets.synthetic.truth_renders.true_insertions`; synthetic datasets only).

The predicted map itself is scored against the true map by every "envmap" metric (the
prediction resized to the truth's size, world-aligned, area-filtered) and, with spheres on, by
the sphere protocols (`metrics.spheres`; metric names "<metric>/<sphere>" for StyleLight's three
spheres).

Layout of RESULTS: queries.parquet (the queries evaluated), predictions/<method>/ (predict's
folders), backgrounds/<query>.exr (the camera's view of the destination panorama, where no
physical truth is rendered: with one, the objects are composited over its render of the room
without the object), renders/<method>.<query>.<object>/ (harness outputs),
physical/, spheres/, items/<method>/<query>.json (one (method, query)'s records and renders with
the digest of its inputs: the unit of resume), and at the end records.parquet, renders.parquet,
results.json. A killed run resumes: predictions, renders and sphere renders are cached by their
own digests, and an item whose digest matches is not recomputed. Every column but the measured
seconds is the same for the same inputs.
"""
from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from tqdm import tqdm

from cuboidmaps import durable
from cuboidmaps import hdrio, insertion, provenance, schema
from cuboidmaps.baselines import queries as qs
from cuboidmaps.errors import CuboidmapsError, UsageError

GROUND_TRUTH = "ground-truth"
PHYSICAL = "physical"
TRUTHS = ("envmap", "physical")
RECORDS = "records.parquet"
RENDERS = "renders.parquet"
RESULTS_JSON = "results.json"
QUERIES = "queries.parquet"
RECORD_COLUMNS = ["method", "query_id", "home", "difficulty", "object", "truth", "metric", "value", "higher_is_better",
                  "kind", "aggregate", "metric_version", "seconds_predict", "seconds_render", "dataset_id",
                  "method_config", "code_version", "renderer", "render_settings"]
RENDER_COLUMNS = ["query_id", "home", "difficulty", "object", "method", "png", "exr", "mask"]
#: Bump when the records an item holds would change for the same inputs.
ITEM_VERSION = 1


@dataclass(frozen=True)
class Settings:
    """What the renders and scores are made with (all recorded in results.json).

    objects: names from cuboidmaps.insertion.OBJECTS; width, height: render pixels; samples:
    Cycles samples per pixel of the harness and physical renders; spheres: run the sphere
    protocols; sphere_scale: (0, 1] of each protocol's own resolution (1 = as defined)."""
    objects: tuple[str, ...] = tuple(insertion.OBJECTS)
    width: int = 320
    height: int = 240
    samples: int = 64
    spheres: bool = True
    sphere_scale: float = 1.0
    physical: bool = True

    def check(self) -> "Settings":
        bad = [o for o in self.objects if o not in insertion.OBJECTS]
        if bad or not self.objects:
            raise UsageError(None, "--objects", f"unknown {bad}; expected some of {', '.join(insertion.OBJECTS)}")
        for k in ("width", "height", "samples"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise UsageError(None, f"--{k}", f"must be an integer >= 1, got {v!r}")
        if not 0 < self.sphere_scale <= 1:
            raise UsageError(None, "--sphere-scale", f"must be in (0, 1], got {self.sphere_scale}")
        return self


@dataclass
class MethodSource:
    """Where a method's predictions come from: a folder made earlier (pred_dir given), a run
    folder to load (run_dir), or the registry (`create`)."""
    name: str
    run_dir: Path | None = None
    pred_dir: Path | None = None
    config: dict = field(default_factory=dict)
    kind: str = ""


# ---------------------------------------------------------------- queries
def load_queries(dataset: Path, pairs_dir: Path, queries_path: Path | None, seed: int) -> pd.DataFrame:
    if queries_path is not None:
        return qs.read_queries(queries_path)
    df = qs.make_queries(dataset, pairs_dir, seed=seed)
    if not len(df):
        raise CuboidmapsError(pairs_dir, "queries", "the test split gives no query (no test pair sees free floor)")
    return df


def camera_of(q: dict) -> dict:
    return {"position": [float(q["cam_x"]), float(q["cam_y"]), float(q["cam_z"])], "yaw": float(q["cam_yaw"]),
            "pitch": float(q["cam_pitch"]), "fov": float(q["cam_fov"])}


# ---------------------------------------------------------------- methods and predictions
def resolve_methods(names: list[str], runs: list[Path], predictions: dict[str, Path]) -> list[MethodSource]:
    """The methods to evaluate, the ground-truth reference first (it is the "envmap" truth).

    names: registry names; runs: run folders (RUN/config.json names the method; a run's method
    joins the list when not named); predictions: name -> an existing predictions folder."""
    from cuboidmaps.baselines import cli as bcli
    from cuboidmaps.baselines import method as mt

    by_run = {}
    for r in runs:
        cfg_path = Path(r) / bcli.CONFIG_JSON
        cfg, probs = schema.read_json(cfg_path) if cfg_path.is_file() else (None, [])
        if probs:
            raise CuboidmapsError.from_problems(probs)
        if not isinstance(cfg, dict) or not isinstance(cfg.get("method"), str):
            raise UsageError(r, "--runs", "not a run folder (no config.json naming its method)")
        if cfg["method"] in by_run:
            raise UsageError(r, "--runs", f"two runs of {cfg['method']}: {by_run[cfg['method']][0]} and {r}")
        by_run[cfg["method"]] = (Path(r), cfg)
    order = list(dict.fromkeys([GROUND_TRUTH, *names, *by_run, *predictions]))
    out = []
    for name in order:
        cls = mt.get(name)  # near-miss names for a typo
        src = MethodSource(name, kind=cls.info.kind)
        if name in predictions:
            src.pred_dir = Path(predictions[name])
            meta, _ = schema.read_json(src.pred_dir / bcli.PREDICTION_JSON)
            src.config = (meta or {}).get("run_config", {}) if isinstance(meta, dict) else {}
        elif name in by_run:
            src.run_dir, src.config = by_run[name]
        elif cls.info.trains:
            raise UsageError(None, "--runs", f"{name} trains: give its run folder with --runs RUN "
                                             f"(`cuboidmaps train DATASET --method {name} --out RUN`)")
        out.append(src)
    return out


def create_options(cls, options: dict | None, executor: str, workers: int) -> dict:
    """The options a method is created with: those given for it, plus the executor and workers
    of this evaluation for a method that renders (it lists them in `options_known`)."""
    known = getattr(cls, "options_known", ())
    auto = {k: v for k, v in (("executor", executor), ("workers", workers)) if k in known}
    return {**auto, **(options or {})}


def predict_all(sources: list[MethodSource], query_objs, dataset: Path, out: Path, *, progress: bool,
                method_options: dict | None = None, executor: str = "local", workers: int = 2) -> dict:
    """name -> {query_id: predictions.parquet row (with "pred_dir")}, predicting what no folder
    holds yet (predict_queries resumes by itself)."""
    from cuboidmaps.baselines import cli as bcli
    from cuboidmaps.baselines import method as mt

    got = {}
    for s in sources:
        if s.pred_dir is None:
            s.pred_dir = out / "predictions" / s.name
            if s.run_dir is not None:
                _, method, cfg = bcli.load_run(s.run_dir)
                s.config = cfg
            else:
                cls = mt.get(s.name)
                opts = create_options(cls, (method_options or {}).get(s.name), executor, workers)
                method = cls.create(opts)
                s.config = {"method": s.name, "options": opts}
            bcli.predict_queries(s.name, method, query_objs, s.pred_dir, run_config=s.config, dataset=dataset,
                                 progress=progress)
        table = bcli.read_predictions(s.pred_dir)
        got[s.name] = {r["query_id"]: {**r, "pred_dir": s.pred_dir} for r in table.to_dict("records")}
    return got


def _pred_ok(row) -> bool:
    return row is not None and row["status"] == "ok" and (Path(row["pred_dir"]) / row["map"]).is_file()


# ---------------------------------------------------------------- items
def _item_digest(name: str, q: dict, row: dict, gt_row: dict, settings: Settings, metric_versions: dict,
                 physical: bool) -> str:
    return provenance.config_digest({
        "item": ITEM_VERSION, "method": name, "query": {k: q[k] for k in sorted(q)},
        "map": insertion.file_digest(str(Path(row["pred_dir"]) / row["map"])),
        "truth_map": insertion.file_digest(str(Path(gt_row["pred_dir"]) / gt_row["map"])),
        "settings": asdict(settings), "metrics": metric_versions, "physical": physical,
        "render_version": insertion.RENDER_VERSION})


def _item_path(out: Path, name: str, qid: str) -> Path:
    return out / "items" / name / f"{qid}.json"


def _read_item(path: Path, digest: str) -> dict | None:
    try:
        item = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return item if item.get("digest") == digest else None


def _read_render(res: dict) -> tuple[np.ndarray, np.ndarray]:
    """(composite (H, W, 3) float32, object mask (H, W) bool = coverage >= 0.5)."""
    img = hdrio.read_rgb(res["composite"])
    mask = cv2.imread(str(res["mask"]), cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise CuboidmapsError(res["mask"], "mask", "missing or not a readable PNG")
    return img, mask >= 128


def _resized(m: np.ndarray, shape) -> np.ndarray:
    from cuboidmaps.envmap import panorama_as_map

    if m.shape[:2] == tuple(shape[:2]):
        return m
    return panorama_as_map(m, np.eye(4), int(shape[0]), int(shape[1]))


def _rel(p, out: Path) -> str:
    return Path(os.path.relpath(Path(p).resolve(), out.resolve())).as_posix()


def renderer_id() -> str:
    """The renderer's name and version, read from bpy's package metadata (the driver never
    imports bpy) and the harness's RENDER_VERSION."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        bpy = version("bpy")
    except PackageNotFoundError:  # pragma: no cover - bpy is pinned
        bpy = "unknown"
    return f"Blender {bpy} Cycles (bpy), insertion harness v{insertion.RENDER_VERSION}"


# ---------------------------------------------------------------- the evaluation
def evaluate(dataset, pairs_dir, methods: list[str], out, *, runs=(), predictions: dict | None = None,
             method_options: dict | None = None, queries_path=None, max_queries: int | None = None,
             settings: Settings = Settings(), seed: int = 0, executor: str = "local", workers: int = 2,
             progress: bool = True) -> dict:
    """Evaluate `methods` on the queries of the test split; write RESULTS (module doc) and
    return results.json's dict plus "seconds". method_options: name -> options for the
    methods created here (e.g. {"ground-truth": {"samples": 16}})."""
    from cuboidmaps.metrics import images
    from cuboidmaps.metrics.render import background_view, render_insertions
    from cuboidmaps.metrics.render.harness import save_background

    t_start = time.perf_counter()
    settings = settings.check()
    dataset, pairs_dir, out = Path(dataset), Path(pairs_dir), Path(out)
    meta = schema.load_dataset_meta(dataset)
    from cuboidmaps.baselines.references import has_generator_scene

    # the physical truth rebuilds the generator's scene of the home: only `cuboidmaps synth` datasets
    physical = settings.physical and has_generator_scene(dataset)
    ident = provenance.dataset_identity(dataset)
    code = provenance.code_version()
    renderer = renderer_id()
    sources = resolve_methods(list(methods), [Path(r) for r in runs], dict(predictions or {}))

    qdf = qs.select_queries(load_queries(dataset, pairs_dir, queries_path, seed), max_queries, seed)
    out.mkdir(parents=True, exist_ok=True)
    durable.remove_temporaries(out)  # what a run killed while writing left (the fault suite found .queries.parquet.*.tmp)
    qs.write_queries(out / QUERIES, qdf)
    qrows = qdf.to_dict("records")
    preds = predict_all(sources, qs.to_query_objects(qdf, dataset, pairs_dir), dataset, out, progress=progress,
                        method_options=method_options, executor=executor, workers=workers)

    render_metrics = [m for m in images.METRICS.values() if m.kind == "render"]
    map_metrics = [m for m in images.METRICS.values() if m.kind == "envmap"]
    versions = {m.name: m.version for m in images.METRICS.values()}
    gt = preds[GROUND_TRUTH]

    # which items need work (resume: an item whose inputs' digest matches is kept)
    items, todo, failures = {}, [], []
    for s in sources:
        for q in qrows:
            row, g = preds[s.name].get(q["query_id"]), gt.get(q["query_id"])
            if not _pred_ok(row) or not _pred_ok(g):
                why = (row or {}).get("error") if not _pred_ok(row) else f"{GROUND_TRUTH}: {(g or {}).get('error')}"
                failures.append({"method": s.name, "query_id": q["query_id"], "error": why or "no prediction"})
                continue
            d = _item_digest(s.name, q, row, g, settings, versions, physical)
            it = _read_item(_item_path(out, s.name, q["query_id"]), d)
            if it is None:
                todo.append((s, q, row, d))
            else:
                items[(s.name, q["query_id"])] = it

    # renders of every pending item's objects, the truths' first (every method is scored against them)
    need_q = {q["query_id"]: q for _, q, _, _ in todo}

    def job(name, q, obj, envmap, background):
        return {"id": f"{name}.{q['query_id']}.{obj}", "envmap": envmap, "object": obj,
                "point": [float(q["point_x"]), float(q["point_y"]), float(q["point_z"])],
                "radius": float(q["object_radius"]), "floor_z": float(q["floor_z"]), "camera": camera_of(q),
                "background": background, "width": settings.width, "height": settings.height,
                "samples": settings.samples, "hdr_scale": float(meta.hdr_scale), "home": str(q["home"])}

    phys = {}
    if physical and need_q:
        from cuboidmaps.datasets.synthetic.truth_renders import true_insertions

        pjobs = [job(PHYSICAL, q, obj, None, None) for q in need_q.values() for obj in settings.objects]
        phys = {r["id"]: r for r in true_insertions(dataset, pjobs, out / "physical", executor=executor,
                                                    workers=workers, progress=progress)}
    # The background the objects are composited over: with the physical truth, the room as its
    # render sees it without the object (so a render and the physical truth differ only where the
    # object and its shadow are); else the destination panorama seen by the camera (the thesis's).
    backgrounds = {}
    for qid, q in need_q.items():
        for obj in settings.objects:
            if physical:
                backgrounds[(qid, obj)] = str(phys[f"{PHYSICAL}.{qid}.{obj}"]["background_exr"])
                continue
            path = out / "backgrounds" / f"{qid}.exr"
            if not path.is_file():
                save_background(path, background_view(dataset, q["home"], q["dest_pano"], camera_of(q),
                                                      settings.width, settings.height))
            backgrounds[(qid, obj)] = str(path)

    # every pending item's renders, and the ground truth's of its query (the envmap truth)
    wanted = sorted({(s.name, q["query_id"]) for s, q, _, _ in todo} | {(GROUND_TRUTH, qid) for qid in need_q})
    jobs = [job(name, need_q[qid], obj, str(Path(preds[name][qid]["pred_dir"]) / preds[name][qid]["map"]),
                backgrounds[(qid, obj)]) for name, qid in wanted for obj in settings.objects]
    rendered = {r["id"]: r for r in render_insertions(jobs, out / "renders", executor=executor, workers=workers,
                                                      progress=progress)} if jobs else {}

    sphere_scores = {}
    if settings.spheres and todo:
        from cuboidmaps.metrics import spheres

        pairs = [(str(Path(row["pred_dir"]) / row["map"]), str(Path(gt[q["query_id"]]["pred_dir"]) / gt[q["query_id"]]["map"]))
                 for _, q, row, _ in todo]
        per = [dict() for _ in todo]
        for protocol in spheres.PROTOCOLS:
            for acc, sc in zip(per, spheres.protocol_scores_many(pairs, out / "spheres", protocol=protocol,
                                                                 executor=executor, workers=workers,
                                                                 scale=settings.sphere_scale, progress=progress)):
                acc.update(sc)
        sphere_scores = {(s.name, q["query_id"]): sc for (s, q, _, _), sc in zip(todo, per)}

    for s, q, row, digest in tqdm(todo, desc="scores", unit="item", disable=not progress, file=sys.stderr):
        qid = q["query_id"]
        base = {"method": s.name, "query_id": qid, "home": str(q["home"]), "difficulty": str(q["difficulty"]),
                "seconds_predict": float(row["seconds"]), "dataset_id": ident["digest"],
                "method_config": json.dumps(s.config, sort_keys=True), "code_version": code, "renderer": renderer}
        recs, rends = [], []
        for obj in settings.objects:
            mine = rendered[f"{s.name}.{qid}.{obj}"]
            img, _ = _read_render(mine)
            truths = {"envmap": rendered[f"{GROUND_TRUTH}.{qid}.{obj}"]}
            if physical:
                truths["physical"] = phys[f"{PHYSICAL}.{qid}.{obj}"]
            rset = json.dumps(mine.get("settings", {}), sort_keys=True)
            for truth, tres in truths.items():
                timg, tmask = _read_render(tres)
                for m in render_metrics:
                    v = images.compute(m.name, img, timg, tmask if m.mask == "required" else None)
                    recs.append({**base, "object": obj, "truth": truth, "metric": m.name, "value": v,
                                 "higher_is_better": m.higher_is_better, "kind": m.kind, "aggregate": m.aggregate,
                                 "metric_version": str(m.version), "seconds_render": float(mine["seconds"]),
                                 "render_settings": rset})
            rends.append({"query_id": qid, "home": base["home"], "difficulty": base["difficulty"], "object": obj,
                          "method": s.name, "png": _rel(mine["png"], out), "exr": _rel(mine["composite"], out),
                          "mask": _rel(mine["mask"], out)})
        pmap = hdrio.read_rgb(Path(row["pred_dir"]) / row["map"])
        gmap = hdrio.read_rgb(Path(gt[qid]["pred_dir"]) / gt[qid]["map"])
        for m in map_metrics:
            recs.append({**base, "object": "", "truth": "envmap", "metric": m.name,
                         "value": images.compute(m.name, _resized(pmap, gmap.shape), gmap),
                         "higher_is_better": m.higher_is_better, "kind": m.kind, "aggregate": m.aggregate,
                         "metric_version": str(m.version), "seconds_render": 0.0, "render_settings": ""})
        for key, v in sorted(sphere_scores.get((s.name, qid), {}).items()):
            m = images.get_metric(key.partition("/")[0])
            recs.append({**base, "object": "", "truth": "envmap", "metric": key, "value": float(v),
                         "higher_is_better": m.higher_is_better, "kind": m.kind, "aggregate": m.aggregate,
                         "metric_version": str(m.version), "seconds_render": 0.0,
                         "render_settings": json.dumps({"sphere_scale": settings.sphere_scale})})
        item = {"digest": digest, "records": recs, "renders": rends}
        schema.write_json(_item_path(out, s.name, qid), item)
        items[(s.name, qid)] = item

    # the physical truth's renders for the gallery (already made, or cached from an earlier run)
    phys_rows = []
    if physical:
        for q in qrows:
            for obj in settings.objects:
                d = out / "physical" / f"{PHYSICAL}.{q['query_id']}.{obj}"
                if (d / insertion.FILES["png"]).is_file():
                    phys_rows.append({"query_id": q["query_id"], "home": str(q["home"]),
                                      "difficulty": str(q["difficulty"]), "object": obj, "method": PHYSICAL,
                                      "png": _rel(d / insertion.FILES["png"], out),
                                      "exr": _rel(d / insertion.FILES["composite"], out),
                                      "mask": _rel(d / insertion.FILES["mask"], out)})
    return _assemble(out, sources, items, phys_rows, qrows, failures, settings, ident, code, renderer, physical,
                     time.perf_counter() - t_start)


def _write_parquet(path: Path, df: pd.DataFrame) -> None:
    with durable.atomic_path(path) as tmp:  # fsynced, renamed; removed on failure
        df.to_parquet(tmp, index=False)


def _assemble(out, sources, items, phys_rows, qrows, failures, settings, ident, code, renderer, physical,
              seconds) -> dict:
    from cuboidmaps.metrics import images

    recs = [r for k in sorted(items) for r in items[k]["records"]]
    rec = pd.DataFrame(recs, columns=RECORD_COLUMNS)
    rec = rec.sort_values(["method", "query_id", "object", "truth", "metric"], kind="stable").reset_index(drop=True)
    _write_parquet(out / RECORDS, rec)
    rend = pd.DataFrame([r for k in sorted(items) for r in items[k]["renders"]] + phys_rows, columns=RENDER_COLUMNS)
    rend = rend.sort_values(["query_id", "object", "method"], kind="stable").reset_index(drop=True)
    _write_parquet(out / RENDERS, rend)
    used = sorted(rec["metric"].unique()) if len(rec) else []
    results = {
        "methods": [{"name": s.name, "kind": s.kind, "config": s.config,
                     "run": str(s.run_dir) if s.run_dir else None, "predictions": _rel(s.pred_dir, out)}
                    for s in sources],
        "objects": list(settings.objects),
        "metrics": [{"name": k, **{f: getattr(images.get_metric(k.partition('/')[0]), f)
                                  for f in ("kind", "version", "higher_is_better", "aggregate")}} for k in used],
        "truths": ["envmap", "physical"] if physical else ["envmap"],
        "queries": [{"query_id": q["query_id"], "home": str(q["home"]), "difficulty": str(q["difficulty"])}
                    for q in qrows],
        "settings": asdict(settings), "dataset": ident, "code_version": code, "renderer": renderer,
        "failures": failures, "records": int(len(rec)), "renders": int(len(rend)),
    }
    schema.write_json(out / RESULTS_JSON, results)
    return {**results, "seconds": round(seconds, 2)}


# ---------------------------------------------------------------- the demo stage
#: What the demo evaluates per preset (docs/evaluation.md: measured cost): a seeded subset of
#: queries with Easy and Hard both, objects, render size and samples, the sphere protocols at a
#: fraction of their resolution. `cuboidmaps evaluate` itself defaults to the full settings.
def _ground_truth_demo_options() -> dict:
    from cuboidmaps.baselines import method as mt
    return mt.get(GROUND_TRUTH).demo_options


GT_DEMO = _ground_truth_demo_options()
DEMO_PRESETS = {
    "tiny": {"max_queries": qs.DEMO_QUERIES["tiny"], "method_options": {GROUND_TRUTH: GT_DEMO["tiny"]},
             # no sphere protocols in the tiny preset: their Blender children cost more than the rest of it
             "settings": Settings(objects=("diffuse-sphere",), width=64, height=48, samples=4, spheres=False)},
    "demo": {"max_queries": qs.DEMO_QUERIES["demo"], "method_options": {GROUND_TRUTH: GT_DEMO["demo"]},
             "settings": Settings(objects=("diffuse-sphere", "glossy-sphere"), width=128, height=96, samples=16,
                                  sphere_scale=0.25)},
}


def demo_methods(ctx) -> tuple[list[str], dict[str, Path]]:
    """(registry names to predict here, name -> predictions folder made by the predict stage).
    Here: every registered method that neither trains nor reads another tool's output files
    (kind "adapter"); trained methods come only as the predict stage's folders."""
    from cuboidmaps.baselines import method as mt

    made = {}
    for name, d in ((ctx.results.get("predict") or {}).get("predictions") or {}).items():
        p = Path(d)
        made[name] = p if p.is_absolute() else ctx.out / p
    names = [n for n in mt.names() if n not in made and not mt.get(n).info.trains and mt.get(n).info.kind != "adapter"]
    return names, made


def demo_stage(ctx) -> dict:
    """Demo stage `evaluate`: the demo preset's queries (DEMO_PRESETS) for every method the
    demo has, into ctx.out/evaluate. Returns counts, settings, seconds and the reference order
    on object MSE (reported, never forced)."""
    preset = DEMO_PRESETS.get(ctx.preset, DEMO_PRESETS["demo"])
    pairs_dir = Path((ctx.results.get("pair") or {}).get("pairs_dir") or ctx.out / "pairs")
    names, made = demo_methods(ctx)
    # the predict stage's queries, when it ran (its folders answer exactly those)
    qrel = (ctx.results.get("predict") or {}).get("queries")
    qpath = ctx.out / qrel if qrel and (ctx.out / qrel).is_file() else None
    out = ctx.out / "evaluate"
    res = evaluate(ctx.dataset, pairs_dir, names, out, predictions=made, queries_path=qpath,
                   max_queries=preset["max_queries"],
                   method_options=preset["method_options"],
                   settings=preset["settings"], seed=ctx.seed, executor="local", workers=ctx.workers)
    return {"results": _rel(out, ctx.out), "methods": [m["name"] for m in res["methods"]],
            "method_options": preset["method_options"],
            "queries": len(res["queries"]), "easy": sum(q["difficulty"] == "easy" for q in res["queries"]),
            "hard": sum(q["difficulty"] == "hard" for q in res["queries"]), "records": res["records"],
            "renders": res["renders"], "failures": len(res["failures"]), "settings": asdict(preset["settings"]),
            "seconds": res["seconds"], "files": [_rel(out / RESULTS_JSON, ctx.out)]}
