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

from cuboidmaps import durable, provenance
from cuboidmaps.cuboidmap import CuboidMap, render_envmap
from cuboidmaps.labeling.classes_to_cuboid import Bins, cuboid_from_classes
from cuboidmaps.errors import CuboidmapsError, Problem, UsageError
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
    # --- not in the thesis; chosen on the validation homes (docs/training.md, "Recipe search")
    "normalise": "data",      # "data": per-channel mean / std of the fitting crops; "imagenet" (LDR; HDR as is)
    "jitter": 0.1,            # random zoom-in crop, side in [1 - jitter, 1] of the crop (data.jitter_batch); 0 = off
    "weight_decay": 0.05,     # decoupled (AdamW) on weights, not on biases or batch norm; 0 = Adam as the thesis
    "label_smoothing": 0.1,   # cross-entropy label smoothing; 0 = off
    "dropout": 0.2,           # dropout on the pooled features before the heads; 0 = off
    "select": "per_task",     # "per_task": each head's epoch (0 = its prior) by its validation accuracy; "mean": one epoch
    "keep_checkpoints": "selected",  # "selected": the last (resume) and the selected epochs' only; "all"
}
CHOICES = {"input": ("ldr", "hdr"), "class_weights": ("none", "balanced"), "normalise": ("imagenet", "data"),
           "select": ("per_task", "mean"), "keep_checkpoints": ("selected", "all")}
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
    for name, hi in (("jitter", 0.5), ("weight_decay", 1.0), ("label_smoothing", 0.5), ("dropout", 0.9)):
        v = opts[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= hi:
            raise UsageError(None, f"--option {name}", f"expected a number in [0, {hi}], got {v!r}")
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


def make_optimizer(model: net.CuboidNet, opts: dict) -> torch.optim.Optimizer:
    """Adam at opts["lr"] (the thesis's), or with weight_decay > 0 AdamW decaying the weights of
    convolutions and linear layers only (biases, which hold the heads' priors, and batch norm's
    scales are not pulled to 0)."""
    if opts["weight_decay"] <= 0:
        return torch.optim.Adam(model.parameters(), lr=opts["lr"])
    decay = [p for n, p in model.named_parameters() if p.ndim > 1]
    rest = [p for n, p in model.named_parameters() if p.ndim <= 1]
    return torch.optim.AdamW([{"params": decay, "weight_decay": opts["weight_decay"]},
                              {"params": rest, "weight_decay": 0.0}], lr=opts["lr"])


def _file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _loader(ds, batch_size: int, generator: torch.Generator | None, workers: int, shuffle: bool):
    return torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=shuffle, generator=generator,
                                       num_workers=workers, drop_last=False)


def make_train_epoch(train_ds: data.PairsDataset, opts: dict, weights, val_ds: data.PairsDataset | None = None,
                     val_majority: np.ndarray | None = None, stats: dict | None = None):
    """The epoch function run_training calls: shuffled batches, flips and zoom jitter from the
    epoch's generator, normalised with `stats` (data.normalise), summed cross-entropy (label
    smoothing per opts), optimizer step. Figures: loss (mean per batch), images, data_seconds
    (waiting for batches), step_seconds (forward, backward, step), cpu_seconds (process CPU time
    of the epoch, all threads: on a shared machine it says what wall time hides) and, with
    val_ds, `validation_scores`'s figures of the epoch's weights on the validation homes. They
    go into the checkpoint's history, so a resumed run chooses from every epoch's figures."""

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
            x = data.normalise(x, stats)
            if opts["jitter"] > 0:
                x = data.jitter_batch(x, opts["jitter"], gen)
            optimizer.zero_grad()
            loss = net.loss(model(x), y, weights, opts["label_smoothing"])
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
            figures.update(validation_scores(model, val_ds, val_majority, stats))
        return figures

    return train_epoch


def validation_scores(model, val_ds: data.PairsDataset, majority: np.ndarray, stats: dict | None = None) -> dict:
    """The model on val_ds (eval mode; the caller's train mode is restored): val_mean_accuracy
    and val_majority_mean_accuracy (Table 4.1's mean over non-empty cells; None when no cell is
    labelled) and, per data.TASKS entry, val_correct, val_labelled and val_majority_correct
    (lists of ints: what per-head selection compares)."""
    was_training = model.training
    pred = predict_dataset(model, val_ds, stats=stats)
    model.train(was_training)
    sc = report.score(pred, majority, val_ds.labels.numpy(), val_ds.difficulty)["all"]
    return {"val_mean_accuracy": report.finite_or_none(report.mean_accuracy(sc["model"])),
            "val_majority_mean_accuracy": report.finite_or_none(report.mean_accuracy(sc["majority"])),
            "val_correct": [sc["model"][t][0] for t in data.TASKS],
            "val_labelled": [sc["model"][t][1] for t in data.TASKS],
            "val_majority_correct": [sc["majority"][t][0] for t in data.TASKS]}


