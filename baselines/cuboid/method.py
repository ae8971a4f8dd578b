"""The cuboid model as a method (`cuboid` in the registry): train, evaluate, predict.

`CuboidMethod.train(dataset, pairs_dir, run_dir, options)` checks every input (bins.json,
pairs.parquet labels, every crop) before it writes anything, trains through
`baselines.training.run_training` (config.json, per-epoch checkpoints, resume) on the training
split less its validation homes (`val_fraction` of the training homes, seeded, by home), with
every head starting at the fitting pairs' log class prior (`prior_init`), scores the validation
homes after every epoch and chooses the best epoch by that score (RUN/selection.json; the test
split chooses nothing), then scores that epoch's checkpoint on the test split (report.py:
Table 4.1 as CSV / Markdown, confusion matrices, label distributions, under RUN/eval/) and
writes each test pair's predicted CuboidMap placed at its passageway's anchor
(RUN/eval/cuboids/<pair id>.json). `load(run_dir)` (the chosen epoch) gives a method whose
`predict(query)` renders the predicted cuboid's environment map at the query's point (world-aligned equirect,
HDR units of the bins) and whose `representation(query)` is that CuboidMap's JSON.

Options (KEY=VALUE on the command line; all recorded in config.json): see `DEFAULTS`.
"""
from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from cuboidmaps import provenance
from cuboidmaps.cuboidmap import CuboidMap, render_envmap
from cuboidmaps.labeling.classes_to_cuboid import Bins, cuboid_from_classes
from cuboidmaps.errors import CuboidmapsError, UsageError
from cuboidmaps.labeling import bins as lbins
from cuboidmaps.schema import write_json

from .. import training
from ..method import Method, MethodInfo, Query, nearest
from ..queries import pair_id
from . import data, model as net, report

#: Every option and its default: the thesis's recipe (§3.3.2) where it has one.
DEFAULTS: dict[str, Any] = {
    "epochs": 50,             # thesis: 50
    "batch_size": 20,         # thesis: 20
    "lr": 2e-4,               # thesis: Adam, 0.0002 ...
    "lr_step": 15,            # ... halved every 15 epochs
    "lr_gamma": 0.5,
    "input_size": 224,        # px, square; crops are area-resized once
    "input": "ldr",           # "ldr" (the thesis's tone-mapped crop) or "hdr" (log1p(hdr / 1000))
    "flip": 0.5,              # probability of a horizontal flip (left / right labels swap); 0 = off
    "class_weights": "none",  # "none" or "balanced" (n / (k (count + 1)) per task, training labels)
    "weights": None,          # a torchvision ResNet-18 checkpoint for the trunk (None: from scratch)
    "labels": None,           # labels folder with bins.json (None: data.default_labels_dir)
    "threads": training.DEFAULT_THREADS,
    "workers": 0,             # DataLoader worker processes (crops are in memory: 0 is fastest here)
    "prior_init": True,       # heads start at the training classes' log prior (model.init_heads_to_prior)
    "val_fraction": 0.15,     # training homes held out to choose the epoch (data.validation_homes); 0: last epoch
}
CHOICES = {"input": ("ldr", "hdr"), "class_weights": ("none", "balanced")}
EVAL_DIR = "eval"
#: RUN/selection.json: the epoch chosen on the validation homes and every epoch's validation score
#: (config.json is the run's identity and cannot change after training; the checkpoints' history
#: holds the same figures, and load() chooses from them).
SELECTION_JSON = "selection.json"
CUBOIDS_DIR = "cuboids"
MIN_INPUT = 64  # ResNet-18 downsamples 32x: below 64 px the last stage is 1x1 and batch norm breaks


