"""CuboidMap: representation, viewer-relative faces, constructors (classes + Table 3.1 bins,
continuous labels), the JSON form and its validation, blending weights."""
import json
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cuboidmaps import conventions as cv
from cuboidmaps.cuboidmap import (CuboidMap, Light, blend_at, blend_envmaps, blend_weights, light_rectangle,
                                  viewer_face_map)
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.labeling.classes_to_cuboid import cuboid_from_classes


def room(**kw):
    amb = {f: (100.0 * (i + 1),) * 3 for i, f in enumerate(cv.FACE_NAMES)}
    args = dict(centre=(1.0, 2.0, 1.35), yaw=0.3, size=(4.5, 3.0, 2.7), ambient=amb,
                lights=(Light("ceiling", (0.3, -0.2), (1.0, 0.8), (20000.0, 18000.0, 15000.0)),
                        Light("wall_ymax", (0.5, 0.1), (1.5, 1.2), (15000.0, 14000.0, 13000.0))),
                view_dir=(0.0, 1.0))
    args.update(kw)
    return CuboidMap(**args)


def fields(e: CuboidmapsError):
    return {p.field for p in e.problems}


# ---------------------------------------------------------------- frames and viewer faces
def test_local_world_round_trip_and_pose():
    m = room()
    p = np.array([[0.3, -1.2, 2.0], [5.0, 1.0, -1.0]])
    assert np.allclose(m.to_world(m.to_local(p)), p)
    assert np.allclose(m.to_local(m.centre), 0)
    assert cv.check_rigid(m.cuboid_to_world) is None
    # local +x is world azimuth yaw
    assert np.allclose(m.to_world([1, 0, 0]) - m.centre, [math.cos(0.3), math.sin(0.3), 0])


def test_viewer_faces_axis_aligned():
    assert viewer_face_map(0.0, (0, 1)) == {"back": "wall_ymax", "front": "wall_ymin", "left": "wall_xmin",
                                            "right": "wall_xmax", "floor": "floor", "ceiling": "ceiling"}
    assert viewer_face_map(0.0, (1, 0))["back"] == "wall_xmax"
    assert viewer_face_map(0.0, (1, 0))["left"] == "wall_ymax"  # looking along +x, +y is on the left
    assert viewer_face_map(0.0, (-1, 0.1))["back"] == "wall_xmin"
    # the cuboid's yaw rotates the walls: a cuboid turned by +90 deg has its +x wall facing world +y
    assert viewer_face_map(math.pi / 2, (0, 1))["back"] == "wall_xmax"


@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi))
def test_viewer_faces_are_a_rotation(yaw, view):
    mp = viewer_face_map(yaw, (math.cos(view), math.sin(view)))
    walls = [mp[k] for k in ("back", "left", "front", "right")]
    assert sorted(walls) == sorted(("wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax"))
    # back's outward normal is within 45 degrees of the view, and left is 90 degrees counter-clockwise
    normal_az = {"wall_xmax": 0.0, "wall_ymax": math.pi / 2, "wall_xmin": math.pi, "wall_ymin": -math.pi / 2}
    diff = (normal_az[mp["back"]] + yaw - view + math.pi) % (2 * math.pi) - math.pi
    assert abs(diff) <= math.pi / 4 + 1e-9
    dl = (normal_az[mp["left"]] - normal_az[mp["back"]]) % (2 * math.pi)
    assert abs(dl - math.pi / 2) < 1e-9


# ---------------------------------------------------------------- constructors
CLASSES = {"size": "medium",
           "ambient": {"floor": "dark", "ceiling": "intermediate", "front": 1, "back": "bright",
                       "left": "intermediate", "right": "dark"},
           "light_presence": {"ceiling": True, "back": "yes", "front": False, "left": "no", "right": False},
           "light_size": {"ceiling": "small", "back": "large"},
           "light_strength": {"ceiling": "bright", "back": 0}}


def test_from_classes_uses_table_3_1():
    m = cuboid_from_classes(CLASSES, view_dir=(1, 0), anchor=(2.0, 3.0, 0.0))
    assert m.size == (4.5, 4.5, 3.0)  # medium: (side, height) = (4.5, 3)
    # thesis placement: the anchor is the passageway's base, centred on the front wall's floor line
    front_centre_floor = m.to_world([0.0, -2.25, -1.5])
    assert np.allclose(front_centre_floor, [2.0, 3.0, 0.0])
    names = m.viewer_faces()
    assert names["back"] == "wall_ymax" and names["front"] == "wall_ymin"
    assert m.ambient["floor"] == (250.0,) * 3 and m.ambient[names["back"]] == (3500.0,) * 3
    assert m.ambient[names["front"]] == (1250.0,) * 3
    by_face = {lt.face: lt for lt in m.lights}
    assert set(by_face) == {"ceiling", names["back"]}
    ceil = by_face["ceiling"]
    W, D, H = 4.5, 4.5, 3.0
    assert ceil.strength == (42500.0,) * 3 and ceil.center == (0.0, 0.0)
    assert math.isclose(ceil.extent[0] * ceil.extent[1], 0.025 * W * D)
    assert math.isclose(ceil.extent[0] / ceil.extent[1], 1.14)  # across / along the view
    back = by_face[names["back"]]
    assert back.strength == (14000.0,) * 3
    assert math.isclose(back.extent[0] * back.extent[1], 0.925 * W * H)  # area kept when clamped
    assert back.extent[1] <= H + 1e-12 and back.extent[0] <= W


