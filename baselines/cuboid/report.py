"""Scoring the cuboid model: Table 4.1 (accuracy per parameter and face), confusion matrices
(Figs. A.2-A.5) and label distributions with their bins (Figs. A.6-A.8).

Accuracy of a task = correct / labelled over the pairs scored: every pair for size, ambient and
light presence; for light strength and light size only the pairs whose face truly holds a light
(their labels exist only there: the thesis's heads see only lit faces). A cell with no labelled
pair is empty and left out of the means. `mean_accuracy` is the mean over the table's non-empty
cells (22 in the thesis's layout). The majority row predicts, per task, the most frequent class
of the TRAINING labels (never the test split's).
"""
from __future__ import annotations

import csv
import io
import os
from pathlib import Path

import numpy as np

from cuboidmaps import durable
from cuboidmaps.schema import write_json

from .data import FACES, PARAMETER_TITLES, PARAMETERS, TASKS

COLUMNS = ("front", "back", "left", "right", "ceiling", "floor", "size")
SUBSETS = ("all", "easy", "hard")


def accuracies(pred: np.ndarray, true: np.ndarray) -> dict[tuple[str, str], tuple[int, int]]:
    """{(parameter, face): (correct, labelled)} over the rows; pred, true (N, len(TASKS)) int64,
    true -1 = no label (not counted)."""
    pred = np.asarray(pred)
    true = np.asarray(true)
    out = {}
    for j, key in enumerate(TASKS):
        ok = true[:, j] >= 0
        out[key] = (int((pred[ok, j] == true[ok, j]).sum()), int(ok.sum()))
    return out


def mean_accuracy(acc: dict) -> float:
    """Mean over cells with labelled pairs of correct / labelled (nan when none)."""
    vals = [c / n for c, n in acc.values() if n]
    return float(np.mean(vals)) if vals else float("nan")


def finite_or_none(x: float):
    """x, or None for nan (JSON has no nan): a subset with no pairs has no accuracy."""
    return None if x is None or not np.isfinite(x) else float(x)


def table_rows(acc: dict) -> list[dict]:
    """Table 4.1 rows: {"parameter", front .. floor, size} with accuracies in percent (None:
    not a cell of the table, or no labelled pair)."""
    rows = []
    for prm in PARAMETERS:
        r = {"parameter": PARAMETER_TITLES[prm]}
        for col in COLUMNS:
            c, n = acc.get((prm, col), (0, 0))
            r[col] = 100.0 * c / n if n else None
        rows.append(r)
    return rows


def score(pred: np.ndarray, majority: np.ndarray, true: np.ndarray, difficulty: list[str]) -> dict:
    """{subset: {"model": acc, "majority": acc, "n": pairs}} for all, easy and hard;
    majority (len(TASKS),) is broadcast to every pair."""
    diff = np.asarray([str(d) for d in difficulty])
    maj = np.broadcast_to(np.asarray(majority), np.asarray(true).shape)
    out = {}
    for s in SUBSETS:
        m = np.ones(len(diff), bool) if s == "all" else diff == s
        out[s] = {"model": accuracies(pred[m], true[m]), "majority": accuracies(maj[m], true[m]), "n": int(m.sum())}
    return out


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.0f}"


def write_tables(scores: dict, out_dir: Path) -> dict[str, Path]:
    """table_4_1.csv (subset, method, parameter, columns; percent), table_4_1.md (one
    table per subset, each model row with its majority row below) and accuracy.csv (long
    form with counts). Written atomically."""
    out_dir.mkdir(parents=True, exist_ok=True)
    wide = io.StringIO()
    w = csv.writer(wide, lineterminator="\n")
    w.writerow(["subset", "method", "parameter", *COLUMNS])
    longf = io.StringIO()
    lw = csv.writer(longf, lineterminator="\n")
    lw.writerow(["subset", "method", "parameter", "face", "correct", "labelled", "accuracy"])
    md = ["# Cuboid parameter classification accuracy (Table 4.1 layout, percent)", ""]
    for s in SUBSETS:
        sc = scores[s]
        md += [f"## {s} ({sc['n']} test pairs): mean {100 * mean_accuracy(sc['model']):.1f} model, "
               f"{100 * mean_accuracy(sc['majority']):.1f} majority", "",
               "| Parameter | " + " | ".join(c.capitalize() for c in COLUMNS) + " |",
               "|---|" + "---|" * len(COLUMNS)]
        model_rows, maj_rows = table_rows(sc["model"]), table_rows(sc["majority"])
        for mr, jr in zip(model_rows, maj_rows):
            for method, r in (("model", mr), ("majority", jr)):
                w.writerow([s, method, r["parameter"], *("" if r[c] is None else f"{r[c]:.2f}" for c in COLUMNS)])
            md.append(f"| {mr['parameter']} | " + " | ".join(_fmt(mr[c]) for c in COLUMNS) + " |")
            md.append("| (majority class) | " + " | ".join(_fmt(jr[c]) for c in COLUMNS) + " |")
        for method in ("model", "majority"):
            for (prm, face), (c, n) in sc[method].items():
                lw.writerow([s, method, prm, face, c, n, f"{c / n:.6f}" if n else ""])
        md.append("")
    paths = {"csv": out_dir / "table_4_1.csv", "md": out_dir / "table_4_1.md", "long": out_dir / "accuracy.csv"}
    for key, text in (("csv", wide.getvalue()), ("md", "\n".join(md)), ("long", longf.getvalue())):
        _write_text(paths[key], text)
    return paths


