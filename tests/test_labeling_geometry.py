"""Floor reconstruction and alignment, face segmentation, room cuboids and the split, on the
analytic tiny dataset (exact depth, no Blender)."""
import json

import numpy as np
import pytest

from cuboidmaps import hdrio, schema
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.labeling import cuboids as cb
from cuboidmaps.labeling import floorplan as fp
from cuboidmaps.labeling import segmentation as sg
from cuboidmaps.labeling import splits
from cuboidmaps.testing import make_tiny_dataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = make_tiny_dataset(tmp_path_factory.mktemp("tiny") / "ds", height=128, width=256)
    home = schema.load_home(root / "homes/h0000")
    panos = {k: (hdrio.read_depth(root / f"homes/h0000/panos/{k}/depth.exr"),
                 schema.load_pose(root / f"homes/h0000/panos/{k}")) for k in ("k0", "k1")}
    return root, home, panos


def _moved(home, dx=0.0, dy=0.0, deg=0.0):
    v = home.to_json()
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))

    def f(p):
        return [c * p[0] - s * p[1] + dx, s * p[0] + c * p[1] + dy]

    fl = v["floors"][0]
    for r in fl["rooms"]:
        r["polygon"] = [f(p) for p in r["polygon"]]
    for o in fl["passageways"] + fl["windows"]:
        o["segment"] = [f(p) for p in o["segment"]]
    h, probs = schema.parse_home(v, "home.json")
    assert probs == []
    return h


def test_segmentation_of_exact_box(tiny):
    _, home, panos = tiny
    seg = sg.segment_panorama(home, "r0", *panos["k0"])
    kinds = {e["index"]: e["kind"] for e in seg.legend}
    assert set(kinds.values()) == {"floor", "ceiling", "wall", "passageway", "window"}
    assert seg.fraction(sg.MISMATCH) == 0 and seg.fraction(sg.OCCLUDED) == 0
    # the camera is at 1.5 m of a 2.6 m room: more floor than ceiling... by solid angle the
    # ceiling is nearer, so it covers more pixels; both are large
    assert seg.fraction(sg.FLOOR) > 0.2 and seg.fraction(sg.CEILING) > 0.25
    # the door d0 (x = 4, y 1..1.9, z 0..2.1) is seen where the conventions put it
    door = next(e for e in seg.legend if e["kind"] == "passageway")
    assert door["id"] == "d0" and door["edge"] == 1
    ys, xs = np.nonzero(seg.mask == door["index"])
    assert ys.size > 100


def test_segmentation_marks_occluders(tiny):
    _, home, panos = tiny
    depth, pose = panos["k0"]
    d = depth.copy()
    d[60:70, 100:110] *= 0.5  # something in front of the wall
    seg = sg.segment_panorama(home, "r0", d, pose)
    assert (seg.mask[60:70, 100:110] == sg.OCCLUDED).all()


def test_segmentation_unknown_room(tiny):
    _, home, panos = tiny
    with pytest.raises(CuboidmapsError, match="'r9'"):
        sg.segment_panorama(home, "r9", *panos["k0"])


def test_floor_fusion_and_alignment(tiny):
    _, home, panos = tiny
    rec = fp.fuse_floor(panos.values(), home.floors[0])
    al = fp.align_floorplan(rec, home.floors[0])
    assert al.residual_m < 0.02 and al.correction_m < 0.01 and al.fitness > 0.95
    assert fp.floorplan_iou(rec, home.floors[0]) > 0.7


@pytest.mark.parametrize("dx,dy,deg", [(0.3, 0, 0), (0, 0, 6), (0.6, 0.2, 0)])
def test_misaligned_plan_refused(tiny, dx, dy, deg):
    _, home, panos = tiny
    rec = fp.fuse_floor(panos.values(), home.floors[0])
    with pytest.raises(CuboidmapsError, match="does not align") as e:
        fp.align_floorplan(rec, _moved(home, dx, dy, deg).floors[0])
    assert e.value.path == "home.json" and "floors[f0]" in e.value.field


def test_small_misalignment_accepted_and_reported(tiny):
    _, home, panos = tiny
    rec = fp.fuse_floor(panos.values(), home.floors[0])
    al = fp.align_floorplan(rec, _moved(home, 0.03).floors[0])
    assert abs(al.translation_m[0] - 0.03) < 0.005  # the motion taking the scan onto the plan


