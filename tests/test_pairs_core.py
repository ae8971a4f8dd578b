"""Pairing through passageways on the analytic tiny home (exact depth)."""
import numpy as np
import pytest

from cuboidmaps import hdrio, schema
from cuboidmaps.labeling.pairs import PanoView, find_pairs, opening_view, panorama_visible
from cuboidmaps.testing import make_tiny_dataset


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    root = make_tiny_dataset(tmp_path_factory.mktemp("p") / "ds", height=128, width=256)
    home = schema.load_home(root / "homes/h0000")
    pv = [PanoView(r.id, r.room, hdrio.read_depth(root / f"homes/h0000/panos/{r.id}/depth.exr"),
                   schema.load_pose(root / f"homes/h0000/panos/{r.id}")) for r in home.panoramas]
    return home, pv


def test_both_directions_paired(views):
    home, pv = views
    pairs, probs = find_pairs(home, pv)
    assert probs == []
    assert {(p.source, p.dest_room, p.passageway) for p in pairs} == {("k0", "r1", "d0"), ("k1", "r0", "d0")}
    for p in pairs:
        assert set(p.tests) == {"panorama", "opening"} and p.open_fraction == 1.0


def test_blocked_view_is_not_paired(views):
    home, pv = views
    k0 = pv[0]
    d = k0.depth.copy()
    # close the door: every ray through it now stops at the wall plane x = 4
    pairs_open, _ = find_pairs(home, pv)
    frac, bbox, _ = opening_view(k0, home.floors[0].passageways[0])
    x0, y0, x1, y1 = (int(v) for v in bbox)
    d[y0:y1 + 2, x0:x1 + 2] = np.minimum(d[y0:y1 + 2, x0:x1 + 2], 2.0)
    closed = PanoView(k0.id, k0.room, d, k0.pose)
    pairs, _ = find_pairs(home, [closed, pv[1]])
    assert ("k0", "r1") not in {(p.source, p.dest_room) for p in pairs}


def test_panorama_test_is_about_the_floor_point(views):
    _, pv = views
    k0, k1 = pv
    assert panorama_visible(k0, np.array([k1.pose[0, 3], k1.pose[1, 3], 0.0]))
    # a point behind the wall next to the door is not visible
    assert not panorama_visible(k0, np.array([5.5, 2.8, 0.0]))


def test_room_without_panoramas_reported(views):
    home, pv = views
    pairs, probs = find_pairs(home, pv[:1])
    assert pairs == [] and any("'r1' has no panoramas" in p.message for p in probs)


def test_model_input_crop_and_anchor(views, tmp_path):
    from cuboidmaps.labeling.model_inputs import inverse_tone_map, make_model_input, tone_map

    home, pv = views
    k0 = pv[0]
    rgb = np.full(k0.depth.shape + (3,), 700.0, np.float32)
    pairs, _ = find_pairs(home, pv)
    p = next(q for q in pairs if q.source == "k0")
    door = home.floors[0].passageways[0]
    m = make_model_input(rgb, k0.depth, k0.pose, door, p.centre_dir, size=32, white=1500.0)
    assert m.hdr.shape == (32, 32, 3) and m.ldr.dtype == np.uint8
    assert np.allclose(m.hdr, 700.0)
    assert m.anchor_source == "depth"
    assert np.linalg.norm(np.asarray(m.anchor) - [4.0, 1.45, 0.0]) < 0.1
    # looking at the door: yaw ~ 0 (the door is straight ahead of k0 at x = 4), pitch < 0
    assert abs(m.yaw) < 0.05 and m.pitch < 0
    x = np.linspace(0, 1500, 50, dtype=np.float32)[:, None].repeat(3, 1)
    back = inverse_tone_map(tone_map(x, 1500.0), 1500.0)
    assert np.all(np.abs(back - x) <= 1500.0 * 0.01)
    assert tone_map(np.array([[np.nan, np.inf, -1.0]], np.float32), 10.0).tolist() == [[0, 255, 0]]