def _write_text(path: Path, text: str) -> None:
    durable.write_text(path, text)  # fsynced, renamed; removed on failure


def _save_fig(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt
    try:
        with durable.atomic_path(path, suffix=".png") as tmp:  # fsynced, renamed; removed on failure
            fig.savefig(tmp, dpi=90, metadata={"Software": None})
    finally:
        plt.close(fig)
    return path


def confusion(pred: np.ndarray, true: np.ndarray, k: int) -> np.ndarray:
    """(k, k) int64 counts, rows = true class, columns = predicted (unlabelled rows skipped)."""
    ok = true >= 0
    m = np.zeros((k, k), dtype=np.int64)
    np.add.at(m, (true[ok], np.clip(pred[ok], 0, k - 1)), 1)
    return m


def confusion_figures(pred: np.ndarray, true: np.ndarray, space, class_names: dict, out_dir: Path) -> list[Path]:
    """One PNG per parameter (Figs. A.2-A.5 and the size): a confusion matrix per face with the
    true class distribution as the row sums. class_names: {parameter: [names]}."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for prm in PARAMETERS:
        cols = [j for j, (p, _f) in enumerate(TASKS) if p == prm]
        k = space.n_classes(prm)
        names = class_names[prm]
        fig, axes = plt.subplots(1, len(cols), figsize=(2.6 * len(cols) + 0.6, 3.0), squeeze=False)
        for ax, j in zip(axes[0], cols):
            m = confusion(pred[:, j], true[:, j], k)
            ax.imshow(m / np.maximum(m.sum(1, keepdims=True), 1), cmap="Blues", vmin=0, vmax=1)
            for a in range(k):
                for b in range(k):
                    ax.text(b, a, str(m[a, b]), ha="center", va="center", fontsize=8)
            ax.set_xticks(range(k), names, fontsize=6, rotation=30)
            ax.set_yticks(range(k), [f"{n} ({m[i].sum()})" for i, n in enumerate(names)], fontsize=6)
            ax.set_title(TASKS[j][1], fontsize=8)
            ax.set_xlabel("predicted", fontsize=7)
        axes[0][0].set_ylabel("true (count)", fontsize=7)
        fig.suptitle(f"{PARAMETER_TITLES[prm]}: confusion on the test split", fontsize=9)
        fig.subplots_adjust(left=0.12, right=0.98, bottom=0.25, top=0.82, wspace=0.9)  # tight_layout costs 0.3 s a figure
        paths.append(_save_fig(fig, out_dir / f"confusion_{prm}.png"))
    return paths


def distribution_figures(pairs, bins_json: dict, out_dir: Path) -> list[Path]:
    """Figs. A.6-A.8: histograms of the training pairs' continuous labels (wall / ceiling
    light size in percent of the face, light strength and ambient in HDR units, over the faces)
    with the bin values as vertical lines. pairs: the training rows of pairs.parquet."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd
    out_dir.mkdir(parents=True, exist_ok=True)

    def values(faces, suffix):
        cols = [f"label_{f}_{suffix}" for f in faces if f"label_{f}_{suffix}" in pairs]
        v = np.concatenate([pd.to_numeric(pairs[c], errors="coerce").to_numpy(float) for c in cols]) if cols else []
        v = np.asarray(v, dtype=float)
        return v[np.isfinite(v)]

    walls = ("front", "back", "left", "right")
    figs = {"light_size": [("walls", values(walls, "light_size_pct"), "wall_light_size", "percent of face"),
                           ("ceiling", values(("ceiling",), "light_size_pct"), "ceiling_light_size", "percent of face")],
            "light_strength": [("walls and ceiling", values((*walls, "ceiling"), "light_strength"), "light_strength",
                                "HDR units")],
            "ambient": [("all faces", values(FACES, "ambient"), "ambient", "HDR units")]}
    paths = []
    for name, panels in figs.items():
        fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.0), squeeze=False)
        for ax, (title, v, bname, unit) in zip(axes[0], panels):
            ax.hist(v, bins=30, color="#888")
            for b in bins_json["parameters"].get(bname, {}).get("values", []):
                ax.axvline(b, color="#c33")
            ax.set_title(f"{title} (n={len(v)}), bins in red", fontsize=8)
            ax.set_xlabel(unit, fontsize=7)
        fig.suptitle(f"label distribution: {name} (training pairs)", fontsize=9)
        fig.subplots_adjust(left=0.08, right=0.97, bottom=0.17, top=0.8, wspace=0.25)
        paths.append(_save_fig(fig, out_dir / f"distribution_{name}.png"))
    return paths


def write_scores_json(path: Path, scores: dict) -> Path:
    """scores.json: per subset and method, mean accuracy and the cells (correct, labelled)."""
    j = {s: {"n": v["n"], **{m: {"mean_accuracy": finite_or_none(mean_accuracy(v[m])),
                                 "cells": {f"{p}.{f}": list(cn) for (p, f), cn in v[m].items()}}
                             for m in ("model", "majority")}} for s, v in scores.items()}
    return write_json(path, j)
