"""Issue 14, labelling faults 1-8, each on a small hand-made home (analytic depth, no Blender)
that reproduces it. Each test failed before its fix."""
import json

import cv2
import numpy as np
import pandas as pd
import pytest

from cuboidmaps import conventions as cv
from cuboidmaps import geometry, hdrio, schema
from cuboidmaps.labeling import cuboids as cb
from cuboidmaps.labeling import label as lb
from cuboidmaps.labeling import pair_stage as ps
from cuboidmaps.labeling import segmentation as sg
from cuboidmaps.labeling.label_stage import label_dataset
from cuboidmaps.labeling.pairs import PanoView, find_pairs, opening_view
from cuboidmaps.testing import TINY_HOME, box_panorama, make_tiny_dataset


def _home(v: dict) -> schema.Home:
    h, probs = schema.parse_home(v, "home.json")
    assert probs == []
    return h


def _tiny_home(**changes) -> dict:
    return json.loads(json.dumps(TINY_HOME)) | changes


# ---------------------------------------------------------------- 1: forward from the wall normal
def test_forward_into_l_shaped_room_from_the_passageway_wall():
    # r0 is an L; its door to r1 is on the inner-corner wall y = 2 (x 2..6), whose room side is
    # y < 2 although the vertex mean (2.67, 2.33) lies beyond it
    v = _tiny_home(floors=[{
        "id": "f0",
        "rooms": [{"id": "r0", "kind": "room", "polygon": [[0, 0], [6, 0], [6, 2], [2, 2], [2, 5], [0, 5], [0, 0]],
                   "floor_z": 0.0, "ceiling_z": 2.6},
                  {"id": "r1", "kind": "room", "polygon": [[2, 2], [6, 2], [6, 5], [2, 5], [2, 2]],
                   "floor_z": 0.0, "ceiling_z": 2.6}],
        "passageways": [{"id": "d0", "kind": "door", "rooms": ["r0", "r1"], "segment": [[3.5, 2], [4.5, 2]],
                         "bottom_z": 0.0, "top_z": 2.1}],
        "windows": []}], panoramas=[])
    home = _home(v)
    cuboid = cb.plan_cuboid(home.rooms()["r0"])
    (pid, other, fwd), _ = lb.viewpoints(home, "r0", cuboid)
    assert (pid, other) == ("d0", "r1") and np.allclose(fwd, [0, -1])  # from r1 into r0
    vf = cb.viewer_faces(cuboid, fwd)
    assert vf["front"] == "wall_ymax" and vf["back"] == "wall_ymin"
    assert vf["left"] == "wall_xmax" and vf["right"] == "wall_xmin"
    (_, _, fwd1), _ = lb.viewpoints(home, "r1", cb.plan_cuboid(home.rooms()["r1"]))
    assert np.allclose(fwd1, [0, 1])


def test_one_outward_side_for_either_orientation():
    ccw = np.array([[0, 0], [6, 0], [6, 2], [2, 2], [2, 5], [0, 5]], float)
    n = geometry.polygon_outward_normals(ccw)
    assert np.allclose(n, [[0, -1], [1, 0], [0, 1], [1, 0], [0, 1], [-1, 0]])
    assert np.allclose(geometry.polygon_outward_normals(ccw[::-1]), n[::-1][np.r_[1:6, 0]])


