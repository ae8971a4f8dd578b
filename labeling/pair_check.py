"""`cuboidmaps pair --check`: pairs against the synthetic generator's truth. Only this module reads
truth.json and the true face-index masks (panos/P/faces.exr).

One definition of "sees", the truth's: truth.json "sees" lists, for every panorama and
passageway of its room, the fraction of rays aimed at points spread over the opening that pass
the whole tunnel into the neighbouring space (ray casting the true geometry). A panorama sees a
space through a passageway when that fraction is at least SEES_MIN_FRACTION. Precision and
recall are both measured against that set (pairing's own tests and thresholds take no part):

- pair_precision = found pairs (panorama, passageway, destination room) that see / found pairs;
- pair_recall = seeing entries found / seeing entries;
- pair_recall_any_glimpse (beside): entries with any fraction > 0 found / those entries.

Easy / Hard against the truth (`easy_hard_accuracy`): a pair is truly Easy when its crop (the
row's yaw, pitch, fov, crop_size, looked up in the source panorama's true mask, nearest pixel)
shows at least EASY_MIN_PIXELS pixels of a true light of the destination room brighter than the
profile's light_min (the thesis's "not a light" below it; every light under a relative
profile); accuracy = pairs whose difficulty agrees / pairs scored (the pairs that see).

Destination panorama against the truth (`dest_pano_accuracy`): truth.json "pairs" lists the
destination panoramas whose centre the source's centre sees in a straight line through the
passageway; among the found pairs whose (source, passageway) has at least one, the share whose
dest_pano is one of them.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from cuboidmaps import geometry, hdrio, schema
from cuboidmaps.errors import CuboidmapsError

from .lights import LUMINANCE_WEIGHTS

#: A panorama sees a space through a passageway when at least this share of the truth's rays at
#: the opening pass into it: a quarter of the opening, so a sliver of a door frame seen at a
#: grazing angle (a few rays) is not a view into the next room.
SEES_MIN_FRACTION = 0.25
#: A crop is truly Easy when it shows at least this many pixels of a true light.
EASY_MIN_PIXELS = 4
TRUTH_JSON = "truth.json"
FACES_EXR = "faces.exr"


def score_pairs(found: set, sees: dict) -> dict:
    """Precision and recall of found pairs against the truth. found: {(home, panorama,
    passageway, space)}; sees: {same key: visible_fraction} (the truth's entries). Known-answer
    tests in tests/test_pair_check.py."""
    seeing = {k for k, f in sees.items() if f >= SEES_MIN_FRACTION}
    glimpse = {k for k, f in sees.items() if f > 0}
    right = found & seeing
    return {"pair_precision": len(right) / len(found) if found else None,
            "pair_recall": len(right) / len(seeing) if seeing else None,
            "pair_recall_any_glimpse": len(found & glimpse) / len(glimpse) if glimpse else None,
            "pairs_true": len(seeing), "pairs_true_any_glimpse": len(glimpse),
            "pairs_wrong": sorted("/".join(k) for k in found - seeing)[:20],
            "pairs_missed": sorted("/".join(k) for k in seeing - found)[:20]}


def score_difficulty(predicted: list[str], truth: list[str]) -> dict:
    """easy_hard_accuracy: share of pairs whose "easy"/"hard" equals the truth's; with the
    confusion counts (true_easy_called_hard: Easy pairs labelled Hard, ...)."""
    p, t = np.asarray(predicted), np.asarray(truth)
    return {"easy_hard_accuracy": float(np.mean(p == t)) if len(t) else None, "easy_hard_scored": int(len(t)),
            "true_easy_called_hard": int(np.sum((t == "easy") & (p == "hard"))),
            "true_hard_called_easy": int(np.sum((t == "hard") & (p == "easy")))}


def crop_shows(mask: np.ndarray, ids: set, yaw: float, pitch: float, fov: float, size: int) -> int:
    """How many pixels of a size x size crop (the pair's view, panorama frame) show one of the
    true mask's ids: the crop's pixel centres looked up in the (H, W) mask, nearest pixel."""
    if not ids:
        return 0
    h, w = mask.shape
    x, y = geometry.perspective_pixel_map(yaw, pitch, fov, size, size, h, w)
    j = np.floor(x).astype(np.int64) % w
    i = np.clip(np.floor(y).astype(np.int64), 0, h - 1)
    return int(np.isin(mask[i, j], list(ids)).sum())


def read_truths(dataset: Path) -> dict[str, dict]:
    """{home: its truth.json} for every home; CuboidmapsError naming the first home without a
    readable one (`cuboidmaps pair --check` calls this before pairing anything)."""
    truths = {}
    for hdir in schema.home_dirs(dataset):
        t, probs = schema.read_json(hdir / TRUTH_JSON)
        if probs:
            raise CuboidmapsError(hdir / TRUTH_JSON, "", "--check needs the synthetic truth (truth.json) of every home")
        truths[hdir.name] = t
    return truths


def check_pairs(dataset: Path, pairs: pd.DataFrame, truths: dict[str, dict] | None = None) -> dict:
    """The pairs scored against the synthetic truth; `truths` as read_truths gives them (read
    here when None)."""
    dataset = Path(dataset)
    th = schema.load_dataset_meta(dataset).thresholds
    found = set()
    if len(pairs):
        found = set(zip(pairs["home"], pairs["source"], pairs["passageway"], pairs["dest_room"]))
    sees, true_dest = {}, {}
    truths = read_truths(dataset) if truths is None else truths
    for home, t in truths.items():
        for e in t["sees"]:
            sees[(home, e["panorama"], e["passageway"], e["space"])] = float(e["visible_fraction"])
        for e in t.get("pairs", []):
            true_dest.setdefault((home, e["source"], e["passageway"]), set()).add(e["destination"])
    out = score_pairs(found, sees)
    # Easy / Hard on the pairs that see (a wrong pair has no true difficulty)
    pred, true = [], []
    dest_ok = dest_n = 0
    for (home, source), grp in (pairs.groupby(["home", "source"], sort=True) if len(pairs) else []):
        t = truths[home]
        mask = None
        for r in grp.itertuples():
            key = (home, source, r.passageway, r.dest_room)
            cands = true_dest.get((home, source, r.passageway))
            if cands:
                dest_n += 1
                dest_ok += r.dest_pano in cands
            if sees.get(key, 0.0) < SEES_MIN_FRACTION:
                continue
            if mask is None:
                mask = hdrio.read_channel(dataset / schema.HOMES_DIR / home / schema.PANOS_DIR / source / FACES_EXR,
                                          "id").astype(np.int64)
            ids = _light_ids(t, r.dest_room, None if th.relative else th.light_min)
            shown = crop_shows(mask, ids, float(r.yaw), float(r.pitch), float(r.fov), int(r.crop_size))
            pred.append(r.difficulty)
            true.append("easy" if shown >= EASY_MIN_PIXELS else "hard")
    out.update(score_difficulty(pred, true))
    out["dest_pano_accuracy"] = dest_ok / dest_n if dest_n else None
    out["dest_pano_scored"] = dest_n
    out["sees_min_fraction"] = SEES_MIN_FRACTION
    out["targets"] = {"pair_precision": ">= 0.95", "pair_recall": ">= 0.95", "easy_hard_accuracy": ">= 0.95",
                      "homes_in_two_splits": "== 0"}
    return out


def _light_ids(truth: dict, space: str, light_min: float | None) -> set:
    """The true mask ids of the lights of `space` (brighter than light_min when given)."""
    bright = {li["id"] for li in truth["lights"] if li["space"] == space
              and (light_min is None or float(np.asarray(li["rgb"]) @ np.asarray(LUMINANCE_WEIGHTS)) > light_min)}
    return {e["id"] for e in truth["legend"] if e["kind"] == "light" and e.get("light") in bright}