def test_light_rectangle_clamps_keep_area():
    w, h = light_rectangle(0.5, 1.14, 4.0, 2.0)
    assert math.isclose(w * h, 4.0) and math.isclose(w / h, 1.14)
    w, h = light_rectangle(0.925, 1.14, 4.5, 2.7)  # too tall at 1.14: full height, area kept
    assert h == 2.7 and math.isclose(w * h, 0.925 * 4.5 * 2.7)
    w, h = light_rectangle(0.9, 1.14, 1.0, 5.0)  # too wide: full width
    assert w == 1.0 and math.isclose(w * h, 0.9 * 5.0)


def test_from_labels_viewer_positions():
    labels = {"width": 4.0, "depth": 3.0, "height": 2.5,
              "ambient": {f: 100.0 for f in cv.VIEWER_FACE_NAMES},
              "lights": [{"face": "left", "strength": [1, 2, 3], "size": 0.02, "center": [0.9, 0.5]},
                         {"face": "front", "strength": 5, "size": 0.02, "center": [0.9, 0.5]},
                         {"face": "ceiling", "strength": 5, "size": 0.01, "center": [0.5, 1.0]}]}
    m = CuboidMap.from_labels(labels, view_dir=(0, 1), centre=(0, 0, 1.25))
    left, front, ceil = m.lights
    # on the left wall (x = -2, seen facing -x) the viewer's right is +y, the back wall's side
    assert left.face == "wall_xmin" and left.center[0] > 1.0
    # on the front wall (y = -1.5, facing -y) the viewer's right is -x
    assert front.face == "wall_ymin" and front.center[0] < -1.0
    # v = 1 on the ceiling: against the back wall (moved back onto the face)
    assert ceil.face == "ceiling" and math.isclose(ceil.center[1] + ceil.extent[1] / 2, 1.5)
    assert left.strength == (1.0, 2.0, 3.0)


def test_constructors_report_bad_classes():
    bad = dict(CLASSES, size="huge", ambient=dict(CLASSES["ambient"], back="blinding"),
               light_presence=dict(CLASSES["light_presence"], floor=True, left=True),
               light_size=dict(CLASSES["light_size"], left=7))
    with pytest.raises(CuboidmapsError) as e:
        cuboid_from_classes(bad, view_dir=(1, 0), anchor=(0, 0, 0))
    assert {"size", "ambient.back", "light_presence.floor", "light_size.left", "light_strength.left"} <= fields(e.value)
    with pytest.raises(CuboidmapsError) as e:
        CuboidMap.from_labels({"width": 0, "depth": -1, "height": float("nan"), "ambient": {}},
                              view_dir=(0, 0), centre=(0, 0, 0))
    assert {"width", "depth", "height", "view_dir"} <= fields(e.value)


# ---------------------------------------------------------------- JSON form
def test_json_round_trip(tmp_path):
    m = room()
    assert CuboidMap.from_json(json.loads(json.dumps(m.to_json()))) == m
    m.save(tmp_path / "c.json")
    assert CuboidMap.load(tmp_path / "c.json") == m
    # the 4x4 pose form is accepted too
    v = m.to_json()
    v["pose"] = {"cuboid_to_world": m.cuboid_to_world.tolist()}
    m2 = CuboidMap.from_json(v)
    assert np.allclose(m2.centre, m.centre) and math.isclose(m2.yaw, m.yaw)


@given(st.floats(0.1, 20), st.floats(0.1, 20), st.floats(0.1, 10), st.floats(-7, 7),
       st.floats(0.01, 0.99), st.floats(0.01, 0.99), st.floats(0, 1e5))
def test_json_round_trip_property(w, d, h, yaw, fs, ft, s):
    light = Light("wall_xmin", ((fs - 0.5) * d * 0.5, (ft - 0.5) * h * 0.5), (d * 0.4, h * 0.4), (s, s / 2, 0.0))
    m = CuboidMap.constant((1, 2, 3), (w, d, h), 7.0, yaw=yaw).with_lights([light])
    assert CuboidMap.from_json(json.loads(json.dumps(m.to_json()))) == m


def _bad(v, path="c.json"):
    with pytest.raises(CuboidmapsError) as e:
        CuboidMap.from_json(v, path)
    assert all(p.path == path for p in e.value.problems)
    return fields(e.value)


