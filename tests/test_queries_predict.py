"""Queries (evaluation points on the destination floor, training points at destination cameras)
and the method-agnostic predict loop (maps, index, errors per query, resume), with a method of
known answer registered for the test."""
import json
import math

import numpy as np
import pandas as pd
import pytest

from cuboidmaps import cli, hdrio, schema
from cuboidmaps.baselines import cli as bcli
from cuboidmaps.baselines import method as mt
from cuboidmaps.baselines import queries as qs
from cuboidmaps.errors import CuboidmapsError, UsageError


class ConstantMethod(mt.Method):
    """Answers every query with a map whose value is the query point's x coordinate; fails on
    queries whose id ends in 'q1' when `fail_q1` (a missing file of an adapter, say)."""
    name = "test-constant"
    info = mt.MethodInfo(inputs=("point",), trains=False, output=(8, 16), kind="reference",
                         description="test method")

    def __init__(self, fail_q1: bool = False):
        self.fail_q1 = fail_q1
        self.calls = 0

    def predict(self, query):
        self.calls += 1
        if self.fail_q1 and query.query_id.endswith("q1"):
            raise CuboidmapsError(f"{query.query_id}.exr", "file", "missing")
        return np.full((8, 16, 3), query.point[0], dtype=np.float32)

    def representation(self, query):
        return {"x": query.point[0]}


@pytest.fixture
def registered(monkeypatch):
    monkeypatch.setitem(mt.REGISTRY, "test-constant", f"{__name__}:ConstantMethod")
    return ConstantMethod


def test_make_queries_points_on_visible_floor_and_deterministic(tiny_pairs):
    ds, pairs = tiny_pairs
    df = qs.make_queries(ds, pairs, split=None, per_pair=2, seed=3)
    assert list(df.columns) == list(qs.COLUMNS)
    assert len(df) == 2 * len(qs.read_pairs(pairs)) and not df.attrs["skipped"]
    assert df["query_id"].is_unique
    home = schema.load_home(ds / "homes" / df.iloc[0]["home"])
    for q in df.to_dict("records"):
        room = home.rooms()[q["dest_room"]]
        x0, y0, x1, y1 = room.bbox
        assert x0 + qs.WALL_MARGIN_M - 1e-9 <= q["point_x"] <= x1 - qs.WALL_MARGIN_M + 1e-9
        assert y0 + qs.WALL_MARGIN_M - 1e-9 <= q["point_y"] <= y1 - qs.WALL_MARGIN_M + 1e-9
        assert q["point_z"] == pytest.approx(room.floor_z + q["object_radius"])
        # the camera looks at the object
        d = np.array([q["point_x"] - q["cam_x"], q["point_y"] - q["cam_y"], q["point_z"] - q["cam_z"]])
        assert math.atan2(d[1], d[0]) == pytest.approx(q["cam_yaw"], abs=1e-6)
        assert q["cam_pitch"] < 0
    # the two points of a pair are far apart (lit differently), and the table is reproducible
    for _, g in df.groupby(["home", "source", "passageway", "dest_room"]):
        a, b = g[["point_x", "point_y"]].to_numpy()
        assert np.linalg.norm(a - b) > 1.0
    assert df.equals(qs.make_queries(ds, pairs, split=None, per_pair=2, seed=3))
    assert not df.equals(qs.make_queries(ds, pairs, split=None, per_pair=2, seed=4))


def test_visibility_rejects_points_behind_a_wall():
    pose = np.eye(4)
    depth = np.full((16, 32), 1.0, dtype=np.float32)  # a sphere of walls 1 m away
    pts = np.array([[0.5, 0.0, 0.0], [2.0, 0.0, 0.0]])
    assert qs._visible(pts, pose, depth).tolist() == [True, False]


def test_training_queries_target_is_the_destination_panorama(tiny_pairs):
    ds, pairs = tiny_pairs
    tq = qs.training_queries(ds, pairs)
    assert len(tq) == int((qs.read_pairs(pairs)["split"] == "train").sum())
    q = tq[0]
    pdir = ds / "homes" / q.home / "panos" / q.pair["dest_pano"]
    assert np.allclose(q.point, schema.load_pose(pdir)[:3, 3])
    m = qs.dest_pano_envmap(q, 16, 32)
    assert m.shape == (16, 32, 3) and m.dtype == np.float32 and np.isfinite(m).all()