# ---------------------------------------------------------------- 2: lights over every panorama
def test_ceiling_light_seen_by_a_second_panorama_is_labelled(tmp_path):
    # k0 sees the most ceiling pixels, but a hanging shade in front of the panel hides it there;
    # the lower k2 in the same room sees the panel
    root = make_tiny_dataset(tmp_path / "ds", height=128, width=256)
    hd = root / "homes/h0000"
    v = json.loads((hd / "home.json").read_text())
    v["panoramas"].append({"id": "k2", "floor": "f0", "room": "r0"})
    schema.write_json(hd / "home.json", v)
    lo, hi = (0, 0, 0), (4, 3, 2.6)
    panel = (5, (1.5, 1.1, 2.6), (2.5, 1.9, 2.6), (36000.0, 30000.0, 24000.0))
    pose0 = cv.pose_from_position_yaw((2.0, 1.5, 1.5), 0.0)
    rgb, depth = box_panorama(lo, hi, pose0, 128, 256)
    o, d = geometry.equirect_rays(128, 256, pose0, dtype=np.float64)
    p = o + d * depth[..., None]
    shade = (p[..., 2] > 2.59) & (np.abs(p[..., 0] - 2.0) < 0.55) & (np.abs(p[..., 1] - 1.5) < 0.45)
    depth[shade] *= 0.7  # the shade, 0.3 of the way down
    hdrio.write_rgb(hd / "panos/k0/rgb.exr", rgb)
    hdrio.write_depth(hd / "panos/k0/depth.exr", depth)
    pose2 = cv.pose_from_position_yaw((3.5, 2.5, 0.6), 0.3)
    rgb2, depth2 = box_panorama(lo, hi, pose2, 128, 256, lights=[panel])
    (hd / "panos/k2").mkdir()
    hdrio.write_rgb(hd / "panos/k2/rgb.exr", rgb2)
    hdrio.write_depth(hd / "panos/k2/depth.exr", depth2)
    schema.write_json(hd / "panos/k2/pose.json", schema.pose_json(pose2))
    res = lb.label_home(str(root), "h0000", str(tmp_path / "out"))
    ceil = res["rooms"]["r0"]["faces"]["ceiling"]
    assert ceil["source_pano"] == "k0"  # the view with the most ceiling pixels...
    li = ceil["light"]
    assert li["present"] and li["count"] == 1 and li["panoramas"] == ["k2"]  # ...but k2 saw the light
    u0, v0, u1, v1 = li["boxes_m"][0]
    assert abs(u0 - 1.5) < 0.1 and abs(u1 - 2.5) < 0.1 and abs(v0 - 1.1) < 0.1 and abs(v1 - 1.9) < 0.1


def test_one_light_seen_twice_is_one_light():
    a = [{"box": (1.0, 1.0, 2.0, 1.8), "pixels": 300, "rgb": (1.0, 1.0, 1.0), "scalar": 1.0}]
    b = [{"box": (1.05, 0.98, 2.02, 1.75), "pixels": 120, "rgb": (1.0, 1.0, 1.0), "scalar": 1.0},
         {"box": (3.0, 0.2, 3.2, 0.4), "pixels": 10, "rgb": (1.0, 1.0, 1.0), "scalar": 1.0}]
    got = lb.fuse_face_lights([("k1", b), ("k0", a)])
    assert [(g["pano"], g["box"]) for g in got] == [("k0", (1.0, 1.0, 2.0, 1.8)), ("k1", (3.0, 0.2, 3.2, 0.4))]


# ---------------------------------------------------------------- 3: Easy/Hard: facing, thin tolerance
def test_lamp_on_the_door_wall_facing_away_is_hard():
    # source in r0 (x < 4), r0's face of the door wall at x = 4, wall 0.1 m thick: r1's face at
    # x = 4.1; a lamp on r1's side of that wall shines into r1 (+x), away from the viewer
    pose = cv.pose_from_position_yaw((2.0, 1.5, 1.5), 0.0)
    _, depth = box_panorama((0, 0, 0), (4, 3, 2.6), pose, 128, 256)
    src = PanoView("k0", "r0", depth, pose)
    g = np.linspace(1.2, 1.8, 3)
    lamp = np.array([[4.11, y, z] for y in g for z in (1.4, 1.6, 1.8)])
    facing_r1 = np.tile([1.0, 0.0, 0.0], (len(lamp), 1))
    assert not ps.is_easy(lamp, src, 0.0, 0.0, np.radians(90), facing_r1)
    # depth alone: 2.0 m to the wall against 2.11 m to the lamp is hidden under a tolerance
    # thinner than the wall (the old 0.05 m + 3 % of the distance called it seen)
    assert not ps.is_easy(lamp, src, 0.0, 0.0, np.radians(90))
    # the same lamp on r0's side of the wall, facing the viewer, is Easy
    mine = lamp - [0.12, 0, 0]
    assert ps.is_easy(mine, src, 0.0, 0.0, np.radians(90), -facing_r1)


# ---------------------------------------------------------------- 4: the panorama test per passageway
def test_destination_seen_through_d0_makes_no_pair_for_blocked_d1(tmp_path):
    root = make_tiny_dataset(tmp_path / "ds", height=128, width=256)  # only d0 is open in the depth
    v = _tiny_home()
    v["floors"][0]["passageways"].append({"id": "d1", "kind": "door", "rooms": ["r0", "r1"],
                                          "segment": [[4, 2.2], [4, 2.8]], "bottom_z": 0.0, "top_z": 2.1})
    home = _home(v)
    pv = [PanoView(r, room, hdrio.read_depth(root / f"homes/h0000/panos/{r}/depth.exr"),
                   schema.load_pose(root / f"homes/h0000/panos/{r}")) for r, room in (("k0", "r0"), ("k1", "r1"))]
    pairs, _ = find_pairs(home, pv)
    got = {(p.source, p.passageway) for p in pairs}
    assert ("k0", "d0") in got and ("k0", "d1") not in got and ("k1", "d1") not in got