def test_json_validation_names_fields():
    good = room().to_json()

    def with_(**kw):
        v = json.loads(json.dumps(good))
        for k, val in kw.items():
            node = v
            keys = k.split("__")
            for kk in keys[:-1]:
                node = node[int(kk)] if kk.isdigit() else node[kk]
            node[int(keys[-1]) if keys[-1].isdigit() else keys[-1]] = val
        return v

    assert "size.width" in _bad(with_(size__width=0))
    assert "size.height" in _bad(with_(size__height=-2.0))
    assert "size.depth" in _bad(with_(size__depth=float("inf")))
    assert "lights[0].strength[1]" in _bad(with_(lights__0__strength=[1.0, float("nan"), 2.0]))
    assert "lights[1].strength" in _bad(with_(lights__1__strength=-5))
    assert "lights[0].center" in _bad(with_(lights__0__center=[2.0, 0.0]))  # off the ceiling
    assert "lights[0].extent[0]" in _bad(with_(lights__0__extent=[0.0, 1.0]))
    assert "lights[0].face" in _bad(with_(lights__0__face="roof"))
    assert "ambient.floor" in _bad(with_(ambient__floor=[1, 2]))
    v = with_()
    del v["ambient"]["ceiling"]
    assert "ambient.ceiling" in _bad(v)
    assert "pose.cuboid_to_world" in _bad(with_(pose={"cuboid_to_world": np.diag([1, -1, -1, 1]).tolist()}))
    assert "format" in _bad(with_(format="something else"))
    assert _bad([1, 2]) == {""}
    # several problems at once
    assert {"size.width", "lights[1].strength"} <= _bad(with_(size__width=-1, lights__1__strength="x"))


def test_constructor_validates():
    with pytest.raises(CuboidmapsError) as e:
        room(size=(4.5, 0.0, 2.7))
    assert "size.depth" in fields(e.value)
    with pytest.raises(CuboidmapsError) as e:
        room(lights=(Light("floor", (0, 0), (1, 1), (1.0, float("nan"), 1.0)),))
    assert "lights[0].strength[1]" in fields(e.value)


def test_points_must_be_finite():
    m = room()
    for bad in ([0, 0, float("nan")], [float("inf"), 0, 1], [1, 2], "here"):
        with pytest.raises(CuboidmapsError) as e:
            m.clamp_point(bad)
        assert fields(e.value) == {"point"}


def test_clamp_point():
    m = room()
    inside = m.to_world([0.5, 0.2, -0.3])
    assert np.allclose(m.clamp_point(inside), inside)
    out = m.clamp_point(m.to_world([10.0, 0.2, -5.0]))
    assert np.allclose(m.to_local(out), [2.25 - 0.01, 0.2, -1.35 + 0.01])
    assert m.contains(out) and not m.contains(m.to_world([10.0, 0.2, -5.0]))


# ---------------------------------------------------------------- blending
def test_blend_weights_thesis_formula():
    w = blend_weights([1.0, 3.0])
    assert np.allclose(w, [0.75, 0.25])
    d = np.array([0.5, 2.0, 4.0])
    assert np.allclose(blend_weights(d), (1 / d) / (1 / d).sum())


def test_blend_weights_exact_at_zero():
    assert blend_weights([0.0, 2.0]).tolist() == [1.0, 0.0]
    assert blend_weights([3.0, 0.0, 0.0]).tolist() == [0.0, 0.5, 0.5]
    w = blend_weights([1e-300, 1.0])
    assert np.all(np.isfinite(w)) and w[0] == pytest.approx(1.0)
    # continuous into the limit
    assert blend_weights([1e-9, 1.0])[0] == pytest.approx(1.0, abs=1e-8)


@given(st.lists(st.floats(0, 1e6), min_size=1, max_size=8))
def test_blend_weights_property(ds):
    w = blend_weights(ds)
    assert np.all(np.isfinite(w)) and np.all(w >= 0)
    assert math.isclose(w.sum(), 1.0, rel_tol=1e-12)
    order = np.argsort(ds, kind="stable")
    assert np.all(np.diff(w[order]) <= 1e-12)  # nearer maps weigh more


def test_blend_maps():
    a = np.full((4, 8, 3), 1.0, np.float32)
    b = np.full((4, 8, 3), 5.0, np.float32)
    assert np.allclose(blend_envmaps([a, b], [1.0, 3.0]), 2.0)
    assert np.array_equal(blend_envmaps([a, b], [0.0, 3.0]), a)
    assert np.allclose(blend_at([0, 0, 0], [[1, 0, 0], [0, 3, 0]], [a, b]), 2.0)
    for bad in ([-1.0, 1.0], [float("nan"), 1.0], []):
        with pytest.raises(CuboidmapsError):
            blend_weights(bad)
    with pytest.raises(CuboidmapsError):
        blend_envmaps([a, b[:2]], [1, 1])
