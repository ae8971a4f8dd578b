"""Bin search (labeling/bins.py, docs/labels.md): the dynamic programme equals brute force, the
thesis's Table 3.1 profile, classification, bins.json round trip and its error messages."""
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.labeling import bins as B


@settings(max_examples=200)
@given(st.lists(st.integers(0, 40), min_size=1, max_size=40),
       st.lists(st.integers(-5, 45), min_size=1, max_size=11, unique=True),
       st.integers(1, 4))
def test_dp_equals_brute_force_exactly_on_integers(xs, cs, k):
    k = min(k, len(cs))
    a, sa = B.search_k(xs, k, cs)
    b, sb = B.search_k_bruteforce(xs, k, cs)
    assert sa == sb                                   # integer sums: both exact
    assert B.score(xs, a) == pytest.approx(sa, abs=1e-12)
    assert list(a) == sorted(a) and len(set(a)) == k and set(a) <= set(map(float, cs))


def test_dp_equals_brute_force_on_floats_and_unique_optimum():
    rng = np.random.default_rng(3)
    for _ in range(40):
        x = rng.lognormal(7, 1, int(rng.integers(5, 60)))
        c = np.sort(rng.choice(x, size=min(10, x.size), replace=False))
        k = int(rng.integers(1, 4))
        a, sa = B.search_k(x, k, c)
        b, sb = B.search_k_bruteforce(x, k, c)
        assert sa == pytest.approx(sb, rel=1e-12)
        if not np.array_equal(a, b):                  # only a tie may pick another subset
            assert B.score(x, a) == pytest.approx(B.score(x, b), rel=1e-12)


def test_default_candidates_reach_the_continuous_optimum():
    rng = np.random.default_rng(5)
    x = np.round(rng.gamma(2.0, 600.0, 30), 1)
    a, sa = B.search_k(x, 3)                          # candidates: the distinct values
    grid = np.union1d(np.unique(x), np.linspace(x.min() - 50, x.max() + 50, 25))
    _, sg = B.search_k_bruteforce(x, 3, grid)        # a finer set cannot do better
    assert sa == pytest.approx(sg, rel=1e-12)
    m, s1 = B.search_k([1, 2, 3, 10, 11], 1)
    assert list(m) == [3.0] and s1 == pytest.approx((2 + 1 + 0 + 7 + 8) / 5)


def test_many_candidates_use_quantiles_and_scale():
    x = np.random.default_rng(0).lognormal(7, 1, 20000)
    c = B.default_candidates(x, max_candidates=500)
    assert c.size <= 500 and np.isin(c, x).all()
    a, s = B.search_k(x, 3, c)
    assert a.size == 3 and s > 0


def test_errors_name_the_field():
    with pytest.raises(CuboidmapsError, match="k: expected 1 <= k <= 2"):
        B.search_k([1, 2, 3], 3, [1, 2])
    with pytest.raises(CuboidmapsError, match="no training values"):
        B.search_k([], 1)
    with pytest.raises(CuboidmapsError, match="training value 1 is nan"):
        B.search_k([1, float("nan")], 1)
    with pytest.raises(CuboidmapsError, match="unknown parameter"):
        B.search_parameter("colour", [1, 2], 1)


def test_thesis_profile_and_classification():
    t = B.get_bins_profile("thesis")
    assert t["ambient"].values == (250.0, 1250.0, 3500.0)
    assert t["light_strength"].values == (14000.0, 22000.0, 42500.0) and t["light_strength"].overridden == (2,)
    assert t["wall_light_size"].values == (5.0, 50.0, 92.5)
    assert t["ceiling_light_size"].values == (2.5, 17.5, 50.0)
    assert t["cuboid_dimension"].values == ((2.5, 2.0), (4.5, 3.0), (9.0, 5.0))
    amb = t["ambient"]
    assert amb.class_name(100) == "dark" and amb.class_name(2000) == "intermediate"
    assert amb.class_name(5000) == "bright"
    assert amb.classify(750.0) == 0                   # equidistant: the lower bin
    assert amb.classify(None) is None and amb.classify(float("nan")) is None
    dim = t["cuboid_dimension"]
    assert dim.class_name((3.0, 2.4, 2.5)) == "small" and dim.class_name((5.0, 4.0, 2.8)) == "medium"
    assert dim.class_name((10.0, 7.0, 3.2)) == "large"
    with pytest.raises(CuboidmapsError, match="width, depth, height"):
        dim.classify((1.0, 2.0))
    with pytest.raises(CuboidmapsError, match="expected one of thesis"):
        B.get_bins_profile("x")


