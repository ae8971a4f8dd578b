"""Known answers for the converters' shared parts (datasets/converters/common.py)."""
from __future__ import annotations

import numpy as np
import pytest

from cuboidmaps import conventions as cv, geometry, schema
from cuboidmaps.datasets.converters import common as cm


def test_srgb_decoding_known_values():
    lin = cm.srgb_to_linear(np.array([0, 10, 128, 255], np.uint8))
    # IEC 61966-2-1: 10/255 is on the linear toe (/ 12.92); 128/255 -> 0.2158605
    assert lin.tolist() == pytest.approx([0.0, 10 / 255 / 12.92, 0.2158605, 1.0], abs=1e-6)


def test_prism_depth_of_a_box_is_the_ray_box_distance():
    pose = cv.pose_from_position_yaw((1.1, 0.7, 1.3), 0.4)
    poly = [(0, 0), (4, 0), (4, 3), (0, 3)]
    depth = cm.prism_depth(pose, 16, 32, poly, 0.0, 2.6)
    o, d = geometry.equirect_rays(16, 32, pose, dtype=np.float64)
    _, t, _, _ = geometry.ray_box(o, d, (0, 0, 0), (4, 3, 2.6))
    assert depth == pytest.approx(t.astype(np.float32), rel=1e-5)


def test_prism_depth_of_an_l_shaped_room_stops_at_the_inner_corner():
    # L-shape: the camera at (1, 1) looking along +x meets x = 4, along +y meets y = 4; a ray at
    # ~42 deg azimuth passes just below the inner corner (2, 2) and stops on its wall y = 2
    poly = [(0, 0), (4, 0), (4, 2), (2, 2), (2, 4), (0, 4)]
    pose = cv.pose_from_position_yaw((1.0, 1.0, 1.0), 0.0)
    h, w = 32, 64
    depth = cm.prism_depth(pose, h, w, poly, 0.0, 2.5)
    d = cv.equirect_directions(h, w, dtype=np.float64)
    row = h // 2 - 1  # just above the horizon
    for col in (w // 2, w // 4):  # +x and +y
        far = 3.0 / max(abs(d[row, col, 0]), abs(d[row, col, 1]))
        assert depth[row, col] == pytest.approx(far, rel=1e-5)
    col = int(w * 0.375)
    dx, dy = d[row, col, 0], d[row, col, 1]
    assert 2.0 < 1.0 + dx / dy < 4.0  # where it crosses y = 2 is on the inner wall
    assert depth[row, col] == pytest.approx(1.0 / dy, rel=1e-5)  # not 3 / dy (y = 4)


def test_place_passageway_puts_a_door_on_the_centre_line():
    a = schema.Room("a", "room", ((0, 0), (4, 0), (4, 3), (0, 3), (0, 0)), 0.0, 2.6)
    b = schema.Room("b", "room", ((4.2, 0), (7, 0), (7, 3), (4.2, 3), (4.2, 0)), 0.0, 2.6)
    (seg, thick, pair), why = cm.place_passageway([(4.2, 1.0), (4.2, 1.9)], [a, b])
    assert why is None and set(pair) == {"a", "b"} and thick == pytest.approx(0.2)
    assert [p[0] for p in seg] == pytest.approx([4.1, 4.1])
    for r in (a, b):
        assert schema.wall_edge(seg, r, thick) is not None
    placed, why = cm.place_passageway([(7.0, 1.0), (7.0, 1.9)], [a, b])
    assert placed is None and "a passageway joins two rooms" in why