def check_options(options: Mapping[str, Any]) -> dict:
    """DEFAULTS updated with options; UsageError naming the option for an unknown or bad one."""
    opts = dict(DEFAULTS)
    opts["seed"] = 0
    for k, v in options.items():
        if k not in opts:
            near = nearest(k, opts)
            raise UsageError(None, f"--option {k}", f"unknown option of the cuboid model"
                             + (f"; did you mean {', '.join(near)}?" if near else f"; known: {', '.join(sorted(opts))}"))
        opts[k] = v

    def integer(name, lo):
        v = opts[name]
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise UsageError(None, f"--option {name}", f"expected an integer >= {lo}, got {v!r}")

    for name, lo in (("epochs", 1), ("batch_size", 2), ("lr_step", 1), ("input_size", MIN_INPUT), ("threads", 1),
                     ("workers", 0), ("seed", 0)):
        integer(name, lo)
    for name in ("lr", "lr_gamma", "flip"):
        v = opts[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 <= v and (name != "flip" or v <= 1)) \
                or (name != "flip" and v <= 0):
            raise UsageError(None, f"--option {name}", f"expected a positive number{' in [0, 1]' if name == 'flip' else ''}, "
                                                      f"got {v!r}")
        opts[name] = float(v)
    if not isinstance(opts["prior_init"], bool):
        raise UsageError(None, "--option prior_init", f"expected true or false, got {opts['prior_init']!r}")
    v = opts["val_fraction"]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 1:
        raise UsageError(None, "--option val_fraction", f"expected a number in [0, 1), got {v!r}")
    opts["val_fraction"] = float(v)
    for name, allowed in CHOICES.items():
        if opts[name] not in allowed:
            raise UsageError(None, f"--option {name}", f"expected one of {', '.join(allowed)}, got {opts[name]!r}")
    return opts


def _file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _loader(ds, batch_size: int, generator: torch.Generator | None, workers: int, shuffle: bool):
    return torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=shuffle, generator=generator,
                                       num_workers=workers, drop_last=False)


def make_train_epoch(train_ds: data.PairsDataset, opts: dict, weights, val_ds: data.PairsDataset | None = None,
                     val_majority: np.ndarray | None = None):
    """The epoch function run_training calls: shuffled batches, flips from the epoch's
    generator, summed cross-entropy, Adam step. Figures: loss (mean per batch), images,
    data_seconds (waiting for batches), step_seconds (forward, backward, step), cpu_seconds
    (process CPU time of the epoch, all threads: on a shared machine it says what wall time hides)
    and, with val_ds, val_mean_accuracy (the epoch's weights on the validation homes, Table 4.1's
    mean over non-empty cells; None when no cell is labelled) and val_majority_mean_accuracy
    (val_majority, the fitting pairs' majority classes, on the same cells). They go into the
    checkpoint's history, so a resumed run chooses from every epoch's figure."""

    def train_epoch(model, optimizer, epoch, gen):
        loader = _loader(train_ds, opts["batch_size"], gen, opts["workers"], shuffle=True)
        total, batches, images, wait, step = 0.0, 0, 0, 0.0, 0.0
        cpu0 = time.process_time()
        it = iter(loader)
        while True:
            t0 = time.perf_counter()
            try:
                x, y = next(it)
            except StopIteration:
                break
            t1 = time.perf_counter()
            if opts["flip"] > 0:
                x, y = data.flip_batch(x, y, torch.rand(len(y), generator=gen) < opts["flip"])
            optimizer.zero_grad()
            loss = net.loss(model(data.normalise(x)), y, weights)
            loss.backward()
            optimizer.step()
            total += loss.item()
            batches += 1
            images += len(y)
            wait += t1 - t0
            step += time.perf_counter() - t1
        figures = {"loss": total / max(batches, 1), "images": images, "data_seconds": wait, "step_seconds": step,
                   "cpu_seconds": time.process_time() - cpu0}
        if val_ds is not None and len(val_ds):
            figures.update(validation_scores(model, val_ds, val_majority))
        return figures

    return train_epoch


