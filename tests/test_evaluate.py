"""evaluate: the query subset, method resolution, and (slow) the whole loop on the tiny analytic
pairs: records with provenance, renders, resume without rendering again, same bytes."""
import pandas as pd
import pytest

from cuboidmaps.errors import UsageError
from cuboidmaps.metrics import evaluate as ev


def _queries(n_pairs_easy, n_pairs_hard):
    rows = []
    for d, n in (("easy", n_pairs_easy), ("hard", n_pairs_hard)):
        for p in range(n):
            for spot in (0, 1):
                rows.append({"query_id": f"h{p}-{d}-q{spot}", "home": f"h{p}", "source": "k0", "passageway": "d0",
                             "dest_room": f"r-{d}", "difficulty": d, "spot": spot})
    return pd.DataFrame(rows)


def test_select_queries_keeps_pairs_and_both_difficulties():
    df = _queries(5, 5)
    sub = ev.select_queries(df, 6, seed=0)
    assert len(sub) == 6 and set(sub["difficulty"]) == {"easy", "hard"}
    assert list(sub["query_id"]) == sorted(sub["query_id"])
    # whole pairs: both spots of every chosen pair
    assert (sub.groupby(["home", "dest_room"]).size() == 2).all()
    assert sub.equals(ev.select_queries(df, 6, seed=0))
    assert not sub.equals(ev.select_queries(df, 6, seed=1))
    assert len(ev.select_queries(df, None)) == len(df) == len(ev.select_queries(df, 100))
    # only Hard pairs exist: the subset is all Hard, never short
    assert len(ev.select_queries(_queries(0, 4), 4)) == 4


def test_resolve_methods_ground_truth_first_and_clear_errors(tmp_path):
    src = ev.resolve_methods(["source-panorama"], [], {})
    assert [s.name for s in src] == ["ground-truth", "source-panorama"]
    assert src[0].kind == "reference"
    with pytest.raises(UsageError, match="did you mean"):
        ev.resolve_methods(["sorce-panorama"], [], {})
    with pytest.raises(UsageError, match="--runs"):
        ev.resolve_methods(["constant-ambient"], [], {})  # trains: needs its run folder
    with pytest.raises(UsageError, match="not a run folder"):
        ev.resolve_methods([], [tmp_path], {})


def test_settings_refuse_bad_values():
    with pytest.raises(UsageError, match="--objects"):
        ev.Settings(objects=("teapot",)).check()
    with pytest.raises(UsageError, match="--samples"):
        ev.Settings(samples=0).check()
    with pytest.raises(UsageError, match="sphere"):
        ev.Settings(sphere_scale=0.0).check()
