"""`cuboidmaps pair --check`: pairs against the synthetic generator's truth (truth.json "sees":
which panorama sees into which neighbouring space through which passageway, by ray casting the
true geometry, with the fraction of the opening seen).

A found pair (source, passageway, destination room) is right when the truth has the same
(panorama, passageway, space). pair_recall counts the truth's entries that see at least
MIN_FRACTION of the opening, the share the opening test asks for (a panorama that sees a sliver
of a door frame is not one a model should learn from); pair_recall_any_glimpse counts them all.
Only this module reads truth.json.
"""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from cuboidmaps import schema
from cuboidmaps.errors import CuboidmapsError

MIN_FRACTION = 0.25


def check_pairs(dataset: Path, pairs: pd.DataFrame) -> dict:
    found = set()
    if len(pairs):
        found = set(zip(pairs["home"], pairs["source"], pairs["passageway"], pairs["dest_room"]))
    truth_main, truth_any = set(), set()
    for hdir in schema.home_dirs(dataset):
        t, probs = schema.read_json(hdir / "truth.json")
        if probs:
            raise CuboidmapsError(hdir / "truth.json", "", "--check needs the synthetic truth (truth.json) of every home")
        for e in t["sees"]:
            key = (hdir.name, e["panorama"], e["passageway"], e["space"])
            truth_any.add(key)
            if e["visible_fraction"] >= MIN_FRACTION:
                truth_main.add(key)
    right = found & truth_any
    return {
        "pair_precision": len(right) / len(found) if found else None,
        "pair_recall": len(found & truth_main) / len(truth_main) if truth_main else None,
        "pair_recall_any_glimpse": len(found & truth_any) / len(truth_any) if truth_any else None,
        "pairs_true": len(truth_main), "pairs_true_any_glimpse": len(truth_any),
        "pairs_wrong": sorted("/".join(k) for k in found - truth_any)[:20],
        "pairs_missed": sorted("/".join(k) for k in truth_main - found)[:20],
        "targets": {"pair_precision": ">= 0.95", "pair_recall": ">= 0.95", "homes_in_two_splits": "== 0"},
    }
