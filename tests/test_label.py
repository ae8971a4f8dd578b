"""The labelling stage on the analytic tiny home: lights measured on the face, ambient, the
table, resuming, and bad input that is reported while the rest is labelled."""
import json

import numpy as np
import pandas as pd
import pytest

from cuboidmaps.labeling.label import label_home
from cuboidmaps.labeling.label_stage import label_dataset
from cuboidmaps.testing import make_tiny_dataset


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    root = make_tiny_dataset(tmp_path_factory.mktemp("lab") / "ds", height=256, width=512)
    return root, label_home(str(root), "h0000", str(root / "out"))


def test_ceiling_light_measured_on_the_face(labelled):
    _, r = labelled
    li = r["rooms"]["r0"]["faces"]["ceiling"]["light"]
    assert li["present"] and li["count"] == 1
    assert li["strength"] == [36000.0, 30000.0, 24000.0]  # colour kept, not grey
    assert abs(li["size_pct"] - 100 * 0.8 / 12) < 0.3  # 1 x 0.8 m of a 4 x 3 m ceiling
    assert np.allclose(li["position"], [0.5, 0.5], atol=0.01)
    assert abs(li["aspect"] - 1.25) < 0.05


def test_wall_lamp_and_unlit_faces(labelled):
    _, r = labelled
    faces = r["rooms"]["r1"]["faces"]
    li = faces["wall_xmax"]["light"]
    assert li["present"] and abs(li["size_pct"] - 100 * 0.3 / 7.8) < 0.3
    assert np.allclose(li["position"], [0.5, 1.75 / 2.6], atol=0.02)
    assert faces["ceiling"]["light"] == {"present": False, "count": 0}
    assert faces["floor"]["light"] is None  # floors carry no light label (thesis)
    for f in faces.values():
        assert f["ambient"] is not None and 400 < f["ambient"]["scalar"] < 2100


def test_room_cuboids(labelled):
    _, r = labelled
    c = r["rooms"]["r0"]["cuboid"]
    assert (c["width"], c["depth"]) == (4.0, 3.0) and abs(c["height"] - 2.6) < 0.01
    assert r["problems"] == [] and r["alignment"]["f0"]["correction_m"] < 0.01


def test_masks_and_overlay_written(labelled):
    root, _ = labelled
    import cv2

    m = cv2.imread(str(root / "out/homes/h0000/panos/k0/mask.png"), cv2.IMREAD_UNCHANGED)
    assert m.dtype == np.uint16 and m.shape == (256, 512)
    legend = json.loads((root / "out/homes/h0000/panos/k0/legend.json").read_text())
    assert {e["kind"] for e in legend["legend"]} >= {"floor", "ceiling", "wall", "passageway", "window"}
    assert cv2.imread(str(root / "out/homes/h0000/panos/k0/overlay.png")).shape == (256, 512, 3)


def test_dataset_table_resume_and_split(tmp_path):
    root = make_tiny_dataset(tmp_path / "ds", homes=3)
    rep = label_dataset(root, progress=False)
    assert rep["labelled_now"] == 3 and rep["problems"] == []
    out = root / "derived/labels"
    df = pd.read_parquet(out / "labels.parquet")
    # 2 rooms x (1 passageway + the cuboid's own view) x 3 homes
    assert len(df) == 12 and set(df["split"]) == {"train", "test"}
    assert df.groupby("home")["split"].nunique().max() == 1  # no home in two splits
    view = df[(df.room == "r0") & (df.viewpoint == "d0")].iloc[0]
    # looking into r0 from r1 through the door on x = 4: the far wall is x = 0
    assert view["back_face"] == "wall_xmin" and view["front_face"] == "wall_xmax"
    assert view["ceiling_light"] and view["ceiling_light_strength_class"] is not None
    again = label_dataset(root, progress=False)
    assert again["labelled_now"] == 0
    assert pd.read_parquet(out / "labels.parquet").equals(df)
    bins = json.loads((out / "bins.json").read_text())
    assert set(bins["parameters"]) >= {"ambient", "light_strength", "cuboid_dimension"}


def test_bad_input_reported_rest_labelled(tmp_path):
    root = make_tiny_dataset(tmp_path / "ds", homes=2)
    (root / "homes/h0000/panos/k1/depth.exr").unlink()  # a panorama without depth
    hj = root / "homes/h0001/home.json"
    v = json.loads(hj.read_text())
    for r in v["floors"][0]["rooms"]:
        r["polygon"] = [[x + 0.4, y] for x, y in r["polygon"]]
    for o in v["floors"][0]["passageways"] + v["floors"][0]["windows"]:
        o["segment"] = [[x + 0.4, y] for x, y in o["segment"]]
    hj.write_text(json.dumps(v))  # a floor plan that does not align
    rep = label_dataset(root, progress=False)
    msgs = [p["message"] for p in rep["problems"]]
    assert any("no depth" in m for m in msgs)
    assert any("does not align" in m for m in msgs)
    assert any("room has no panoramas" in m or "no panorama of the room sees" in m for m in msgs)
    r0 = json.loads((root / "derived/labels/homes/h0000/labels.json").read_text())["rooms"]["r0"]
    assert r0["faces"]["ceiling"]["light"]["present"]  # the rest of h0000 is labelled
    r1 = json.loads((root / "derived/labels/homes/h0000/labels.json").read_text())["rooms"]["r1"]
    assert r1["faces"]["floor"]["ambient"] is None  # undefined, never NaN
    h1 = json.loads((root / "derived/labels/homes/h0001/labels.json").read_text())
    assert h1["rooms"] == {}


def test_all_black_and_saturated_panoramas(tmp_path):
    from cuboidmaps import hdrio

    root = make_tiny_dataset(tmp_path / "ds", homes=1)
    p0 = root / "homes/h0000/panos/k0/rgb.exr"
    hdrio.write_rgb(p0, np.zeros((32, 64, 3), np.float32))
    p1 = root / "homes/h0000/panos/k1/rgb.exr"
    hdrio.write_rgb(p1, np.full((32, 64, 3), 65000.0, np.float32))
    r = label_home(str(root), "h0000", str(tmp_path / "out"))
    for room in r["rooms"].values():
        for f in room["faces"].values():
            if f["ambient"] is not None:
                assert np.isfinite(f["ambient"]["scalar"])
    assert r["rooms"]["r0"]["faces"]["ceiling"]["light"]["present"] is False
    msgs = " ".join(p["message"] for p in r["problems"])
    assert "all black" in msgs and ("saturated" in msgs or "same value" in msgs), msgs