# ---------------------------------------------------------------- 5: white point, float LDR
def _profile(root, name):
    meta = json.loads((root / "dataset.json").read_text())
    from cuboidmaps.labeling import lights as lt
    meta["thresholds"] = dict(lt.PROFILES[name].__dict__)
    schema.write_json(root / "dataset.json", meta)


def test_crops_under_the_relative_profile_are_not_white(tmp_path):
    root = make_tiny_dataset(tmp_path / "ds", height=64, width=128)
    _profile(root, "relative")
    label_dataset(root, progress=False)
    ps.pair_dataset(root, progress=False, size=32)
    df = pd.read_parquet(root / "derived/pairs/pairs.parquet")
    for rel in df["crop_ldr"]:
        ldr = cv2.imread(str(root / "derived/pairs" / rel))
        assert 20 < ldr.mean() < 235  # white was 12 (a multiplier): every crop was 255


def test_float_ldr_input_warned_and_labelled(tmp_path):
    root = make_tiny_dataset(tmp_path / "ds", height=64, width=128)
    for exr in sorted((root / "homes/h0000/panos").glob("*/rgb.exr")):
        hdrio.write_rgb(exr, np.clip(hdrio.read_rgb(exr) / 40000.0, 0, 1))  # display-referred [0, 1]
    rep = label_dataset(root, progress=False)
    assert any("display-referred" in p["message"] for p in rep["problems"])
    table = pd.read_parquet(root / "derived/labels/labels.parquet")
    assert table["ceiling_light"].any()  # the panel is still a light (every face was unlit)
    ps.pair_dataset(root, progress=False, size=32)
    df = pd.read_parquet(root / "derived/pairs/pairs.parquet")
    assert (df["difficulty"] == "easy").any()
    assert all(cv2.imread(str(root / "derived/pairs" / r)).mean() > 20 for r in df["crop_ldr"])  # not black


# ---------------------------------------------------------------- 6: measured heights segment
def test_wrong_plan_heights_are_measured_not_copied(tmp_path):
    root = make_tiny_dataset(tmp_path / "ds", height=128, width=256)
    truth = lb.label_home(str(root), "h0000", str(tmp_path / "exact"))
    hj = root / "homes/h0000/home.json"
    v = json.loads(hj.read_text())
    for r in v["floors"][0]["rooms"]:
        r["floor_z"], r["ceiling_z"] = 0.15, 2.4  # the plan is off by 0.15 and 0.2 m
    v["floors"][0]["passageways"][0]["bottom_z"] = 0.15  # clamped into the plan's rooms
    hj.write_text(json.dumps(v))
    res = lb.label_home(str(root), "h0000", str(tmp_path / "off"))
    for rid in ("r0", "r1"):
        c = res["rooms"][rid]["cuboid"]
        assert c["height_source"] == "depth" and abs(c["height"] - 2.6) < 0.05 and abs(c["floor_z"]) < 0.05
    for k in ("k0", "k1"):
        a = cv2.imread(str(tmp_path / f"exact/homes/h0000/panos/{k}/mask.png"), cv2.IMREAD_UNCHANGED)
        b = cv2.imread(str(tmp_path / f"off/homes/h0000/panos/{k}/mask.png"), cv2.IMREAD_UNCHANGED)
        assert (a == b).mean() > 0.995 and (b == sg.MISMATCH).mean() < 0.005
    assert truth["rooms"]["r0"]["faces"]["ceiling"]["light"]["present"]
    assert res["rooms"]["r0"]["faces"]["ceiling"]["light"]["present"]


# ---------------------------------------------------------------- 7: bins' k (alignment: test_labeling_geometry)
def test_bins_k_is_an_option(tmp_path):
    root = make_tiny_dataset(tmp_path / "ds", homes=3)
    label_dataset(root, progress=False, bins_k=2)
    bins = json.loads((root / "derived/labels/bins.json").read_text())
    assert bins["k"] == 2 and all(len(p["values"]) == 2 for p in bins["parameters"].values())