def validation_scores(model, val_ds: data.PairsDataset, majority: np.ndarray) -> dict:
    """{"val_mean_accuracy", "val_majority_mean_accuracy"} of the model on val_ds (eval mode;
    the caller's train mode is restored)."""
    was_training = model.training
    pred = predict_dataset(model, val_ds)
    model.train(was_training)
    sc = report.score(pred, majority, val_ds.labels.numpy(), val_ds.difficulty)["all"]
    return {"val_mean_accuracy": report.finite_or_none(report.mean_accuracy(sc["model"])),
            "val_majority_mean_accuracy": report.finite_or_none(report.mean_accuracy(sc["majority"]))}


def best_epoch(history: list[dict]) -> int:
    """The epoch whose val_mean_accuracy is highest (ties: the earliest); the last epoch when
    no epoch has one (val_fraction=0). history: run_training's, one dict per epoch."""
    scored = [(h["val_mean_accuracy"], -h["epoch"]) for h in history if h.get("val_mean_accuracy") is not None]
    if not scored:
        return int(history[-1]["epoch"])
    return -max(scored)[1]


def run_history(run_dir: Path) -> list[dict]:
    """The history of the run's last checkpoint (every epoch's figures); CuboidmapsError when
    there is none."""
    done = training.checkpoints(run_dir)
    if not done:
        raise CuboidmapsError(Path(run_dir) / training.CHECKPOINT_DIR, "", "no checkpoint in this run folder "
                                                                          "(train first)")
    return list(training.read_checkpoint(done[max(done)])["history"])


def predict_dataset(model, ds: data.PairsDataset, batch_size: int = 20) -> np.ndarray:
    """(N, len(TASKS)) int64 predicted classes of a dataset's pairs (eval mode, no grad)."""
    model.eval()
    out = []
    with torch.no_grad():
        for x, _y in _loader(ds, batch_size, None, 0, shuffle=False):
            out.append(net.predict_classes(model(data.normalise(x))).numpy())
    return np.concatenate(out) if out else np.zeros((0, len(data.TASKS)), dtype=np.int64)


def classes_dict(pred: np.ndarray) -> dict:
    """A predicted class vector (len(TASKS),) as cuboid_from_classes's argument."""
    c: dict = {"ambient": {}, "light_presence": {}, "light_size": {}, "light_strength": {}}
    key = {"ambient": "ambient", "light": "light_presence", "light_size": "light_size", "strength": "light_strength"}
    for j, (prm, face) in enumerate(data.TASKS):
        v = int(pred[j])
        if prm == "size":
            c["size"] = v
        else:
            c[key[prm]][face] = bool(v) if prm == "light" else v
    return c


def pair_cuboid(pred: np.ndarray, query: Query, bins: Bins) -> CuboidMap:
    """The predicted cuboid of a pair, placed at its passageway's anchor (thesis §3.4.1), its
    front wall on the passageway's wall, looking away from the source camera."""
    view = data.view_direction(query.passageway.segment, query.pose[:3, 3])
    return cuboid_from_classes(classes_dict(pred), view_dir=view, anchor=query.anchor, bins=bins)


