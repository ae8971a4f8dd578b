"""`cuboidmaps study make`: questions, sides, catch trials, balanced seeded assignments, the kit."""
import json
from collections import Counter

import cv2
import numpy as np
import pandas as pd
import pytest

from cuboidmaps.cli import main
from cuboidmaps.errors import CuboidmapsError, UsageError
from cuboidmaps.userstudy import make
from cuboidmaps.userstudy.testing import make_results


@pytest.fixture
def results(tmp_path):
    return make_results(tmp_path / "res", methods=("a", "b", "c"), queries=6)


def test_kit_has_every_pair_both_catch_kinds_and_self_contained_images(results, tmp_path):
    m = make.make_study(results, tmp_path / "study", per_rater=10, seed=3)
    kinds = Counter(q["kind"] for q in m["questions"])
    # 6 scenes x 3 method pairs, one identical and one wrong catch trial per scene
    assert kinds == {"pair": 18, "identical": 6, "wrong": 6}
    assert m["truth"] == "physical" and m["methods"] == ["a", "b", "c"]
    assert m["difficulties"] == ["easy", "hard"]
    pairs = Counter(frozenset((q["left"]["method"], q["right"]["method"])) for q in m["questions"] if q["kind"] == "pair")
    assert set(pairs.values()) == {6}
    # sides are randomised (both orders occur) and recorded
    lefts = Counter(q["left"]["method"] for q in m["questions"] if q["kind"] == "pair")
    assert len(lefts) == 3
    for q in m["questions"]:
        for side in ("left", "truth", "right"):
            assert (tmp_path / "study" / q[side]["image"]).is_file()
        if q["kind"] == "identical":
            assert q["left"] == q["right"] and q["expected"] == "similar"
        if q["kind"] == "wrong":
            truth_side = "left" if q["left"]["method"] == "physical" else "right"
            assert q["expected"] == truth_side and q[truth_side]["image"] == q["truth"]["image"]
    for f in ("index.html", "study.js", "study.css", "manifest.js", "manifest.json"):
        assert (tmp_path / "study" / f).is_file()
    js = (tmp_path / "study" / "manifest.js").read_text()
    assert json.loads(js[js.index("=") + 1:].rstrip().rstrip(";")) == m


def test_wrong_render_is_the_truth_inverted_and_recoloured(results, tmp_path):
    m = make.make_study(results, tmp_path / "study")
    q = next(q for q in m["questions"] if q["kind"] == "wrong")
    side = "right" if q["expected"] == "left" else "left"
    truth = cv2.imread(str(tmp_path / "study" / q["truth"]["image"]))
    wrong = cv2.imread(str(tmp_path / "study" / q[side]["image"]))
    assert np.array_equal(wrong, 255 - truth[:, :, [1, 2, 0]])


def test_assignment_is_balanced_seeded_per_rater_and_catches_included(results, tmp_path):
    m = make.make_study(results, tmp_path / "study", per_rater=12, catch_per_rater=4, seed=0)
    by_id = {q["id"]: q for q in m["questions"]}
    a1, a2, b = (make.rater_questions(m, r) for r in ("alice", "alice", "bob"))
    assert a1 == a2 and a1 != b and len(a1) == 12 and len(set(a1)) == 12
    for order in (a1, b):
        kinds = Counter(by_id[q]["kind"] for q in order)
        assert kinds == {"pair": 8, "identical": 2, "wrong": 2}
        diff = Counter(by_id[q]["difficulty"] for q in order if by_id[q]["kind"] == "pair")
        assert diff == {"easy": 4, "hard": 4}
    # another seed: another study id, so other orders
    m2 = make.make_study(results, tmp_path / "study2", per_rater=12, catch_per_rater=4, seed=1)
    assert m2["study_id"] != m["study_id"] and make.rater_questions(m2, "alice") != a1


def test_prng_matches_the_reference_mulberry32():
    # mulberry32 seeded with 1, its first outputs as uint32: values of the JavaScript function
    # run in V8 (node); study.js itself is checked against this module in the Chromium test.
    # FNV-1a: the published offset basis and hash of "a".
    r = make.Mulberry32(1)
    assert [int(r.next() * 2**32) for _ in range(3)] == [2693262067, 11749833, 2265367787]
    assert make.fnv1a32("") == 0x811C9DC5 and make.fnv1a32("a") == 0xE40C292C


def test_same_seed_same_bytes(results, tmp_path):
    for d in ("s1", "s2"):
        make.make_study(results, tmp_path / d, per_rater=8, seed=5)
    assert (tmp_path / "s1" / "manifest.json").read_bytes() == (tmp_path / "s2" / "manifest.json").read_bytes()
    for f in (tmp_path / "s1" / "images").iterdir():
        assert f.read_bytes() == (tmp_path / "s2" / "images" / f.name).read_bytes()


def test_ground_truth_fallback_and_truth_option(tmp_path):
    res = make_results(tmp_path / "res", methods=("a", "b"), queries=2, truth="ground-truth")
    m = make.make_study(res, tmp_path / "study")
    assert m["truth"] == "ground-truth"
    with pytest.raises(UsageError, match="no renders of method 'nope'"):
        make.make_study(res, tmp_path / "study", truth="nope")
    with pytest.raises(CuboidmapsError, match="at least two methods"):
        make.make_study(res, tmp_path / "study3", truth="a")


def test_bad_results_are_refused_with_reasons(results, tmp_path):
    with pytest.raises(CuboidmapsError, match="renders.parquet"):
        make.make_study(tmp_path / "nothing", tmp_path / "s")
    df = pd.read_parquet(results / "renders.parquet")
    df.drop(columns=["difficulty"]).to_parquet(results / "renders.parquet")
    with pytest.raises(CuboidmapsError, match="missing difficulty"):
        make.make_study(results, tmp_path / "s")
    df.loc[0, "png"] = "renders/gone.png"
    df.to_parquet(results / "renders.parquet")
    with pytest.raises(CuboidmapsError, match="gone.png"):
        make.make_study(results, tmp_path / "s")
    assert not (tmp_path / "s" / "manifest.json").exists()


def test_a_failed_remake_leaves_the_earlier_kit_whole(results, tmp_path):
    m = make.make_study(results, tmp_path / "s", per_rater=6)
    before = sorted(p.name for p in (tmp_path / "s" / "images").iterdir())
    (results / "renders" / "h0000-q00_diffuse-sphere_physical.png").write_bytes(b"not a png")
    with pytest.raises(CuboidmapsError, match="not a readable image"):
        make.make_study(results, tmp_path / "s", per_rater=6, seed=9)
    assert make.load_manifest(tmp_path / "s") == m
    assert sorted(p.name for p in (tmp_path / "s" / "images").iterdir()) == before
    assert sorted(p.name for p in (tmp_path / "s").iterdir() if p.name.startswith("."))  == []


def test_per_rater_smaller_than_the_catch_trials(results, tmp_path):
    m = make.make_study(results, tmp_path / "s", per_rater=2)
    assert m["catch_per_rater"] == 2 and len(make.rater_questions(m, "x")) == 2


def test_cli_make_json_and_usage_errors(results, tmp_path, capsys):
    assert main(["study", "make", str(results), "--out", str(tmp_path / "st"), "--per-rater", "9", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["questions"] == {"pair": 18, "identical": 6, "wrong": 6} and out["per_rater"] == 9
    assert main(["study", "make", str(results), "--out", str(tmp_path / "st"), "--per-rater", "0"]) == 2
    assert "--per-rater" in capsys.readouterr().err
    assert main(["study", "make", str(tmp_path / "none"), "--out", str(tmp_path / "st2")]) == 1
