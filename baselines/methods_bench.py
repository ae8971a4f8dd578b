"""`cuboidmaps bench methods [--json] [--quick]`: what each registered method costs.

For every method of the registry, on the tiny analytic dataset (six homes, labelled and paired
in a temporary folder, no Blender; the same data as the tests' `tiny_pairs`):
- ms per query, predict only: a freshly loaded method (trained, created, or fed the adapters'
  example files) answers every query once, after one warm-up call on another instance (so
  process-wide caches are warm and the method's own per-pair caches are not); the median over
  queries, and the slowest;
- training seconds per epoch, for methods that train: the median of the epochs' wall seconds
  the training loop records in the run's checkpoint (`training.read_checkpoint`), with each
  method's tiny demo options and 2 epochs (1 with --quick);
- ni_pp_over_cuboid: Neural Illumination++'s ms per query over the cuboid model's (both whole
  predictions, network and map), the thesis's speed comparison; null if either did not run.
`ground-truth` needs a generator scene, which the analytic dataset has not: without --quick it
is measured on one home of the tiny synth preset instead (Blender), at its panoramas' camera
centres, with its default settings (256 wide, 64 spp); `prepare_s_per_query` is the Cycles time
(one job per home) per query, `ms_per_query` the cached read.
"""
from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

from tqdm import tqdm

from . import adapters, training
from . import method as mt
from . import queries as qs
from .references import has_generator_scene


def tiny_dataset(folder: Path) -> tuple[Path, Path]:
    """(dataset, pairs_dir): the six-home analytic dataset, labelled and paired under folder."""
    from cuboidmaps.labeling import label_stage, pair_stage
    from cuboidmaps.testing import make_tiny_dataset

    root = make_tiny_dataset(folder / "ds", homes=6)
    label_stage.label_dataset(root, progress=False)
    pair_stage.pair_dataset(root, progress=False)
    return root, root / pair_stage.DEFAULT_OUT


def synthetic_queries(folder: Path) -> list[mt.Query]:
    """One home of the tiny synth preset (Cycles), a query at each panorama's camera centre."""
    from cuboidmaps import schema
    from cuboidmaps.datasets.synthetic import generate as gen

    root = folder / "synth"
    gen.generate(root, gen.resolve_config("tiny", homes=1), executor="local", workers=2, progress=False)
    out = []
    for home in schema.home_dirs(root):
        for pano in sorted((home / schema.PANOS_DIR).iterdir()):
            pose = schema.load_pose(pano)
            out.append(mt.Query(f"{home.name}-{pano.name}", root, folder, {"home": home.name},
                                tuple(float(v) for v in pose[:3, 3])))
    return out


def measure_truth(name: str, queries: list[mt.Query], work: Path) -> dict:
    """A truth-reading reference on synthetic queries: Cycles time per query, then the reads."""
    cls = mt.get(name)
    method = cls.create({"cache": str(work / "cache")})
    t = time.perf_counter()
    method.prepare(queries)
    prep = (time.perf_counter() - t) / len(queries)
    times = []
    for q in queries:
        t = time.perf_counter()
        mt.check_map(method.predict(q), cls.info, name, q.query_id)
        times.append(time.perf_counter() - t)
    return {"status": "ok (tiny synth home)", "queries": len(queries), "prepare_s_per_query": round(prep, 3),
            "ms_per_query": round(1000 * statistics.median(times), 3), "ms_max": round(1000 * max(times), 3)}


def _ready(name: str, cls, root: Path, pairs: Path, queries: list[mt.Query], work: Path, epochs: int):
    """A factory of fresh instances of the method, and its training figures (or None)."""
    if cls.info.trains:
        run = work / "run"
        t = time.perf_counter()
        cls.train(root, pairs, run, {**cls.demo_options.get("tiny", {}), "epochs": epochs, "seed": 0})
        wall = time.perf_counter() - t
        done = training.checkpoints(run)
        history = training.read_checkpoint(done[max(done)])["history"]
        per_epoch = statistics.median(float(h["seconds"]) for h in history)
        return (lambda: cls.load(run)), {"train_s_per_epoch": per_epoch, "train_wall_s": wall,
                                         "epochs": len(history)}
    if cls.info.kind == "adapter":
        for q in queries:
            adapters.write_example(name, q, work / "in")
        return (lambda: cls.create({"root": str(work / "in")})), None
    return (lambda: cls.create({})), None


def measure(name: str, root: Path, pairs: Path, queries: list[mt.Query], work: Path, epochs: int,
            synthetic=None) -> dict:
    """One row of the table for method `name`; `synthetic()` gives queries in a synth home."""
    cls = mt.get(name)
    row = {"method": name, "kind": cls.info.kind, "trains": cls.info.trains,
           "output": f"{cls.info.output[0]}x{cls.info.output[1]}"}
    if "truth" in cls.info.inputs and not has_generator_scene(root):
        if synthetic is None:
            return {**row, "status": "skipped (--quick): no generator scene in the analytic dataset"}
        return {**row, **measure_truth(name, synthetic(), work)}
    make, train = _ready(name, cls, root, pairs, queries, work, epochs)
    if train:
        row.update({k: round(v, 4) if isinstance(v, float) else v for k, v in train.items()})
    warm = make()
    warm.prepare(queries[-1:])
    warm.predict(queries[-1])
    method = make()
    method.prepare(queries)
    times = []
    for q in queries:
        t = time.perf_counter()
        m = method.predict(q)
        times.append(time.perf_counter() - t)
        mt.check_map(m, cls.info, name, q.query_id)
    row.update({"status": "ok", "queries": len(times), "ms_per_query": round(1000 * statistics.median(times), 3),
                "ms_max": round(1000 * max(times), 3)})
    return row


def run(args) -> dict:
    import torch

    epochs = 1 if getattr(args, "quick", False) else 2
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-methods-") as tmp:
        tmp = Path(tmp)
        root, pairs = tiny_dataset(tmp)
        queries = qs.to_query_objects(qs.make_queries(root, pairs, split=None), root, pairs)
        synth: list[mt.Query] = []

        def synthetic():
            if not synth:
                synth.extend(synthetic_queries(tmp))
            return synth

        for name in tqdm(mt.names(), desc="bench methods", unit="method", file=sys.stderr):
            work = tmp / "work" / name
            work.mkdir(parents=True)
            rows.append(measure(name, root, pairs, queries, work, epochs,
                                None if getattr(args, "quick", False) else synthetic))
    ok = [r for r in rows if str(r.get("status", "")).startswith("ok")]
    ms = {r["method"]: r["ms_per_query"] for r in ok}
    ratio = ms["ni++"] / ms["cuboid"] if ms.get("ni++") and ms.get("cuboid") else None
    return {"table": rows,
            "ms_per_query": ms, "ni_pp_over_cuboid": ratio,
            "train_s_per_epoch": {r["method"]: r["train_s_per_epoch"] for r in ok if "train_s_per_epoch" in r},
            "dataset": "analytic tiny (6 homes, every pair, 2 queries per pair)", "queries": len(queries),
            "epochs_trained": epochs, "torch_threads": torch.get_num_threads(),
            "note": "predict only, one query at a time, median over queries; train seconds per epoch from the "
                    "training loop's history"}