class CuboidMethod(Method):
    name = "cuboid"
    info = MethodInfo(inputs=("ldr_crop", "hdr_crop", "pose", "passageway", "point", "depth"), trains=True,
                      output=(128, 256), kind="model",
                      description="the thesis's cuboid model: ResNet-18 classifies the room's cuboid "
                                  "(size, per-face ambient and lights) from the crop; rendered at the point",
                      reference="K. Joseph, SFU 2021, §3.3.2-3.4")
    #: Demo budgets (docs/training.md), chosen by time alone (never by test accuracy): tiny is a
    #: smoke run; demo is 12 epochs at 128 px: 7.2 CPU seconds an epoch on one thread for the
    #: demo's 186 fitting and 28 validation pairs (87 CPU s, 132 s wall for the 12 at load 3),
    #: well within 3 minutes on 2 cores. One thread: on a shared machine two threads spin waiting for
    #: each other (measured: 3.6x the CPU per step at load 13).
    #: The tiny preset's training split is one home (validation needs two): its one epoch is the
    #: chosen one anyway, so no validation there.
    demo_options = {"tiny": {"epochs": 1, "input_size": 64, "threads": 1, "val_fraction": 0.0},
                    "demo": {"epochs": 12, "input_size": 128, "threads": 1}}

    def __init__(self, model: net.CuboidNet, config: dict, bins: Bins, run_dir: Path | None = None):
        self.model = model.eval()
        self.config = config
        self.bins = bins
        self.run_dir = run_dir
        self._pred_cache: dict[str, np.ndarray] = {}

    # -------------------------------------------------- training
    @classmethod
    def train(cls, dataset: Path, pairs_dir: Path, run_dir: Path, options: Mapping[str, Any]) -> dict:
        # how the call reports, not options of the run: progress bars; figures (False: tables only)
        progress = bool(options.get("progress", True))
        figures = bool(options.get("figures", True))
        opts = check_options({k: v for k, v in options.items() if k not in ("progress", "figures")})
        dataset, pairs_dir, run_dir = Path(dataset), Path(pairs_dir), Path(run_dir)
        labels_dir = Path(opts["labels"]) if opts["labels"] else data.default_labels_dir(dataset, pairs_dir)
        space = data.load_label_space(labels_dir)
        size, kind = opts["input_size"], opts["input"]
        train_ds = data.PairsDataset(pairs_dir, space, split="train", size=size, input_kind=kind)
        test_ds = data.PairsDataset(pairs_dir, space, split="test", size=size, input_kind=kind)
        if len(train_ds) < 2:
            raise CuboidmapsError(pairs_dir / "pairs.parquet", "split", f"{len(train_ds)} training pairs; need >= 2")
        # the validation homes come from the training split only: the test split chooses nothing
        homes = train_ds.table["home"].astype(str).to_numpy()
        val_homes = data.validation_homes(homes, opts["val_fraction"], opts["seed"])
        if opts["val_fraction"] > 0 and not val_homes:
            raise CuboidmapsError(pairs_dir / "pairs.parquet", "home", f"the training split has "
                                  f"{len(set(homes))} home(s): validation needs 2; use --option val_fraction=0")
        held = np.isin(homes, val_homes)
        fit_ds = data.subset(train_ds, np.flatnonzero(~held))
        val_ds = data.subset(train_ds, np.flatnonzero(held)) if val_homes else None
        if len(fit_ds) < 2:
            raise CuboidmapsError(pairs_dir / "pairs.parquet", "split", f"{len(fit_ds)} training pairs outside the "
                                  f"validation homes; need >= 2 (lower val_fraction)")
        weights_digest = None
        if opts["weights"]:
            net.load_trunk_weights(net.build_model(space), opts["weights"])  # refuse a bad file before RUN exists
            weights_digest = _file_digest(Path(opts["weights"]))
        epochs, seed = opts["epochs"], opts["seed"]
        recorded = {k: v for k, v in opts.items() if k not in ("epochs", "seed", "labels", "weights")}
        config = {"method": cls.name, "options": recorded, "weights_digest": weights_digest,
                  "classes": space.classes, "bins": space.bins_json,
                  "dataset": provenance.dataset_identity(dataset),
                  "pairs_digest": _file_digest(pairs_dir / "pairs.parquet"),
                  "train_pairs": len(train_ds), "test_pairs": len(test_ds), "threads": opts["threads"],
                  "val_homes": val_homes, "fit_pairs": len(fit_ds), "val_pairs": 0 if val_ds is None else len(val_ds),
                  "paths": {"dataset": str(dataset), "pairs": str(pairs_dir), "labels": str(labels_dir),
                            "weights": opts["weights"]}}
        cw = data.class_weights(fit_ds.labels, space) if opts["class_weights"] == "balanced" else None
        prior = data.log_prior(fit_ds.labels, space)
        fit_majority = data.majority_classes(fit_ds.labels, space)

        def build(cfg):
            model = net.build_model(space, opts["weights"])
            if opts["prior_init"]:
                net.init_heads_to_prior(model, prior)
            optimizer = torch.optim.Adam(model.parameters(), lr=opts["lr"])
            sched = torch.optim.lr_scheduler.StepLR(optimizer, step_size=opts["lr_step"], gamma=opts["lr_gamma"])
            return model, optimizer, sched

        res = training.run_training(run_dir, config, build,
                                    make_train_epoch(fit_ds, opts, cw, val_ds, fit_majority), epochs=epochs,
                                    seed=seed, progress=progress)
        best = best_epoch(res["history"])
        best_rec = next(h for h in res["history"] if h["epoch"] == best)
        selection = {"best_epoch": best, "by": "val_mean_accuracy" if val_ds is not None else "last epoch",
                     "val_homes": val_homes, "val_pairs": config["val_pairs"],
                     "val_mean_accuracy": best_rec.get("val_mean_accuracy"),
                     "val_majority_mean_accuracy": best_rec.get("val_majority_mean_accuracy"),
                     "per_epoch": [{"epoch": h["epoch"], "val_mean_accuracy": h.get("val_mean_accuracy")}
                                   for h in res["history"]]}
        write_json(run_dir / SELECTION_JSON, selection)
        ev = evaluate_run(run_dir, train_ds, test_ds, space, dataset, pairs_dir, epoch=best, figures=figures)
        return {"mean_accuracy": ev["mean_accuracy"], "majority_mean_accuracy": ev["majority_mean_accuracy"],
                "easy_mean_accuracy": ev["easy_mean_accuracy"], "hard_mean_accuracy": ev["hard_mean_accuracy"],
                "epochs": res["epochs"], "best_epoch": best, "selected_by": selection["by"],
                "val_mean_accuracy": selection["val_mean_accuracy"],
                "val_majority_mean_accuracy": selection["val_majority_mean_accuracy"],
                "val_homes": val_homes, "val_pairs": config["val_pairs"],
                "train_seconds": round(res["train_seconds"], 3),
                "train_cpu_seconds": round(sum(h.get("cpu_seconds", 0.0) for h in res["history"]), 3),
                "table": ev["table"], "run": str(run_dir), "train_pairs": len(train_ds), "test_pairs": len(test_ds),
                "test_easy": ev["n_easy"], "test_hard": ev["n_hard"], "files": ev["files"]}

    # -------------------------------------------------- loading and predicting
    @classmethod
    def load(cls, run_dir: Path) -> "CuboidMethod":
        run_dir = Path(run_dir)
        path = run_dir / training.CONFIG_JSON
        cfg = training.read_config(run_dir, cls.name)
        for key in ("classes", "bins", "options"):
            if not isinstance(cfg.get(key), dict):
                raise CuboidmapsError(path, key, "missing: not a cuboid model run")
        binset, probs = lbins.parse_bins(cfg["bins"], f"{path}: bins")
        if probs:
            raise CuboidmapsError.from_problems(probs)
        model = net.build_model(cfg["classes"])
        training.load_weights(run_dir, model, best_epoch(run_history(run_dir)))
        return cls(model, cfg, Bins.from_json(binset.to_json(), str(path)), run_dir)

    def pair_prediction(self, query: Query) -> np.ndarray:
        """(len(TASKS),) int64 predicted classes of the query's pair (cached per pair)."""
        key = pair_id(query.pair)
        if key not in self._pred_cache:
            o = self.config["options"]
            kind = o["input"]
            x = data.read_crop(query.pairs_dir, str(query.pair["crop_ldr" if kind == "ldr" else "crop_hdr"]), kind,
                               o["input_size"])
            with torch.no_grad():
                out = self.model(data.normalise(torch.from_numpy(x)[None]))
            self._pred_cache[key] = net.predict_classes(out)[0].numpy()
        return self._pred_cache[key]

    def cuboid(self, query: Query) -> CuboidMap:
        return pair_cuboid(self.pair_prediction(query), query, self.bins)

    def predict(self, query: Query) -> np.ndarray:
        h, w = self.info.output
        return render_envmap(self.cuboid(query), query.point_array, h, w)

    def representation(self, query: Query) -> dict:
        return self.cuboid(query).to_json()


