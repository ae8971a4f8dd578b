"""The labelling stage over a dataset: `cuboidmaps label DATASET [--out DIR] [--check] [--json]`.

Output folder (default DATASET/derived/labels):
    split.json                  the dataset's one split by home (splits.py)
    bins.json                   bins searched on the training homes (or a fixed profile)
    labels.parquet              one row per room and viewpoint (label.label_rows)
    homes/H/labels.json         per home: cuboids, faces, lights, alignment, problems, inputs' sha1
    homes/H/panos/P/mask.png    uint16 face-index mask; legend.json; overlay.png
    report.json                 problems, counts, and with --check the scores against the truth
Homes are resumable units: a home whose labels.json records the same inputs' digest is skipped.
Every file is written to a temporary name and renamed.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from cuboidmaps import durable
from cuboidmaps import schema
from cuboidmaps.errors import CuboidmapsError, UsageError

from . import bins as bn
from . import label as lb
from . import splits

DEFAULT_OUT = Path("derived") / "labels"
LABELS_PARQUET = "labels.parquet"
REPORT_JSON = "report.json"


def default_out(dataset: Path) -> Path:
    return dataset / DEFAULT_OUT


def label_dataset(dataset: str | Path, out: str | Path | None = None, *, seed: int = 0,
                  test_fraction: float = 0.1, bins_profile: str = "search", bins_k: int = 3,
                  executor: str = "serial", workers: int = 1, progress: bool = True, check: bool = False) -> dict:
    """Label every home (resuming), then split, bins (`bins_k` per parameter when searched) and
    the labels table; returns the report."""
    root = Path(dataset)
    if not (root / schema.DATASET_JSON).is_file():
        raise UsageError(root, "dataset", "not a dataset folder (no dataset.json)")
    meta = schema.load_dataset_meta(root)
    out = Path(out) if out is not None else default_out(root)
    homes = [h.name for h in schema.home_dirs(root)]
    if not homes:  # before the output folder exists: a refused run writes nothing
        raise CuboidmapsError(root / schema.HOMES_DIR, "", "holds no home folders")
    out.mkdir(parents=True, exist_ok=True)
    durable.remove_temporaries(out)  # what a killed run left
    todo, results = [], {}
    for h in homes:
        digest = lb.inputs_digest(root, h)
        done = out / "homes" / h / lb.HOME_LABELS
        if done.exists():
            prev, probs = schema.read_json(done)
            if not probs and prev.get("inputs_sha1") == digest:
                results[h] = prev
                continue
        todo.append((h, digest))
    if todo:
        _run(root, out, todo, results, executor=executor, workers=workers, progress=progress)
    home_labels = [results[h] for h in homes]
    split = splits.load_or_make_split(out, homes, seed=seed, test_fraction=test_fraction)
    if bins_profile == "search":
        train = lb.training_values([results[h] for h in split["train"]])
        params, missing = {}, []
        for name, values in train.items():
            # fewer distinct training values than bins (a tiny dataset, no lit ceiling in the
            # training homes): that parameter keeps the thesis's bins when k is the thesis's 3,
            # and is left out (no classes) for another k; provenance says which
            if len(set(values.ravel().tolist())) < bins_k * (3 if name in bn.VECTOR_PARAMETERS else 1):
                missing.append(name)
                if bins_k == bn.THESIS_BINS.k:
                    params[name] = bn.THESIS_BINS[name]
            else:
                params[name] = bn.search_parameter(name, values, bins_k)
        bset = bn.BinSet(profile="search", k=bins_k, parameters=params,
                         provenance={"train_homes": len(split["train"]), "split_seed": seed,
                                     "dataset": meta.name,
                                     ("from_thesis" if bins_k == bn.THESIS_BINS.k else "too_few_values"): missing})
    else:
        bset = bn.get_bins_profile(bins_profile)
    bn.write_bins(out / bn.BINS_JSON, bset)
    which = splits.split_of(split)
    rows = []
    for h in homes:
        if not results[h]["rooms"]:
            continue  # nothing labelled (its problems are in the report)
        home, _ = lb.labelled_plan(root / schema.HOMES_DIR / h, results[h])
        rows.extend(lb.label_rows(h, results[h], home, which[h], bset))
    table = pd.DataFrame(rows)
    with durable.atomic_path(out / LABELS_PARQUET) as tmp:  # fsynced, renamed; removed on failure
        table.to_parquet(tmp, index=False)
    problems = [p for hl in home_labels for p in hl["problems"]]
    report = {"dataset": str(root), "out": str(out), "homes": len(homes), "labelled_now": len(todo),
              "rows": len(table), "rooms": int(sum(len(hl["rooms"]) for hl in home_labels)),
              "train_homes": len(split["train"]), "test_homes": len(split["test"]),
              "bins_profile": bset.profile, "problems": problems}
    if check:
        from . import label_check

        report["check"] = label_check.check_dataset(root, out, results)
    schema.write_json(out / REPORT_JSON, report)
    return report


def _run(root: Path, out: Path, todo, results: dict, *, executor: str, workers: int, progress: bool) -> None:
    if executor == "serial" and workers == 1:
        for h, digest in tqdm(todo, desc="label", unit="home", disable=not progress, file=sys.stderr):
            res = lb.label_home(str(root), h, str(out))
            res["inputs_sha1"] = digest
            schema.write_json(out / "homes" / h / lb.HOME_LABELS, res)
            results[h] = res
        return
    from cuboidmaps import executor as ex

    jobs = [ex.Job(key=h, target="cuboidmaps.labeling.label:label_home",
                   kwargs={"dataset": str(root), "home_id": h, "out": str(out)}) for h, _ in todo]
    digests = dict(todo)
    failed = []
    for r in ex.run_jobs(jobs, executor=executor, workers=workers, threads=1):
        if not r.ok:
            failed.append(r)
            continue
        res = r.result
        res["inputs_sha1"] = digests[r.key]
        schema.write_json(out / "homes" / r.key / lb.HOME_LABELS, res)
        results[r.key] = res
    if failed:
        raise CuboidmapsError(out, "homes", "labelling failed for " + ", ".join(f"{r.key} ({r.error})" for r in failed))


def register(sub) -> None:
    p = sub.add_parser("label", help="cuboids, lights and ambient per room; labels.parquet",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--out", default=None, help="output folder (default DATASET/derived/labels)")
    p.add_argument("--check", action="store_true", help="score against the synthetic truth (truth.json)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--seed", type=int, default=0, help="seed of the split by home")
    p.add_argument("--test-fraction", type=float, default=0.1)
    p.add_argument("--bins", default="search", help="'search' (on the training homes) or a fixed profile: "
                                                    + ", ".join(bn.BIN_PROFILES))
    p.add_argument("--bins-k", type=int, default=3, help="bins per parameter when searched (default 3, "
                                                        "the thesis's)")
    p.add_argument("--executor", default="serial", choices=("serial", "local", "ray"))
    p.add_argument("--workers", type=int, default=1)
    p.set_defaults(func=main)


def main(args) -> int:
    if args.bins != "search" and args.bins not in bn.BIN_PROFILES:
        raise UsageError(None, "--bins", f"expected 'search' or one of {', '.join(bn.BIN_PROFILES)}, got {args.bins!r}")
    if args.bins_k < 1:
        raise UsageError(None, "--bins-k", f"must be >= 1, got {args.bins_k}")
    if args.bins_k != 3 and args.bins != "search":
        raise UsageError(None, "--bins-k", f"only with --bins search (the {args.bins!r} profile has fixed bins)")
    if args.workers < 1:
        raise UsageError(None, "--workers", f"must be >= 1, got {args.workers}")
    if not 0 <= args.test_fraction < 1:
        raise UsageError(None, "--test-fraction", f"must be in [0, 1), got {args.test_fraction}")
    if not Path(args.dataset).is_dir():
        raise UsageError(args.dataset, "dataset", "dataset folder not found")
    report = label_dataset(args.dataset, args.out, seed=args.seed, test_fraction=args.test_fraction,
                           bins_profile=args.bins, bins_k=args.bins_k, executor=args.executor, workers=args.workers,
                           progress=not args.json, check=args.check)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        for p in report["problems"]:
            print(f"{p['path']}: {p['field']}: {p['message']}")
        print(f"labelled {report['homes']} homes ({report['labelled_now']} now), {report['rooms']} rooms, "
              f"{report['rows']} rows -> {report['out']}")
        if "check" in report:
            for k, v in report["check"].items():
                if not isinstance(v, (dict, list)):
                    print(f"{k}: {v}")
    return 0


def demo_stage(ctx) -> dict:
    """Demo stage: label the embedded synthetic dataset into ctx.out/labels and score it against
    the generator's truth."""
    rep = label_dataset(ctx.dataset, ctx.out / "labels", seed=ctx.seed, progress=True, check=True)
    keep = ("floorplan_iou", "segmentation_miou", "light_precision", "light_recall", "strength_rel_error_median",
            "ambient_rel_error_median", "dimension_error_median_m", "viewer_face_accuracy")
    return {"rooms": rep["rooms"], "rows": rep["rows"], "problems": len(rep["problems"]),
            "check": {k: rep["check"][k] for k in keep}}