def best_epoch(history: list[dict]) -> int:
    """The epoch whose val_mean_accuracy is highest (ties: the earliest); the last epoch when
    no epoch has one (val_fraction=0). history: run_training's, one dict per epoch."""
    scored = [(h["val_mean_accuracy"], -h["epoch"]) for h in history if h.get("val_mean_accuracy") is not None]
    if not scored:
        return int(history[-1]["epoch"])
    return -max(scored)[1]


def select_heads(history: list[dict], mode: str, prior_heads: bool) -> dict:
    """Which epoch's weights predict each head (data.TASKS order), from the validation figures
    in `history` only (the test split chooses nothing).

    mode "mean": every head takes best_epoch (the validation mean's argmax). mode "per_task":
    head j takes the epoch whose val_correct[j] is highest, ties to the earliest; with
    `prior_heads` (prior-initialised heads) epoch 0 competes too: the untrained head, which
    predicts its prior's class for every image, scored by val_majority_correct[j]. So a head
    that no epoch improves on validation keeps its prior, and a head with no labelled
    validation pair (a face no validation home lights) keeps its prior (with prior_heads) or
    takes best_epoch. Without validation figures (val_fraction=0, or a history from before
    per-head figures) every head takes best_epoch (the last epoch without validation).
    Returns {"head_epochs": [int per task] (0 = the prior), "best_epoch", "by",
    "val_mean_accuracy" (of the selection: mean over labelled tasks; None without validation)}."""
    best = best_epoch(history)
    scored = [h for h in history if h.get("val_correct") is not None]
    by = "val_mean_accuracy" if any(h.get("val_mean_accuracy") is not None for h in history) else "last epoch"
    if mode == "mean" or not scored:
        rec = next(h for h in history if h["epoch"] == best)
        return {"head_epochs": [best] * len(data.TASKS), "best_epoch": best, "by": by,
                "val_mean_accuracy": rec.get("val_mean_accuracy")}
    labelled = scored[0]["val_labelled"]
    heads, accs = [], []
    for j, n in enumerate(labelled):
        if n == 0:
            heads.append(0 if prior_heads else best)
            continue
        cands = [(h["val_correct"][j], -int(h["epoch"])) for h in scored]
        if prior_heads:
            cands.append((scored[0]["val_majority_correct"][j], 0))
        c, neg = max(cands)
        heads.append(-neg)
        accs.append(c / n)
    return {"head_epochs": heads, "best_epoch": best, "by": "per-task val accuracy",
            "val_mean_accuracy": float(np.mean(accs)) if accs else None}


def kept_epochs(history: list[dict], mode: str, prior_heads: bool) -> set[int]:
    """The checkpoints a run keeps under keep_checkpoints=selected (besides the last, which
    run_training always keeps): the epochs select_heads picks and best_epoch. A prefix's pick
    only moves to a strictly better later epoch (ties keep the earlier), so an epoch dropped
    now is never picked later: pruning as training goes equals pruning at the end."""
    sel = select_heads(history, mode, prior_heads)
    return {e for e in sel["head_epochs"] if e > 0} | {sel["best_epoch"]}


class HeadPredictor:
    """Classes per head from a run's selected epochs: one CuboidNet per distinct selected epoch
    (eval mode), and the constant class of every head whose selected epoch is 0 (its prior's
    class, refit on the whole training split: `constants`). `stats`: the run's input
    normalisation (data.normalise)."""

    def __init__(self, models: dict[int, net.CuboidNet], head_epochs: list[int], constants: np.ndarray,
                 stats: dict | None):
        self.models = {e: m.eval() for e, m in models.items()}
        self.head_epochs = [int(e) for e in head_epochs]
        self.constants = np.asarray(constants, dtype=np.int64)
        self.stats = stats

    def classes(self, crops: torch.Tensor) -> np.ndarray:
        """(B, 3, S, S) crops as stored (uint8 LDR / float32 log HDR) -> (B, len(TASKS)) int64."""
        out = np.broadcast_to(self.constants, (crops.shape[0], len(data.TASKS))).copy()
        x = data.normalise(crops, self.stats)
        with torch.no_grad():
            for e, m in self.models.items():
                cols = [j for j, he in enumerate(self.head_epochs) if he == e]
                out[:, cols] = net.predict_classes(m(x)).numpy()[:, cols]
        return out

    def predict_dataset(self, ds: data.PairsDataset, batch_size: int = 20) -> np.ndarray:
        """(N, len(TASKS)) int64 predicted classes of a dataset's pairs."""
        out = [self.classes(x) for x, _y in _loader(ds, batch_size, None, 0, shuffle=False)]
        return np.concatenate(out) if out else np.zeros((0, len(data.TASKS)), dtype=np.int64)


