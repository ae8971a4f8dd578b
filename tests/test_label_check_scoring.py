"""The strict light scorer of `label --check` (label_check.match_one_to_one, score_emitters) on
cases of known answer."""
import math

import numpy as np
import pytest

from cuboidmaps.labeling import label_check as lc


def rect(u0, v0, u1, v1) -> np.ndarray:
    return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], dtype=np.float64)


def test_one_to_one_prefers_the_best_assignment():
    trues = [rect(0, 0, 1, 1), rect(1.2, 0, 2.2, 1)]
    dets = [rect(0.1, 0, 1.1, 1), rect(1.2, 0, 2.1, 1)]
    assert lc.match_one_to_one(dets, trues) == [(0, 0), (1, 1)]
    # one box over both lights matches one of them; the other is missed
    assert lc.match_one_to_one([rect(0, 0, 2.2, 1)], trues) in ([(0, 0)], [(0, 1)])
    # two boxes on one light: one matches, the other is a false positive
    assert len(lc.match_one_to_one([rect(0, 0, 1, 1), rect(0.05, 0, 1, 1)], trues[:1])) == 1
    assert lc.match_one_to_one([], trues) == [] and lc.match_one_to_one(dets, []) == []


def test_admissible_pairs():
    small = rect(1.0, 1.0, 1.05, 1.05)            # a 5 cm downlight
    coarse = rect(0.97, 0.98, 1.12, 1.1)          # its box from a few pixels: IoU ~0.14
    assert lc._rect_iou(coarse, small) < 0.25 and lc._admissible(coarse, small)
    far = rect(1.2, 1.2, 1.3, 1.3)
    assert not lc._admissible(far, small)
    assert lc._admissible(rect(0, 0, 1, 1), rect(0.2, 0, 1, 1))   # IoU 0.8


def test_score_emitters_known_answer():
    faces = [
        # 2 true lights owed, both found; one extra detection where the sun falls (a false
        # positive in the headline, also counted as a sun patch)
        {"dets": [rect(0, 0, 1, 1), rect(2, 0, 3, 1), rect(5, 5, 6, 6)], "sunlit": [False, False, True],
         "trues": [rect(0, 0, 1, 1), rect(2, 0, 3, 1)], "owed": [True, True]},
        # one owed light missed; one matchable (not owed) light detected: right, not in the recall
        {"dets": [rect(0, 0, 0.5, 0.5)], "sunlit": [False],
         "trues": [rect(0, 0, 0.5, 0.5), rect(3, 3, 4, 4)], "owed": [False, True]},
    ]
    s = lc.score_emitters(faces)
    assert s["light_precision"] == pytest.approx(3 / 4)
    assert s["light_recall"] == pytest.approx(2 / 3)
    assert (s["lights_matched"], s["lights_false_positive"], s["lights_false_positive_sun_patches"]) == (3, 1, 1)
    assert (s["lights_visible"], s["lights_found"]) == (3, 2)
    assert s["lights_false_positives"] == [{"where": None, "detection": 2, "sun_patch": True}]
    assert lc.score_emitters([])["light_precision"] is None


def test_sun_on_a_window_reveal_is_a_sun_patch():
    truth = {"sky": {"sun": {"direction": [0.0, 0.6, 0.8]}},
             "windows": [{"space": "r0", "corners": [[0, 5, 1], [1, 5, 1], [1, 5, 2], [0, 5, 2]]}]}
    assert lc._sunlit(np.array([0.5, 5.0, 0.85]), truth, "r0")      # on the sill, in the wall's plane
    assert not lc._sunlit(np.array([3.0, 5.0, 0.85]), truth, "r0")  # elsewhere on that wall
    assert not lc._sunlit(np.array([0.5, 5.0, 0.85]), {"sky": {}, "windows": truth["windows"]}, "r0")


def test_face_coordinates_keep_metres_on_a_turned_home():
    """A 0.5 m x 0.3 m box on a wall of a cuboid turned by 40 degrees reads 0.5 x 0.3 in the
    face's own (u, v) metres (dropping a world axis read 0.38 wide)."""
    from cuboidmaps.geometry import RoomCuboid
    from cuboidmaps.labeling import label_check as lc

    cub = RoomCuboid("r", (1.0, 2.0), math.radians(40.0), 4.0, 3.0, 0.0, 2.5, "depth")
    rl = {"cuboid": cub.to_json()}
    for face in ("wall_xmin", "wall_ymax", "ceiling"):
        origin, u, v, _, _ = cub.face_frame(face)
        corners = np.array([origin + u * a + v * b for a, b in ((1.0, 0.5), (1.5, 0.5), (1.5, 0.8), (1.0, 0.8))])
        uv = lc._plane_coords(corners, rl, face)
        assert np.allclose(uv, [[1.0, 0.5], [1.5, 0.5], [1.5, 0.8], [1.0, 0.8]], atol=1e-9), face


def test_truth_classes_door_leaf_in_the_room_is_an_occluder():
    from cuboidmaps.labeling import label_check as lc

    legend = [{"id": 1, "kind": "door_leaf", "space": "r0"}, {"id": 2, "kind": "door_leaf", "space": "r1"},
              {"id": 3, "kind": "furniture", "space": "r0"}]
    classes = lc._truth_classes(legend, "r0")
    assert classes[1] == "occluder" and classes[2] == "opening" and classes[3] == "occluder"
