"""`cuboidmaps methods`, `cuboidmaps train`, `cuboidmaps predict`: every method through one door.

train   DATASET --method NAME --out RUN: `Method.train` on the training split; rerunning resumes.
predict RUN DATASET --out PRED (a trained run; RUN/config.json names the method), or
        predict --method NAME DATASET --out PRED (a method that does not train): the queries
        (`--queries Q.parquet`, else `make_queries` on the test split), one map per query.

PRED holds maps/<query_id>.exr ((H, W, 3) float32, world-aligned equirect), representations/
<query_id>.json (what the method predicted, where it has a form of its own: the cuboid model's
CuboidMap), predictions.parquet (query_id, method, map, representation, seconds, status, error;
one row per query, sorted) and prediction.json (method, its run config, dataset identity, code
version). A query a method cannot answer (an adapter's missing file) is recorded with its error
and the others go on; rerunning skips every query whose map is whole on disk.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from cuboidmaps import durable
from cuboidmaps import hdrio, provenance, schema
from cuboidmaps.errors import CuboidmapsError, UsageError

from . import method as mt
from . import queries as qs

CONFIG_JSON = "config.json"
PREDICTIONS_PARQUET = "predictions.parquet"
PREDICTION_JSON = "prediction.json"
MAPS_DIR = "maps"
REPR_DIR = "representations"
INDEX_COLUMNS = ["query_id", "method", "map", "representation", "seconds", "status", "error"]


def default_pairs(dataset: Path) -> Path:
    return Path(dataset) / "derived" / "pairs"


def parse_options(items: list[str] | None) -> dict:
    """KEY=VALUE strings to a dict; values parsed as JSON when they parse (numbers, true, lists)."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise UsageError(None, "--option", f"expected KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def load_run(run_dir: str | Path) -> tuple[str, mt.Method, dict]:
    """(method name, loaded method, run config) of a run folder."""
    run_dir = Path(run_dir)
    cfg_path = run_dir / CONFIG_JSON
    if not cfg_path.is_file():
        raise UsageError(run_dir, "RUN", "not a run folder (no config.json): train one with `cuboidmaps train`")
    cfg, probs = schema.read_json(cfg_path)
    if probs:
        raise CuboidmapsError.from_problems(probs)
    if not isinstance(cfg, dict) or not isinstance(cfg.get("method"), str):
        raise CuboidmapsError(cfg_path, "method", "expected the name of the method that made the run")
    name = cfg["method"]
    return name, mt.get(name).load(run_dir), cfg


def predict_queries(name: str, method: mt.Method, queries: list[mt.Query], out_dir: str | Path, *,
                    run_config: dict | None = None, dataset: str | Path | None = None,
                    progress: bool = True) -> pd.DataFrame:
    """Every query's map into out_dir (layout in the module docstring); returns the index table.
    Resumes: a query whose map file is whole and recorded is not predicted again."""
    out = Path(out_dir)
    (out / MAPS_DIR).mkdir(parents=True, exist_ok=True)
    info = type(method).info
    index_path = out / PREDICTIONS_PARQUET
    done = {}
    if index_path.is_file():
        prev = pd.read_parquet(index_path)
        done = {r["query_id"]: r for r in prev.to_dict("records")
                if r["status"] == "ok" and r["method"] == name and (out / r["map"]).is_file()}
    todo = [q for q in queries if q.query_id not in done]
    if todo:
        method.prepare(todo)
    rows = dict(done)
    for i, q in enumerate(tqdm(todo, desc=f"predict {name}", unit="query", disable=not progress, file=sys.stderr)):
        if i and i % 20 == 0:  # a killed run keeps what it answered
            _write_index(index_path, rows)
        row = {"query_id": q.query_id, "method": name, "map": "", "representation": "", "seconds": float("nan"),
               "status": "ok", "error": ""}
        t = time.perf_counter()
        try:
            m = mt.check_map(method.predict(q), info, name, q.query_id)
            row["seconds"] = time.perf_counter() - t
            rel = f"{MAPS_DIR}/{q.query_id}.exr"
            hdrio.write_rgb(out / rel, m)
            row["map"] = rel
            rep = method.representation(q)
            if rep is not None:
                rrel = f"{REPR_DIR}/{q.query_id}.json"
                schema.write_json(out / rrel, rep)
                row["representation"] = rrel
        except CuboidmapsError as e:  # this query cannot be answered; the others go on
            row.update(status="error", error="; ".join(str(p) for p in e.problems))
        rows[q.query_id] = row
    table = _write_index(index_path, rows)
    meta = {"method": name, "info": info.to_json(), "run_config": run_config or {},
            "code_version": provenance.code_version(),
            "dataset": provenance.dataset_identity(dataset) if dataset is not None else None,
            "queries": len(table), "ok": int((table["status"] == "ok").sum())}
    schema.write_json(out / PREDICTION_JSON, meta)
    return table


def _write_index(path: Path, rows: dict) -> pd.DataFrame:
    table = pd.DataFrame([rows[k] for k in sorted(rows)], columns=INDEX_COLUMNS)
    with durable.atomic_path(path) as tmp:  # fsynced, renamed; removed on failure
        table.to_parquet(tmp, index=False)
    return table


def read_predictions(pred_dir: str | Path) -> pd.DataFrame:
    path = Path(pred_dir) / PREDICTIONS_PARQUET
    if not path.is_file():
        raise UsageError(pred_dir, "PRED", "not a predictions folder (no predictions.parquet)")
    return pd.read_parquet(path)