def run_selection(run_dir: Path, cfg: dict, history: list[dict] | None = None) -> dict:
    """select_heads of a run folder's history with its config's options (runs from before
    per-head selection: "mean")."""
    o = cfg["options"]
    return select_heads(run_history(run_dir) if history is None else history, o.get("select", "mean"),
                        bool(o.get("prior_init", False)))


def load_predictor(run_dir: Path, cfg: dict, head_epochs: list[int] | None = None) -> HeadPredictor:
    """The HeadPredictor of a run: `head_epochs` (default: run_selection's), the weights of each
    distinct epoch, the config's training-majority constants and input stats."""
    run_dir = Path(run_dir)
    heads = run_selection(run_dir, cfg)["head_epochs"] if head_epochs is None else list(head_epochs)
    models = {}
    for e in sorted({e for e in heads if e > 0}):
        m = net.build_model(cfg["classes"])
        training.load_weights(run_dir, m, e)
        models[e] = m
    constants = cfg.get("train_majority") or [0] * len(data.TASKS)
    return HeadPredictor(models, heads, np.asarray(constants), cfg.get("input_stats"))


def _inside(problems: list[Problem], key: str) -> list[Problem]:
    """Problems of a value parsed on its own, moved to where it sits in its file: field
    `key.<field>` (the path stays the file's)."""
    return [Problem(p.path, f"{key}.{p.field}" if p.field else key, p.message) for p in problems]


def run_history(run_dir: Path) -> list[dict]:
    """The history of the run's last checkpoint (every epoch's figures); CuboidmapsError when
    there is none."""
    done = training.checkpoints(run_dir)
    if not done:
        raise CuboidmapsError(Path(run_dir) / training.CHECKPOINT_DIR, "", "no checkpoint in this run folder "
                                                                          "(train first)")
    return list(training.read_checkpoint(done[max(done)])["history"])