def test_query_hides_labels_but_labels_reach_truth_readers(tiny_pairs):
    ds, pairs = tiny_pairs
    q = qs.to_query_objects(qs.make_queries(ds, pairs), ds, pairs)[0]
    lab = q.labels()
    assert "width" in lab and not any(k.startswith("label_") for k in lab)
    assert q.crop_ldr.dtype == np.uint8 and q.crop_hdr.dtype == np.float32
    with pytest.raises(ValueError, match="reads_truth"):
        mt.MethodInfo(inputs=("labels",), trains=False)


def test_unknown_method_names_the_nearest(registered):
    with pytest.raises(UsageError, match="did you mean test-constant"):
        mt.get("test-constnt")


def test_predict_writes_maps_index_and_errors_per_query_then_resumes(tiny_pairs, registered, tmp_path):
    ds, pairs = tiny_pairs
    queries = qs.to_query_objects(qs.make_queries(ds, pairs, split=None), ds, pairs)
    m = ConstantMethod(fail_q1=True)
    out = tmp_path / "pred"
    idx = bcli.predict_queries("test-constant", m, queries, out, dataset=ds, progress=False)
    assert len(idx) == len(queries)
    ok, bad = idx[idx.status == "ok"], idx[idx.status == "error"]
    assert len(bad) == len(queries) // 2 and all("missing" in e for e in bad["error"])
    r = ok.iloc[0]
    q = next(q for q in queries if q.query_id == r["query_id"])
    assert np.allclose(hdrio.read_rgb(out / r["map"]), q.point[0])
    assert json.loads((out / r["representation"]).read_text()) == {"x": q.point[0]}
    meta = json.loads((out / bcli.PREDICTION_JSON).read_text())
    assert meta["method"] == "test-constant" and meta["ok"] == len(ok) and meta["dataset"]["digest"]
    # a rerun answers only what was not answered
    m2 = ConstantMethod(fail_q1=False)
    idx2 = bcli.predict_queries("test-constant", m2, queries, out, dataset=ds, progress=False)
    assert m2.calls == len(bad) and (idx2.status == "ok").all()


def test_predict_and_methods_commands(tiny_pairs, registered, tmp_path, capsys):
    ds, pairs = tiny_pairs
    out = tmp_path / "p"
    assert cli.main(["predict", "--method", "test-constant", str(ds), "--pairs", str(pairs), "--out", str(out),
                     "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["ok"] == s["queries"] > 0
    assert qs.read_queries(out / qs.QUERIES_PARQUET)["query_id"].tolist() == \
        pd.read_parquet(out / bcli.PREDICTIONS_PARQUET)["query_id"].tolist()
    assert cli.main(["methods", "--json"]) == 0
    names = [m["name"] for m in json.loads(capsys.readouterr().out)["methods"]]
    assert "test-constant" in names
    assert cli.main(["predict", "--method", "test-constnt", str(ds), "--out", str(out)]) == 2
    assert "did you mean" in capsys.readouterr().err
    assert cli.main(["predict", str(tmp_path), str(ds), "--out", str(out)]) == 2  # not a run folder
    assert cli.main(["train", str(ds), "--method", "test-constant", "--out", str(tmp_path / "r")]) == 2
    assert cli.main(["predict", "--method", "test-constant", str(ds), "--pairs", str(tmp_path),
                     "--out", str(out)]) == 2  # no pairs.parquet
    assert "pairs.parquet" in capsys.readouterr().err


def test_read_queries_refuses_damaged_tables(tmp_path):
    bad = tmp_path / "q.parquet"
    bad.write_bytes(b"PAR1 not really")
    with pytest.raises(CuboidmapsError, match="not a readable Parquet"):
        qs.read_queries(bad)
    pd.DataFrame({"query_id": ["a"]}).to_parquet(bad)
    with pytest.raises(CuboidmapsError, match="missing"):
        qs.read_queries(bad)