# ---------------------------------------------------------------- 8: invalid depth
def test_nan_and_zero_depth_are_invalid_never_seen_through(tmp_path):
    root = make_tiny_dataset(tmp_path / "ds", height=128, width=256)
    home = schema.load_home(root / "homes/h0000")
    pd0 = root / "homes/h0000/panos/k0"
    depth, pose = hdrio.read_depth(pd0 / "depth.exr"), schema.load_pose(pd0)
    door = home.floors[0].passageways[0]
    _, (x0, y0, x1, y1), _ = opening_view(PanoView("k0", "r0", depth, pose), door)
    bad = depth.copy()
    rows, cols = slice(int(y0), int(y1) + 2), slice(int(x0), int(x1) + 2)
    bad[rows, cols] = np.nan
    bad[rows, cols][::2] = 0.0
    seg = sg.segment_panorama(home, "r0", bad, pose)
    assert (seg.mask[rows, cols] == sg.INVALID).all()
    assert {e["kind"] for e in seg.legend} >= {"invalid"}
    frac, _, _ = opening_view(PanoView("k0", "r0", bad, pose), door)
    assert frac == 0.0  # NaN was "seen through" (1.0)
    pairs, _ = find_pairs(home, [PanoView("k0", "r0", bad, pose),
                                 PanoView("k1", "r1", hdrio.read_depth(root / "homes/h0000/panos/k1/depth.exr"),
                                          schema.load_pose(root / "homes/h0000/panos/k1"))])
    assert "k0" not in {p.source for p in pairs}


def test_daylight_and_floor_spill_are_not_fixtures():
    home = _home(_tiny_home())
    cub = cb.plan_cuboid(home.rooms()["r0"])
    win = ps.window_rects(home, "r0", cub)
    assert list(win) == ["wall_ymin"] and np.allclose(win["wall_ymin"][0], (1.5, 0.9, 3.0, 2.0))  # w0 from r0
    labels = {"cuboid": cub.to_json(), "faces": {
        "wall_ymin": {"light": {"present": True, "boxes_m": [[1.6, 1.0, 2.9, 1.9]]},  # the window's sky
                      "emitters": [{"box_m": [0.2, 0.0, 0.6, 0.4]}]},  # sun spilling up from the floor
        "ceiling": {"light": {"present": True, "boxes_m": [[1.5, 1.1, 2.5, 1.9]]}, "emitters": []}}}
    pts, nrm, areas, _ = ps.light_points(labels, windows=win)
    assert len(pts) == 20 * 16 and np.allclose(pts[:, 2], 2.59)  # only the ceiling panel, 5 cm cells
    assert np.isclose(areas.sum(), 0.8)


# ---------------------------------------------------------------- viewer faces against the truth
def test_viewer_face_accuracy_known_answer(tmp_path):
    from cuboidmaps.labeling import label_check

    root = make_tiny_dataset(tmp_path / "ds", height=32, width=64)
    res = {"h0000": lb.label_home(str(root), "h0000", str(tmp_path / "out"), write_masks=False)}
    # looking from r0 into r1 through d0 (x = 4) goes +x: back = r1's wall_xmax, left = wall_ymax
    into_r1 = {"front": "wall_xmin", "back": "wall_xmax", "left": "wall_ymax", "right": "wall_ymin"}
    into_r0 = {"front": "wall_xmax", "back": "wall_xmin", "left": "wall_ymin", "right": "wall_ymax"}
    truth = {"spaces": [{"id": "r0"}, {"id": "r1"}],
             "sees": [{"panorama": "k0", "passageway": "d0", "space": "r1", "viewer_faces": into_r1},
                      {"panorama": "k1", "passageway": "d0", "space": "r0", "viewer_faces": into_r0}]}
    schema.write_json(root / "homes/h0000/truth.json", truth)
    got = label_check.viewer_face_scores(root, res)
    assert got["viewer_face_accuracy"] == 1.0 and got["viewer_faces_scored"] == 2
    truth["sees"][1]["viewer_faces"] = into_r1  # the truth says r0 is seen the other way round
    schema.write_json(root / "homes/h0000/truth.json", truth)
    got = label_check.viewer_face_scores(root, res)
    assert got["viewer_face_accuracy"] == 0.5 and got["viewer_faces_wrong"] == ["h0000/r0/d0"]


def test_unreadable_depth_leaves_out_its_panorama_not_the_floor(tmp_path):
    root = make_tiny_dataset(tmp_path / "ds")
    (root / "homes/h0000/panos/k1/depth.exr").write_bytes(b"not an exr")
    res = lb.label_home(str(root), "h0000", str(tmp_path / "out"), write_masks=False)
    assert sum("depth.exr" in p["path"] for p in res["problems"]) == 1  # reported once
    assert res["rooms"]["r0"]["faces"]["ceiling"]["light"]["present"] and res["rooms"]["r1"]["panoramas"] == []