def predict_dataset(model, ds: data.PairsDataset, batch_size: int = 20, stats: dict | None = None) -> np.ndarray:
    """(N, len(TASKS)) int64 predicted classes of a dataset's pairs (eval mode, no grad)."""
    model.eval()
    out = []
    with torch.no_grad():
        for x, _y in _loader(ds, batch_size, None, 0, shuffle=False):
            out.append(net.predict_classes(model(data.normalise(x, stats))).numpy())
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

    def __init__(self, predictor: HeadPredictor, config: dict, bins: Bins, run_dir: Path | None = None):
        self.predictor = predictor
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
        stats = data.channel_stats(fit_ds.images) if opts["normalise"] == "data" else None
        train_majority = data.majority_classes(train_ds.labels, space)
        recorded = {k: v for k, v in opts.items() if k not in ("epochs", "seed", "labels", "weights")}
        config = {"method": cls.name, "options": recorded, "weights_digest": weights_digest,
                  "classes": space.classes, "bins": space.bins_json,
                  "dataset": provenance.dataset_identity(dataset),
                  "pairs_digest": _file_digest(pairs_dir / "pairs.parquet"),
                  "train_pairs": len(train_ds), "test_pairs": len(test_ds), "threads": opts["threads"],
                  "val_homes": val_homes, "fit_pairs": len(fit_ds), "val_pairs": 0 if val_ds is None else len(val_ds),
                  # the input normalisation (normalise=data: the fitting crops' channel stats) and the
                  # constant classes of heads that keep their prior (select_heads: the whole
                  # training split's majority, refit once the validation has chosen)
                  "input_stats": stats, "train_majority": [int(c) for c in train_majority],
                  "paths": {"dataset": str(dataset), "pairs": str(pairs_dir), "labels": str(labels_dir),
                            "weights": opts["weights"]}}
        cw = data.class_weights(fit_ds.labels, space) if opts["class_weights"] == "balanced" else None
        prior = data.log_prior(fit_ds.labels, space)
        fit_majority = data.majority_classes(fit_ds.labels, space)

        def build(cfg):
            model = net.build_model(space, opts["weights"], dropout=opts["dropout"])
            if opts["prior_init"]:
                net.init_heads_to_prior(model, prior)
            optimizer = make_optimizer(model, opts)
            sched = torch.optim.lr_scheduler.StepLR(optimizer, step_size=opts["lr_step"], gamma=opts["lr_gamma"])
            return model, optimizer, sched

        keep = None
        if opts["keep_checkpoints"] == "selected":
            def keep(history):
                return kept_epochs(history, opts["select"], opts["prior_init"])
        res = training.run_training(run_dir, config, build,
                                    make_train_epoch(fit_ds, opts, cw, val_ds, fit_majority, stats), epochs=epochs,
                                    seed=seed, progress=progress, keep=keep)
        sel = select_heads(res["history"], opts["select"], opts["prior_init"])
        best = sel["best_epoch"]
        best_rec = next(h for h in res["history"] if h["epoch"] == best)
        selection = {"best_epoch": best, "by": sel["by"], "select": opts["select"],
                     "head_epochs": {f"{p}.{f}": e for (p, f), e in zip(data.TASKS, sel["head_epochs"])},
                     "heads_at_prior": sum(e == 0 for e in sel["head_epochs"]),
                     "val_homes": val_homes, "val_pairs": config["val_pairs"],
                     "val_mean_accuracy": sel["val_mean_accuracy"],
                     "val_majority_mean_accuracy": best_rec.get("val_majority_mean_accuracy"),
                     "val_best_epoch_mean_accuracy": best_rec.get("val_mean_accuracy"),
                     "per_epoch": [{"epoch": h["epoch"], "val_mean_accuracy": h.get("val_mean_accuracy"),
                                    "val_correct": h.get("val_correct")} for h in res["history"]],
                     "val_labelled": best_rec.get("val_labelled"),
                     "val_majority_correct": best_rec.get("val_majority_correct")}
        write_json(run_dir / SELECTION_JSON, selection)
        ev = evaluate_run(run_dir, train_ds, test_ds, space, dataset, pairs_dir, head_epochs=sel["head_epochs"],
                          figures=figures)
        return {"mean_accuracy": ev["mean_accuracy"], "majority_mean_accuracy": ev["majority_mean_accuracy"],
                "easy_mean_accuracy": ev["easy_mean_accuracy"], "hard_mean_accuracy": ev["hard_mean_accuracy"],
                "epochs": res["epochs"], "best_epoch": best, "selected_by": selection["by"],
                "heads_at_prior": selection["heads_at_prior"],
                "head_epochs": sorted({e for e in sel["head_epochs"]}),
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
        binset, probs = lbins.parse_bins(cfg["bins"], str(path))
        if probs:
            raise CuboidmapsError.from_problems(_inside(probs, "bins"))
        return cls(load_predictor(run_dir, cfg), cfg, Bins.from_json(binset.to_json(), str(path)), run_dir)

    def pair_prediction(self, query: Query) -> np.ndarray:
        """(len(TASKS),) int64 predicted classes of the query's pair (cached per pair)."""
        key = pair_id(query.pair)
        if key not in self._pred_cache:
            o = self.config["options"]
            kind = o["input"]
            x = data.read_crop(query.pairs_dir, str(query.pair["crop_ldr" if kind == "ldr" else "crop_hdr"]), kind,
                               o["input_size"])
            self._pred_cache[key] = self.predictor.classes(torch.from_numpy(x)[None])[0]
        return self._pred_cache[key]

    def cuboid(self, query: Query) -> CuboidMap:
        return pair_cuboid(self.pair_prediction(query), query, self.bins)

    def predict(self, query: Query) -> np.ndarray:
        h, w = self.info.output
        return render_envmap(self.cuboid(query), query.point_array, h, w)

    def representation(self, query: Query) -> dict:
        return self.cuboid(query).to_json()


def evaluate_run(run_dir: Path, train_ds: data.PairsDataset, test_ds: data.PairsDataset, space: data.LabelSpace,
                 dataset: Path, pairs_dir: Path, head_epochs: list[int] | None = None, figures: bool = True,
                 write: bool = True) -> dict:
    """Scores a run's selected heads (`head_epochs`, one epoch per data.TASKS entry, 0 = the
    prior's constant; default: the run's select_heads) on the test split into RUN/eval/ (tables,
    scores.json, one CuboidMap per test pair, and the PNGs unless `figures` is False); returns
    the mean accuracies. write=False: the accuracies only, nothing written (the sweep)."""
    cfg = training.read_config(run_dir, CuboidMethod.name)
    pred = load_predictor(run_dir, cfg, head_epochs).predict_dataset(test_ds)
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
    durable.remove_temporaries(out)  # the figures' atomic-write temporaries of a run killed while writing them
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