def evaluate_run(run_dir: Path, train_ds: data.PairsDataset, test_ds: data.PairsDataset, space: data.LabelSpace,
                 dataset: Path, pairs_dir: Path, epoch: int | None = None, figures: bool = True,
                 write: bool = True) -> dict:
    """Scores a run's checkpoint (`epoch`, or the validation's best_epoch) on the test split into RUN/eval/
    (tables, scores.json, one CuboidMap per test pair, and the PNGs unless `figures` is False);
    returns the mean accuracies. write=False: the accuracies only, nothing written (the sweep)."""
    model = net.build_model(space)
    training.load_weights(run_dir, model, best_epoch(run_history(run_dir)) if epoch is None else epoch)
    pred = predict_dataset(model, test_ds)
    maj = data.majority_classes(train_ds.labels, space)
    scores = report.score(pred, maj, test_ds.labels.numpy(), test_ds.difficulty)
    out = Path(run_dir) / EVAL_DIR
    res = {"mean_accuracy": report.finite_or_none(report.mean_accuracy(scores["all"]["model"])),
           "majority_mean_accuracy": report.finite_or_none(report.mean_accuracy(scores["all"]["majority"])),
           "easy_mean_accuracy": report.finite_or_none(report.mean_accuracy(scores["easy"]["model"])),
           "hard_mean_accuracy": report.finite_or_none(report.mean_accuracy(scores["hard"]["model"])),
           "n_easy": scores["easy"]["n"], "n_hard": scores["hard"]["n"]}
    if not write:
        return res
    paths = report.write_tables(scores, out)
    report.write_scores_json(out / "scores.json", scores)
    res["table"] = str(paths["md"])
    res["files"] = [str(p) for p in (paths["md"], paths["csv"])]
    _write_cuboids(out / CUBOIDS_DIR, pred, test_ds, space, dataset, pairs_dir)
    if not figures:
        return res
    names = {"size": lbins.class_names("cuboid_dimension", space.classes["size"]),
             "ambient": lbins.class_names("ambient", space.classes["ambient"]), "light": ("no", "yes"),
             "strength": lbins.class_names("light_strength", space.classes["strength"]),
             "light_size": lbins.class_names("wall_light_size", space.classes["light_size"])}
    figs = report.confusion_figures(pred, test_ds.labels.numpy(), space, names, out)
    figs += report.distribution_figures(train_ds.table, space.bins_json, out)
    res["files"] += [str(p) for p in figs]
    return res


def _write_cuboids(out: Path, pred: np.ndarray, test_ds: data.PairsDataset, space: data.LabelSpace,
                   dataset: Path, pairs_dir: Path) -> None:
    """Each test pair's predicted CuboidMap at its anchor: out/<pair id>.json."""
    bins = Bins.from_json(space.bins_json, space.path)
    for i, row in enumerate(test_ds.table.to_dict("records")):
        q = Query(test_ds.ids[i], Path(dataset), Path(pairs_dir), row, (0.0, 0.0, 0.0))
        try:
            cm = pair_cuboid(pred[i], q, bins)
        except CuboidmapsError as e:  # a pair whose home or pose is broken: the others still get theirs
            write_json(out / f"{test_ds.ids[i]}.error.json", {"error": str(e)})
            continue
        cm.save(out / f"{test_ds.ids[i]}.json")
