"""The pair scorer (labeling/pair_check.py) on known answers: one definition of "sees" for
precision and recall, Easy/Hard accuracy, and the crop's look-up in a true mask."""
import numpy as np
import pytest

from cuboidmaps.labeling import pair_check as pc


def test_precision_and_recall_against_one_definition():
    sees = {("h", "k0", "d0", "r1"): 1.0, ("h", "k1", "d0", "r0"): 0.5, ("h", "k2", "d0", "r1"): 0.1,
            ("h", "k3", "d1", "r2"): 0.25}
    found = {("h", "k0", "d0", "r1"), ("h", "k2", "d0", "r1"), ("h", "k9", "d0", "r1")}
    got = pc.score_pairs(found, sees)
    # seeing (>= 0.25): k0, k1, k3; found and seeing: k0 only; k2 is a glimpse (0.1): wrong
    assert got["pair_precision"] == pytest.approx(1 / 3)
    assert got["pair_recall"] == pytest.approx(1 / 3)
    assert got["pair_recall_any_glimpse"] == pytest.approx(2 / 4)
    assert got["pairs_true"] == 3 and got["pairs_true_any_glimpse"] == 4
    assert got["pairs_wrong"] == ["h/k2/d0/r1", "h/k9/d0/r1"]
    assert got["pairs_missed"] == ["h/k1/d0/r0", "h/k3/d1/r2"]
    empty = pc.score_pairs(set(), {})
    assert empty["pair_precision"] is None and empty["pair_recall"] is None


def test_easy_hard_accuracy():
    got = pc.score_difficulty(["easy", "hard", "hard", "easy", "hard"], ["easy", "easy", "hard", "hard", "hard"])
    assert got["easy_hard_accuracy"] == pytest.approx(3 / 5) and got["easy_hard_scored"] == 5
    assert got["true_easy_called_hard"] == 1 and got["true_hard_called_easy"] == 1
    assert pc.score_difficulty([], [])["easy_hard_accuracy"] is None


def test_crop_lookup_in_the_true_mask():
    mask = np.zeros((64, 128), np.int64)
    mask[:, :64] = 7  # the panorama's left half (azimuths left of the centre, +y)
    # a 90 degree crop at the centre: its left half looks at the mask's left half
    assert pc.crop_shows(mask, {7}, 0.0, 0.0, np.radians(90), 32) == 32 * 32 // 2
    assert pc.crop_shows(mask, {7}, np.pi / 2, 0.0, np.radians(90), 32) == 32 * 32  # turned left
    assert pc.crop_shows(mask, {7}, -np.pi / 2, 0.0, np.radians(90), 32) == 0
    assert pc.crop_shows(mask, set(), 0.0, 0.0, np.radians(90), 32) == 0
