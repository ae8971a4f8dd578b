"""`cuboidmaps bench train` and `cuboidmaps bench train-sweep`: what training the cuboid model costs.

train: the demo options (input 128 px, batch 20, one thread) on a dataset (`--dataset`, with
    `--pairs`; default: a generated analytic dataset, no Blender), 3 epochs; the first is left
    out of the figures (one-off allocations). Figures: train_images_per_s (wall),
    train_images_per_cpu_s (per CPU second of the process, all threads: on a shared machine wall
    time also counts other people's work), data_wait_fraction (time a step waited for its batch
    over the step's whole time; target <= 0.1), epoch_s at demo scale (the dataset's training
    pairs when one is given, else the demo preset's 214) and projected to the thesis's 11750
    training pairs, wall (epoch_s, epoch_s_thesis) and CPU (epoch_cpu_s, epoch_cpu_s_thesis: a
    free core's wall time on one thread), preload_s_per_crop (reading and resizing a crop once, before training).
train-sweep: test mean accuracy against training seconds for epochs {1, 2, 5, 10, 20} and input
    sizes {128, 224} (`--dataset` required: the demo dataset). One 20-epoch run per size; epoch
    e's checkpoint of it is exactly an e-epoch run (the learning-rate schedule and the batches
    depend on the epoch number only), so each point's training seconds are the run's first e
    epochs; each point scores what an e-epoch run selects on the validation homes (per head the
    best of epochs 0..e, epoch 0 being the head's prior: method.select_heads; columns best_epoch,
    the validation mean's argmax, and heads_at_prior); runs train the default recipe (method.DEFAULTS)
    on one thread (SWEEP_THREADS) and the plot's x axis is training CPU seconds. Milestones run interleaved ((1 epoch, 128), (1, 224), (2, 128), ...);
    $CUBOIDMAPS_SWEEP_BUDGET_S (seconds, default none) stops starting new ones, and the points
    not reached are listed. Writes sweep.md (the table) and pareto.png under the work folder
    ($CUBOIDMAPS_SWEEP_DIR, default <tmp>/cuboidmaps-train-sweep/<dataset digest>; a killed
    sweep resumes its runs). The figures are test-split accuracies: they show what accuracy
    costs; nothing is chosen from them.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from cuboidmaps import durable, provenance
from cuboidmaps.errors import UsageError
from cuboidmaps.schema import read_json, write_json

from .. import training
from . import data
from .method import CuboidMethod, check_options, evaluate_run, select_heads

DEMO_TRAIN_PAIRS = 214     # the demo preset's training pairs (docs/pairs.md: 240 pairs, 214 train)
THESIS_TRAIN_PAIRS = 11750  # thesis §3.3 (the figure)
SWEEP_EPOCHS = (1, 2, 5, 10, 20)
SWEEP_SIZES = (128, 224)
#: The sweep trains on one thread: its CPU seconds are then a single core's wall time, a figure a
#: shared machine does not distort (two spinning threads there burn CPU waiting for each other).
SWEEP_THREADS = 1
SWEEP_ROWS = "sweep_rows.json"
#: sweep.md's columns (rows read back from sweep_rows.json come with their keys sorted)
SWEEP_COLUMNS = ("input_size", "epochs", "best_epoch", "heads_at_prior", "train_seconds", "train_cpu_seconds",
                 "mean_accuracy", "easy_mean_accuracy", "hard_mean_accuracy", "pareto")


def _inputs(args, folder: Path, homes: int) -> tuple[Path, Path, Path, bool]:
    """(dataset, pairs, labels, given): --dataset / --pairs (labels: data.default_labels_dir),
    else an analytic dataset built in folder."""
    ds = getattr(args, "dataset", None)
    if ds:
        root = Path(ds)
        pairs = Path(getattr(args, "pairs", None) or root / "derived" / "pairs")
        return root, pairs, data.default_labels_dir(root, pairs), True
    from cuboidmaps.labeling import label_stage, pair_stage
    from cuboidmaps.testing import make_tiny_dataset
    root = make_tiny_dataset(folder / "ds", homes=homes)
    label_stage.label_dataset(root, progress=False)
    pair_stage.pair_dataset(root, progress=False)
    return root, root / pair_stage.DEFAULT_OUT, root / label_stage.DEFAULT_OUT, False


def run_train(args) -> dict:
    quick = bool(getattr(args, "quick", False))
    opts = {**CuboidMethod.demo_options["demo"], "epochs": 2 if quick else 3}
    with tempfile.TemporaryDirectory(prefix="bench-train-") as tmp:
        tmp = Path(tmp)
        root, pairs, labels, given = _inputs(args, tmp, homes=6 if quick else 24)
        space = data.load_label_space(labels)
        t = time.perf_counter()
        ds = data.PairsDataset(pairs, space, split="train", size=opts["input_size"])
        preload = (time.perf_counter() - t) / max(len(ds), 1)
        CuboidMethod.train(root, pairs, tmp / "run", {**opts, "labels": str(labels), "progress": False,
                                                      "figures": False})
        done = training.checkpoints(tmp / "run")
        hist = training.read_checkpoint(done[max(done)])["history"][1:]
    images = sum(h["images"] for h in hist)
    wall = sum(h["seconds"] for h in hist)
    cpu = sum(h["cpu_seconds"] for h in hist)
    wait = sum(h["data_seconds"] for h in hist)
    step = sum(h["step_seconds"] for h in hist)
    ips = images / wall
    n_demo = len(ds) if given else DEMO_TRAIN_PAIRS
    full = check_options(opts)
    return {"train_images_per_s": round(ips, 3), "train_images_per_cpu_s": round(images / cpu, 3),
            "data_wait_fraction": round(wait / (wait + step), 5), "data_wait_target": 0.1,
            "epoch_s": round(n_demo / ips, 2), "epoch_s_demo_pairs": n_demo,
            "epoch_s_thesis": round(THESIS_TRAIN_PAIRS / ips, 1), "thesis_train_pairs": THESIS_TRAIN_PAIRS,
            "epoch_cpu_s": round(n_demo * cpu / images, 2), "epoch_cpu_s_thesis": round(THESIS_TRAIN_PAIRS * cpu / images, 1),
            "preload_s_per_crop": round(preload, 5),
            "preload_s_thesis": round(preload * THESIS_TRAIN_PAIRS, 1),
            "input_size": full["input_size"], "batch_size": full["batch_size"], "threads": full["threads"],
            "epochs_measured": len(hist), "images_measured": images,
            "dataset": str(root) if given else f"analytic ({len(ds)} training pairs, generated)",
            "load_average_1min": round(os.getloadavg()[0], 2),
            "table": [{"epoch": h["epoch"], "images": h["images"], "seconds": round(h["seconds"], 3),
                       "cpu_seconds": round(h["cpu_seconds"], 3), "data_seconds": round(h["data_seconds"], 4),
                       "loss": round(h["loss"], 4)} for h in hist]}


def pareto(points: list[tuple[float, float]]) -> list[bool]:
    """Per (seconds, accuracy) point: True when no other point is at most as slow and at least
    as accurate with one of the two strictly better."""
    out = []
    for i, (s, a) in enumerate(points):
        dominated = any((s2 <= s and a2 >= a) and (s2 < s or a2 > a) for j, (s2, a2) in enumerate(points) if j != i)
        out.append(not dominated)
    return out


def run_sweep(args) -> dict:
    if not getattr(args, "dataset", None):
        raise UsageError(None, "--dataset", "train-sweep needs a dataset with pairs (the demo's): --dataset DIR "
                                            "[--pairs DIR]")
    quick = bool(getattr(args, "quick", False))
    sizes, epochs = ((64,), (1, 2)) if quick else (SWEEP_SIZES, SWEEP_EPOCHS)
    budget = float(os.environ.get("CUBOIDMAPS_SWEEP_BUDGET_S", "inf"))
    root, pairs, labels, _ = _inputs(args, Path(tempfile.gettempdir()), 0)
    ident = provenance.dataset_identity(root)["digest"]
    work = Path(os.environ.get("CUBOIDMAPS_SWEEP_DIR") or Path(tempfile.gettempdir()) / "cuboidmaps-train-sweep" / ident)
    space = data.load_label_space(labels)
    recipe = check_options({})
    kind = recipe["input"]
    sets = {size: (data.PairsDataset(pairs, space, split="train", size=size, input_kind=kind),
                   data.PairsDataset(pairs, space, split="test", size=size, input_kind=kind)) for size in sizes}
    # points measured so far, kept across invocations: a milestone's selection needs the epochs
    # it picked, which training on to a later milestone may prune, so a rerun (after a kill or
    # a budget cut) takes the measured rows and trains only the milestones not yet measured
    rows_path = work / SWEEP_ROWS
    key = provenance.config_digest({"dataset": ident, "recipe": recipe, "threads": SWEEP_THREADS})
    done_rows: dict = {}
    if rows_path.is_file():
        old, probs = read_json(rows_path)
        if not probs and isinstance(old, dict) and old.get("key") == key:
            done_rows = {(r["input_size"], r["epochs"]): r for r in old.get("rows", [])}
    rows, skipped, majority = [], [], None
    start = time.perf_counter()
    # milestones interleaved across sizes, so a budget cut leaves both sizes' short runs measured
    for e in epochs:
        for size in sizes:
            if (size, e) in done_rows:
                rows.append(done_rows[(size, e)])
                majority = rows[-1]["majority_mean_accuracy"]
                continue
            if time.perf_counter() - start > budget:
                skipped.append(f"input {size}, {e} epochs")
                continue
            run = work / f"input{size}"
            CuboidMethod.train(root, pairs, run, {"epochs": e, "input_size": size, "threads": SWEEP_THREADS,
                                                  "labels": str(labels), "progress": True, "figures": False})
            train_ds, test_ds = sets[size]
            hist = training.read_checkpoint(training.checkpoints(run)[e])["history"]
            # an e-epoch run's choice: the validation's picks among epochs 0..e (never the test's)
            full = check_options({"epochs": e})
            sel = select_heads(hist, full["select"], full["prior_init"])
            ev = evaluate_run(run, train_ds, test_ds, space, root, pairs, head_epochs=sel["head_epochs"], write=False)
            majority = ev["majority_mean_accuracy"]
            rows.append({"input_size": size, "epochs": e, "best_epoch": sel["best_epoch"],
                         "heads_at_prior": sum(h == 0 for h in sel["head_epochs"]),
                         "train_seconds": round(sum(h["seconds"] for h in hist), 1),
                         "train_cpu_seconds": round(sum(h["cpu_seconds"] for h in hist), 1),
                         "mean_accuracy": round(ev["mean_accuracy"], 4),
                         "easy_mean_accuracy": ev["easy_mean_accuracy"] and round(ev["easy_mean_accuracy"], 4),
                         "hard_mean_accuracy": ev["hard_mean_accuracy"] and round(ev["hard_mean_accuracy"], 4),
                         "majority_mean_accuracy": round(majority, 4)})
            write_json(rows_path, {"key": key, "rows": rows})
    if not rows:
        return {"points": 0, "not_reached_within_budget": skipped, "work": str(work)}
    rows.sort(key=lambda r: (r["input_size"], r["epochs"]))
    front = pareto([(r["train_cpu_seconds"], r["mean_accuracy"]) for r in rows])
    for r, f in zip(rows, front):
        r["pareto"] = bool(f)
    n_test = len(next(iter(sets.values()))[1])
    md, png = _write_sweep(work, rows, majority, test_pairs=n_test)
    best = max(rows, key=lambda r: (r["mean_accuracy"], -r["train_cpu_seconds"]))
    return {"points": len(rows), "not_reached_within_budget": skipped, "threads": SWEEP_THREADS,
            "majority_mean_accuracy": round(majority, 4), "best_mean_accuracy": best["mean_accuracy"],
            "best_at": f"input {best['input_size']}, {best['epochs']} epochs", "test_pairs": n_test,
            "table_md": str(md), "pareto_png": str(png), "work": str(work),
            "load_average_1min": round(os.getloadavg()[0], 2), "table": rows}


def _write_sweep(work: Path, rows: list[dict], majority: float, test_pairs: int) -> tuple[Path, Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cols = list(SWEEP_COLUMNS)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r[c]) for c in cols) + " |" for r in rows]
    md = durable.write_text(work / "sweep.md", f"Test mean accuracy ({test_pairs} test pairs) against training "
                            f"time; majority class {majority:.4f}.\n\n" + "\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(6, 4))
    for size, marker in zip(sorted({r["input_size"] for r in rows}), "os^"):
        pts = [r for r in rows if r["input_size"] == size]
        ax.plot([r["train_cpu_seconds"] for r in pts], [r["mean_accuracy"] for r in pts], marker=marker,
                label=f"input {size} px")
        for r in pts:
            ax.annotate(str(r["epochs"]), (r["train_cpu_seconds"], r["mean_accuracy"]), fontsize=7,
                        textcoords="offset points", xytext=(3, 3))
    fr = sorted((r["train_cpu_seconds"], r["mean_accuracy"]) for r in rows if r["pareto"])
    ax.step([p[0] for p in fr], [p[1] for p in fr], where="post", color="k", lw=0.8, ls="--", label="Pareto front")
    ax.axhline(majority, color="#c33", lw=0.8, label="majority class")
    ax.set_xscale("log")
    ax.set_xlabel(f"training CPU seconds ({SWEEP_THREADS} thread; labels: epochs)")
    ax.set_ylabel("test mean accuracy (Table 4.1 cells)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    png = work / "pareto.png"
    with durable.atomic_path(png, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return md, png
