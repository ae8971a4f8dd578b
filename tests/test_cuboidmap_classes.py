"""Classes -> cuboid map in the labelling layer (labeling.classes_to_cuboid, issue 15 item 5):
Table 3.1 comes from labeling.bins (one copy), bins.json is parsed by labeling.bins.parse_bins
(one parser: a file it rejects is rejected here too), and the cuboid is built by the kernel's
from_labels."""
import pytest

from cuboidmaps import conventions as cv
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.labeling import bins as lbins
from cuboidmaps.labeling.classes_to_cuboid import THESIS_BINS, Bins, cuboid_from_classes

CLASSES = {"size": "medium",
           "ambient": {"floor": "dark", "ceiling": "intermed", "front": 1, "back": "bright", "left": 1, "right": 0},
           "light_presence": {"ceiling": True, "back": "yes", "front": False},
           "light_size": {"ceiling": "medium", "back": "large"},
           "light_strength": {"ceiling": "bright", "back": 1}}


def test_table_3_1_from_the_labelling_bins():
    assert THESIS_BINS.dimension == ((2.5, 2.5, 2.0), (4.5, 4.5, 3.0), (9.0, 9.0, 5.0))
    assert THESIS_BINS.ambient == (250.0, 1250.0, 3500.0) and THESIS_BINS.strength == (14000.0, 22000.0, 42500.0)
    assert THESIS_BINS.wall_light_size == (0.05, 0.5, 0.925)  # bins.json holds percent
    assert THESIS_BINS.ceiling_light_size == (0.025, 0.175, 0.5)
    assert Bins.from_json(lbins.THESIS_BINS.to_json()) == THESIS_BINS


def test_a_file_the_labelling_parser_rejects_is_rejected():
    v = lbins.THESIS_BINS.to_json()
    v["format_version"] = 7
    v["parameters"]["ambient"]["values"] = [250.0, "x", 3500.0]
    v["parameters"]["wall_light_size"] = "big"
    _, probs = lbins.parse_bins(v, "bins.json")
    with pytest.raises(CuboidmapsError) as e:
        Bins.from_json(v, "bins.json")
    assert len(e.value.problems) == len(probs) >= 3
    assert {"format_version", "parameters.wall_light_size"} <= {p.field for p in e.value.problems}


def test_searched_bins_and_missing_parameters():
    v = lbins.THESIS_BINS.to_json()
    v["parameters"]["wall_light_size"]["values"] = [10.0, 40.0, 80.0]
    del v["parameters"]["ceiling_light_size"]  # no lit ceiling in training: Table 3.1 kept
    b = Bins.from_json(v)
    assert b.wall_light_size == (0.1, 0.4, 0.8) and b.ceiling_light_size == THESIS_BINS.ceiling_light_size


def test_cuboid_from_classes_uses_the_bins():
    m = cuboid_from_classes(CLASSES, view_dir=(1, 0), anchor=(2.0, 3.0, 0.0))
    assert m.size == (4.5, 4.5, 3.0)
    names = m.viewer_faces()
    assert m.ambient[names["back"]] == (3500.0,) * 3 and m.ambient["ceiling"] == (1250.0,) * 3
    ceil = next(lt for lt in m.lights if lt.face == "ceiling")
    assert ceil.extent[0] * ceil.extent[1] == pytest.approx(0.175 * 4.5 * 4.5)
    assert ceil.strength == (42500.0,) * 3
    back = next(lt for lt in m.lights if lt.face == names["back"])
    assert back.extent[0] * back.extent[1] == pytest.approx(0.925 * 4.5 * 3.0) and back.strength == (22000.0,) * 3
    assert len(m.lights) == 2 and set(m.ambient) == set(cv.FACE_NAMES)


def test_bad_classes_name_their_fields():
    bad = {"size": "huge", "ambient": {"floor": 7}, "light_presence": {"floor": True, "back": True},
           "light_size": {}, "light_strength": {"back": "dim"}}
    with pytest.raises(CuboidmapsError) as e:
        cuboid_from_classes(bad, view_dir=(1, 0), anchor=(0, 0, 0))
    assert {"size", "ambient.floor", "light_presence.floor", "light_size.back", "light_strength.back"} <= {
        p.field for p in e.value.problems}


def test_viewer_faces_one_implementation_agrees_at_diagonals():
    """labeling.cuboids.viewer_faces is the kernel's viewer_face_map: the labels and the cuboid
    maps built from them name the walls alike, also looking exactly along a diagonal."""
    import math

    from cuboidmaps.cuboidmap import viewer_face_map
    from cuboidmaps.labeling import cuboids as cb

    for yaw in (0.0, 0.3, -math.pi / 4):
        c = cb.RoomCuboid("r", (0, 0), yaw, 4, 3, 0, 2.5, "depth")
        for k in range(16):
            a = yaw + k * math.pi / 8
            v = (math.cos(a), math.sin(a))
            assert cb.viewer_faces(c, v) == viewer_face_map(yaw, v)