def test_search_bins_and_dimension_pairs():
    rng = np.random.default_rng(2)
    rooms = np.column_stack([rng.choice([2.4, 2.6, 4.4, 4.6, 8.8, 9.2], 60),
                             rng.choice([2.4, 2.6, 4.4, 4.6, 8.8, 9.2], 60),
                             rng.choice([2.0, 3.0, 5.0], 60)])
    train = {"cuboid_dimension": rooms, "ambient": rng.gamma(2.0, 600.0, 200),
             "light_strength": rng.uniform(14000, 45000, 80), "wall_light_size": rng.uniform(2, 95, 50),
             "ceiling_light_size": []}
    bins = B.search_bins(train, k=3, provenance={"train_homes": ["h0", "h1"]})
    assert bins.profile == "search" and "ceiling_light_size" not in bins.parameters
    dim = bins["cuboid_dimension"]
    horiz = [s for s, _ in dim.values]                # one per cluster (within it, a tie)
    assert horiz[0] in (2.4, 2.6) and horiz[1] in (4.4, 4.6) and horiz[2] in (8.8, 9.2)
    assert [z for _, z in dim.values] == [2.0, 3.0, 5.0]
    assert dim.n_train == 60 and dim.score > 0
    amb = bins["ambient"]
    assert amb.score == pytest.approx(B.score(train["ambient"], amb.values))
    k2 = B.search_bins({"ambient": [1.0, 2.0, 10.0]}, k=2)
    assert k2["ambient"].classes == ("c0", "c1") and k2["ambient"].values == (1.0, 10.0)


def test_bins_json_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    bins = B.search_bins({"ambient": rng.gamma(2.0, 600.0, 100),
                          "cuboid_dimension": rng.uniform(2, 9, (20, 3))}, provenance={"seed": 0})
    for b in (bins, B.THESIS_BINS):
        p = B.write_bins(tmp_path / f"{b.profile}.json", b)
        back = B.load_bins(p)
        assert back.to_json() == b.to_json()
        assert p.read_bytes() == B.write_bins(tmp_path / "again.json", back).read_bytes()
    d = json.loads((tmp_path / "thesis.json").read_text())
    assert d["format_version"] == 1 and d["parameters"]["ambient"]["values"] == [250.0, 1250.0, 3500.0]


def test_bins_json_errors_name_file_and_field(tmp_path):
    good = B.THESIS_BINS.to_json()
    bad = json.loads(json.dumps(good))
    bad["parameters"]["ambient"]["values"] = [3500, 1250, 250]
    bad["parameters"]["light_strength"]["values"] = [1, 2]
    bad["parameters"]["colour"] = {}
    p = tmp_path / "bins.json"
    p.write_text(json.dumps(bad))
    with pytest.raises(CuboidmapsError) as e:
        B.load_bins(p)
    msgs = [str(x) for x in e.value.problems]
    assert any("parameters.ambient.values: expected ascending values" in m and str(p) in m for m in msgs)
    assert any("parameters.light_strength.values: expected k = 3 values, got 2" in m for m in msgs)
    assert any("parameters.colour: unknown parameter" in m for m in msgs)
    p.write_text("{")
    with pytest.raises(CuboidmapsError, match="invalid JSON"):
        B.load_bins(p)