@pytest.mark.parametrize("dx,dy,deg", [(0.03, 0, 0), (0, 0.1, 0), (0.08, -0.05, 2)])
def test_alignment_correction_applied(tiny, dx, dy, deg):
    # issue 14, fault 7: the correction was estimated and never applied; now the plan is moved
    # onto the scan, so the corrected plan's walls are where the depth says
    _, home, panos = tiny
    moved = _moved(home, dx, dy, deg)
    rec = fp.fuse_floor(panos.values(), moved.floors[0])
    al = fp.align_floorplan(rec, moved.floors[0])
    assert al.applied
    fixed = fp.corrected_home(moved, {"f0": al.to_json()})
    for a, b in zip(fixed.rooms()["r0"].vertices, home.rooms()["r0"].vertices):
        assert np.hypot(*(a - b)) < 0.01
    d0 = np.asarray(fixed.floors[0].passageways[0].segment)
    assert np.abs(d0 - np.asarray(home.floors[0].passageways[0].segment)).max() < 0.01


def test_room_cuboid_from_depth(tiny):
    _, home, panos = tiny
    c = cb.room_cuboid(home.rooms()["r0"], [panos["k0"]])
    assert c.height_source == "depth" and abs(c.height - 2.6) < 0.01
    assert (c.width, c.depth) == (4.0, 3.0) and c.centre == (2.0, 1.5)
    assert cb.edge_faces(home.rooms()["r0"], c) == ["wall_ymin", "wall_xmax", "wall_ymax", "wall_xmin"]


def test_room_cuboid_rotated_room(tiny):
    _, home, _ = tiny
    room = _moved(home, 1.0, 2.0, 20.0).rooms()["r0"]
    c = cb.plan_cuboid(room)
    assert abs(np.degrees(c.yaw) - 20.0) < 1e-6 and abs(c.width - 4) < 1e-9 and abs(c.depth - 3) < 1e-9


def test_viewer_faces():
    c = cb.RoomCuboid("r", (0, 0), 0.0, 4, 3, 0, 2.5, "depth")
    v = cb.viewer_faces(c, (1, 0))  # looking along +x into the room
    assert v["back"] == "wall_xmax" and v["front"] == "wall_xmin"
    assert v["left"] == "wall_ymax" and v["right"] == "wall_ymin"
    v = cb.viewer_faces(c, (0, -1))  # looking along -y
    assert v["back"] == "wall_ymin" and v["left"] == "wall_xmax"


def test_no_ceiling_falls_back_to_plan(tiny):
    _, home, panos = tiny
    depth, pose = panos["k0"]
    d = depth.copy()
    d[:64] = np.inf  # nothing seen above the horizon
    c = cb.room_cuboid(home.rooms()["r0"], [(d, pose)])
    assert c.height_source == "floor plan" and c.height == 2.6


def test_split_by_home(tmp_path):
    ids = [f"h{i:04d}" for i in range(20)]
    s = splits.make_split(ids, seed=3)
    assert len(s["test"]) == 2 and not set(s["train"]) & set(s["test"])
    assert s == splits.make_split(list(reversed(ids)), seed=3)
    assert s != splits.make_split(ids, seed=4)
    assert splits.load_or_make_split(tmp_path, ids, seed=3) == s
    assert json.loads((tmp_path / "split.json").read_text()) == s
    with pytest.raises(CuboidmapsError, match="one split"):
        splits.load_or_make_split(tmp_path, ids, seed=5)
    assert splits.make_split(["a"], seed=0)["test"] == []


def test_convex_fast_path_equals_general_path(tiny, monkeypatch):
    """The plane-based path for convex rooms and the general per-segment path give the same
    mask (the general one serves L-shaped and other non-convex rooms)."""
    _, home, panos = tiny
    fast = sg.segment_panorama(home, "r0", *panos["k0"])
    monkeypatch.setattr(sg, "_is_convex", lambda v: False)
    slow = sg.segment_panorama(home, "r0", *panos["k0"])
    assert np.mean(fast.mask == slow.mask) > 0.999
    assert np.allclose(fast.model_distance, slow.model_distance, rtol=1e-5)


def test_l_shaped_room_is_not_convex():
    assert not sg._is_convex(np.array([[0, 0], [4, 0], [4, 2], [2, 2], [2, 4], [0, 4]], float))
    assert sg._is_convex(np.array([[0, 0], [4, 0], [4, 3], [0, 3]], float))


def test_upright_separable_path_equals_plane_path(tiny):
    """For an upright camera the separable exit distances equal the plane path's."""
    _, home, panos = tiny
    room = home.rooms()["r0"]
    depth, pose = panos["k0"]
    h, w = depth.shape
    t1, s1 = sg._UprightBands(room, pose, h, w).exit(0, h)
    t2, s2 = sg._ConvexBands(room, pose, h, w).exit(0, h)
    assert np.allclose(t1, t2, rtol=1e-4) and np.mean(s1 == s2) > 0.999
