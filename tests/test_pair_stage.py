"""The pairs stage end to end on the analytic tiny dataset (labels first)."""
import json

import numpy as np
import pandas as pd
import pytest

from cuboidmaps.errors import UsageError
from cuboidmaps.labeling.label_stage import label_dataset
from cuboidmaps.labeling.pair_stage import is_easy, light_points, pair_dataset
from cuboidmaps.labeling.pairs import PanoView
from cuboidmaps.testing import make_tiny_dataset


@pytest.fixture(scope="module")
def paired(tmp_path_factory):
    root = make_tiny_dataset(tmp_path_factory.mktemp("pr") / "ds", height=128, width=256, homes=3)
    label_dataset(root, progress=False)
    rep = pair_dataset(root, progress=False, size=48)
    return root, rep, pd.read_parquet(root / "derived/pairs/pairs.parquet")


def test_pairs_table(paired):
    root, rep, df = paired
    assert rep["pairs"] == 6 and rep["homes_in_two_splits"] == 0 and rep["problems"] == []
    assert set(df["difficulty"]) <= {"easy", "hard"}
    r = df[(df.home == "h0000") & (df.source == "k0")].iloc[0]
    # destination r1 seen from r0 through the door on x = 4: looking along +x, far wall x = 7
    assert r["dest_room"] == "r1" and r["label_back_face"] == "wall_xmax"
    assert r["label_back_light"]  # r1's lamp is on its far wall
    assert set(df["difficulty"]) == {"easy"}  # each room's light is in view through the door
    assert (root / "derived/pairs" / r["crop_ldr"]).exists() and (root / "derived/pairs" / r["crop_hdr"]).exists()
    assert (root / "derived/pairs/contact_sheet.png").exists()
    assert df.groupby("home")["split"].nunique().max() == 1


def test_easy_needs_a_visible_light(paired):
    root, _, _ = paired
    hl = json.loads((root / "derived/labels/homes/h0000/labels.json").read_text())
    pts, nrm, areas, _ = light_points(hl["rooms"]["r1"], emitters=False)
    (u0, v0, u1, v1), = hl["rooms"]["r1"]["faces"]["wall_xmax"]["light"]["boxes_m"]
    assert np.allclose(pts[:, 0], 7 - 0.01) and np.allclose(nrm, [-1, 0, 0])
    # cells of at most 5 cm cover the whole box: their areas sum to it
    assert len(pts) == np.ceil((u1 - u0) / 0.05) * np.ceil((v1 - v0) / 0.05)
    assert np.isclose(areas.sum(), (u1 - u0) * (v1 - v0))
    depth = np.full((64, 128), 100.0, np.float32)
    pose = np.eye(4)
    pose[:3, 3] = [2.0, 1.5, 1.5]
    src = PanoView("k", "r0", depth, pose)
    assert is_easy(pts, src, 0.0, 0.0, np.radians(90))  # looking along +x at it
    assert not is_easy(pts, src, np.pi, 0.0, np.radians(90))  # looking away
    hidden = PanoView("k", "r0", np.full((64, 128), 1.0, np.float32), pose)
    assert not is_easy(pts, hidden, 0.0, 0.0, np.radians(90))  # a wall 1 m away hides it


def test_pair_needs_labels(tmp_path):
    root = make_tiny_dataset(tmp_path / "ds")
    with pytest.raises(UsageError, match="run `cuboidmaps label"):
        pair_dataset(root, progress=False)


def test_bad_passageway_reported_rest_processed(tmp_path):
    # issue 14, fault 7: a passageway off its wall drops that passageway, not the home
    root = make_tiny_dataset(tmp_path / "ds", homes=2)
    hj = root / "homes/h0001/home.json"
    v = json.loads(hj.read_text())
    v["floors"][0]["passageways"][0]["segment"] = [[2, 1], [2, 2]]  # not on a shared wall
    hj.write_text(json.dumps(v))
    lrep = label_dataset(root, progress=False)
    assert any("wall shared" in p["message"] and "left out" in p["message"] for p in lrep["problems"])
    table = pd.read_parquet(root / "derived/labels/labels.parquet")
    assert set(table[table.home == "h0001"]["room"]) == {"r0", "r1"}  # the home is labelled
    assert table[table.home == "h0001"]["viewpoint"].isna().all()  # without the bad passageway
    prep = pair_dataset(root, progress=False, size=16)
    assert any("wall shared" in p["message"] for p in prep["problems"])
    df = pd.read_parquet(root / "derived/pairs/pairs.parquet")
    assert set(df["home"]) == {"h0000"} and len(df) == 2


def test_rerun_resumes_and_redoes_what_is_missing(tmp_path):
    root = make_tiny_dataset(tmp_path / "ds", homes=2)
    label_dataset(root, progress=False)
    pair_dataset(root, progress=False, size=16)
    out = root / "derived/pairs"
    first = pd.read_parquet(out / "pairs.parquet")
    fresh_bytes = (out / "pairs.parquet").read_bytes()
    pair_dataset(root, progress=False, size=16)  # every home read back from its pairs.json
    assert (out / "pairs.parquet").read_bytes() == fresh_bytes
    crop = out / first.iloc[0]["crop_hdr"]
    other = out / first[first.home == "h0001"].iloc[0]["crop_hdr"]
    t_other = other.stat().st_mtime_ns
    crop.unlink()  # an interrupted run lost this home's crop: the home is redone, the other kept
    pair_dataset(root, progress=False, size=16)
    assert crop.exists() and other.stat().st_mtime_ns == t_other
    assert pd.read_parquet(out / "pairs.parquet").equals(first)
    pair_dataset(root, progress=False, size=24)  # other crop size: every home redone
    assert pd.read_parquet(out / "pairs.parquet")["crop_size"].eq(24).all()