def read_prediction_map(pred_dir: str | Path, row) -> np.ndarray:
    """The map of one predictions.parquet row: (H, W, 3) float32."""
    return hdrio.read_rgb(Path(pred_dir) / row["map"])


# ---------------------------------------------------------------- command line
def register(sub) -> None:
    p = sub.add_parser("methods", help="list the registered methods (inputs, training, output)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=main_methods)

    p = sub.add_parser("train", help="train a method on a dataset's training pairs (resumes)")
    p.add_argument("dataset")
    p.add_argument("--method", required=True)
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--pairs", help="pairs folder (default DATASET/derived/pairs)")
    p.add_argument("--labels", help="labels folder with bins.json (default DATASET/derived/labels)")
    p.add_argument("--epochs", type=int)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--weights", help="a torchvision checkpoint to start from (methods that take one)")
    p.add_argument("--option", action="append", metavar="KEY=VALUE", help="a method option (repeatable)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=main_train)

    p = sub.add_parser("predict", help="environment maps of a method at the evaluation queries")
    p.add_argument("args", nargs="+", metavar="[RUN] DATASET", help="a run folder and the dataset, or the "
                                                                   "dataset alone with --method")
    p.add_argument("--method", help="a method that does not train")
    p.add_argument("--out", required=True, help="predictions folder")
    p.add_argument("--pairs", help="pairs folder (default DATASET/derived/pairs)")
    p.add_argument("--queries", help="queries.parquet (default: make_queries on the test split)")
    p.add_argument("--split", default="test")
    p.add_argument("--seed", type=int, default=0, help="seed of the default queries")
    p.add_argument("--option", action="append", metavar="KEY=VALUE", help="a method option (repeatable)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=main_predict)


def main_methods(args) -> int:
    rows = []
    for name in mt.names():
        cls = mt.get(name)
        rows.append({"name": name, **cls.info.to_json()})
    if args.json:
        print(json.dumps({"methods": rows}, indent=1))
    else:
        w = max([len(r["name"]) for r in rows] + [4])
        for r in rows:
            print(f"{r['name'].ljust(w)}  {r['kind']:<9} {'trains' if r['trains'] else '      '}  "
                  f"{r['output'][0]}x{r['output'][1]}  {','.join(r['inputs'])}  {r['description']}")
    return 0


def _dataset(path: str) -> Path:
    root = Path(path)
    if not (root / schema.DATASET_JSON).is_file():
        raise UsageError(root, "DATASET", "not a dataset folder (no dataset.json)")
    return root


def main_train(args) -> int:
    root = _dataset(args.dataset)
    cls = mt.get(args.method)
    if not cls.info.trains:
        raise UsageError(None, "--method", f"{args.method} does not train: use `cuboidmaps predict --method "
                                           f"{args.method} DATASET --out PRED`")
    pairs = Path(args.pairs) if args.pairs else default_pairs(root)
    qs.read_pairs(pairs)  # refuse early, naming the file
    options = parse_options(args.option)
    options["seed"] = args.seed
    if args.epochs is not None:
        if args.epochs < 1:
            raise UsageError(None, "--epochs", f"must be >= 1, got {args.epochs}")
        options["epochs"] = args.epochs
    if args.labels:
        options["labels"] = str(args.labels)
    if args.weights:
        options["weights"] = str(args.weights)
    summary = cls.train(root, pairs, Path(args.out), options)
    if args.json:
        print(json.dumps(summary, indent=1, default=str))
    else:
        for k, v in summary.items():
            if not isinstance(v, (dict, list)):
                print(f"{k}: {v}")
    return 0


def main_predict(args) -> int:
    if args.method:
        if len(args.args) != 1:
            raise UsageError(None, "args", "with --method, give only DATASET")
        root = _dataset(args.args[0])
        cls = mt.get(args.method)
        name, method, run_cfg = args.method, cls.create(parse_options(args.option)), {}
    else:
        if len(args.args) != 2:
            raise UsageError(None, "args", "expected RUN DATASET (or --method NAME DATASET)")
        root = _dataset(args.args[1])
        name, method, run_cfg = load_run(args.args[0])
    pairs = Path(args.pairs) if args.pairs else default_pairs(root)
    if args.queries:
        table = qs.read_queries(args.queries)
    else:
        table = qs.make_queries(root, pairs, split=args.split, seed=args.seed)
    queries = qs.to_query_objects(table, root, pairs)
    if not queries:  # refused before anything is written into PRED
        raise CuboidmapsError(pairs, "queries", f"no queries in split {args.split!r}")
    if not args.queries:
        qs.write_queries(Path(args.out) / qs.QUERIES_PARQUET, table)
    index = predict_queries(name, method, queries, args.out, run_config=run_cfg, dataset=root,
                            progress=not args.json)
    ok = index[index["status"] == "ok"]
    summary = {"method": name, "queries": len(index), "ok": len(ok), "errors": int(len(index) - len(ok)),
               "ms_per_query": round(float(ok["seconds"].median() * 1000), 3) if len(ok) else None,
               "out": str(args.out)}
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        for k, v in summary.items():
            print(f"{k}: {v}")
        for r in index[index["status"] != "ok"].to_dict("records")[:20]:
            print(f"cuboidmaps predict: query {r['query_id']}: {r['error']}", file=sys.stderr)
    return 0 if len(ok) == len(index) else 1
