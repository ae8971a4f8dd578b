"""The dataset's one split by home (no home in two splits), fixed once, seeded.

Written to `split.json` in the labels folder before bins are searched; the bin search uses only
its training homes and the pairs stage reads the same file. Default 90 / 10 as in the thesis.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.schema import read_json, write_json

SPLIT_JSON = "split.json"


def make_split(home_ids, *, seed: int = 0, test_fraction: float = 0.1) -> dict:
    """{"seed", "test_fraction", "homes_sha1", "train": [...], "test": [...]} (sorted lists).
    With two or more homes the test split has at least one; with one home it is empty."""
    if not 0 <= test_fraction < 1:
        raise CuboidmapsError(None, "test_fraction", f"must be in [0, 1), got {test_fraction}")
    home_ids = list(home_ids)  # once: an iterator would be used up by the set below
    ids = sorted(set(home_ids))
    if len(ids) != len(home_ids):
        raise CuboidmapsError(None, "homes", "home ids must be unique")
    n_test = int(round(test_fraction * len(ids)))
    if len(ids) >= 2 and test_fraction > 0:
        n_test = min(max(1, n_test), len(ids) - 1)
    order = np.random.default_rng(seed).permutation(len(ids))
    test = sorted(ids[i] for i in order[:n_test])
    train = sorted(ids[i] for i in order[n_test:])
    return {"seed": int(seed), "test_fraction": float(test_fraction), "homes_sha1": _homes_hash(ids),
            "train": train, "test": test}


def _homes_hash(ids) -> str:
    return hashlib.sha1("\n".join(sorted(ids)).encode()).hexdigest()


def load_or_make_split(folder: str | Path, home_ids, *, seed: int = 0, test_fraction: float = 0.1) -> dict:
    """The split in folder/split.json if it exists (it must cover exactly these homes, with the
    same seed and fraction, else CuboidmapsError), else a new one written there."""
    p = Path(folder) / SPLIT_JSON
    want = make_split(home_ids, seed=seed, test_fraction=test_fraction)
    if p.exists():
        have, probs = read_json(p)
        if probs:
            raise CuboidmapsError.from_problems(probs)
        for key in ("seed", "test_fraction", "homes_sha1"):
            if have.get(key) != want[key]:
                raise CuboidmapsError(p, key, f"the dataset's split was made with {key} = {have.get(key)!r}, "
                                              f"this run asks for {want[key]!r}; a dataset has one split "
                                              "(remove the labels folder to start over)")
        return have
    write_json(p, want)
    return want


def split_of(split: dict) -> dict[str, str]:
    """{home id: "train" | "test"}."""
    return {**{h: "train" for h in split["train"]}, **{h: "test" for h in split["test"]}}
