"""Errors of docs/errors.md not raised elsewhere (group C2: synth, labeling, userstudy): each
raised through the most user-facing path that reaches it, with the field it names."""
import json
import math
import shutil

import numpy as np
import pandas as pd
import pytest

from cuboidmaps import hdrio, schema
from cuboidmaps.cli import main
from cuboidmaps.errors import CuboidmapsError, UsageError
from cuboidmaps.testing import make_tiny_dataset
from cuboidmaps.userstudy.testing import make_results


def _cli_fails(capsys, argv, code, *needles):
    """Run the CLI; exit `code`, each needle on stderr, no traceback, one line per problem."""
    capsys.readouterr()
    assert main(argv) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, err
    assert all(line.startswith("cuboidmaps ") for line in err.strip().splitlines()), err
    return err


# ---------------------------------------------------------------- synth: options
def test_synth_config_and_verify_refused():
    from cuboidmaps.datasets.synthetic import generate as gen

    with pytest.raises(UsageError, match="--preset"):
        gen.resolve_config("enormous")


def test_generate_refuses_an_unknown_verify_mode_before_writing(tmp_path):
    from cuboidmaps.datasets.synthetic import generate as gen

    with pytest.raises(UsageError, match="--verify"):
        gen.generate(tmp_path / "out", gen.resolve_config("tiny"), verify="md5", progress=False)
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- synth: Blender's multi-part EXR
def test_render_parts_refuses_a_file_without_the_passes(tmp_path):
    from cuboidmaps.datasets.synthetic import render_job

    p = hdrio.write_rgb(tmp_path / "r.exr", np.ones((4, 8, 3), np.float32))
    with pytest.raises(hdrio.ExrError, match="parts"):
        render_job._parts(p)


def test_render_parts_refuses_a_non_finite_render(tmp_path):
    from cuboidmaps.datasets.synthetic import render_job

    rgb = np.ones((4, 8, 3), np.float32)
    rgb[1, 2, 0] = np.nan
    parts = {"ViewLayer.Combined": {"RGB": rgb}, "ViewLayer.Depth": {"Z": np.ones((4, 8), np.float32)},
             "ViewLayer.Object Index": {"X": np.zeros((4, 8), np.float32)}}
    p = hdrio.write_exr(tmp_path / "r.exr", {}, parts=parts)
    with pytest.raises(hdrio.ExrError, match="Combined"):
        render_job._parts(p)


# ---------------------------------------------------------------- synth: truth renders
def _synth_like(tmp_path, version_delta=0):
    """A tiny analytic dataset whose dataset.json says the cuboidmaps synth generator made it."""
    from cuboidmaps.datasets.synthetic import generate as gen

    root = make_tiny_dataset(tmp_path / "ds")
    meta = gen.dataset_meta(gen.resolve_config("tiny")).to_json()
    meta["generator"]["version"] += version_delta
    schema.write_json(root / schema.DATASET_JSON, meta)
    return root


ITEM = {"id": "a", "home": "home0000", "point": [0.0, 0.0, 1.0]}


def test_truth_refuses_another_generator_version(tmp_path):
    from cuboidmaps.datasets.synthetic import truth_renders as tr

    root = _synth_like(tmp_path, version_delta=-1)
    with pytest.raises(CuboidmapsError, match="generator.version"):
        tr.true_envmaps(root, [ITEM], tmp_path / "o", progress=False)


@pytest.mark.parametrize("items, kw, field", [
    ([{"id": "a"}], {}, r"items\[0\]"),
    ([ITEM, dict(ITEM)], {}, r"items\[1\]\.id"),
    ([ITEM], {"width": 7}, "width"),
    ([ITEM], {"samples": 0}, "samples"),
])
def test_true_envmaps_refuses_bad_items_and_options(tmp_path, items, kw, field):
    from cuboidmaps.datasets.synthetic import truth_renders as tr

    root = _synth_like(tmp_path)
    with pytest.raises(CuboidmapsError, match=field):
        tr.true_envmaps(root, items, tmp_path / "o", progress=False, **kw)
    assert not (tmp_path / "o").exists()


def test_true_insertions_needs_the_home_of_each_job(tmp_path):
    from cuboidmaps.datasets.synthetic import truth_renders as tr

    root = _synth_like(tmp_path)
    job = {"id": "q0", "envmap": None, "object": "diffuse-sphere", "point": [0.0, 0.0, 0.3], "radius": 0.3,
           "floor_z": 0.0, "camera": {"position": [0.0, -3.0, 1.0], "yaw": math.pi / 2, "pitch": -0.2, "fov": 0.6},
           "background": None, "width": 32, "height": 24, "samples": 4}
    with pytest.raises(CuboidmapsError, match=r"jobs\[0\]\.home"):
        tr.true_insertions(root, [job], tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- labeling: bins, classes, lights
def test_bins_refuse_bad_candidates_k_and_shape():
    from cuboidmaps.labeling import bins

    x = [1.0, 2.0, 3.0]
    with pytest.raises(CuboidmapsError, match="values.candidates"):
        bins.search_k_bruteforce(x, 1, candidates=[1.0, math.inf])
    with pytest.raises(CuboidmapsError, match="k"):
        bins.search_k_bruteforce(x, 3, candidates=[1.0, 2.0])
    with pytest.raises(CuboidmapsError, match="cuboid_dimension"):
        bins.search_parameter("cuboid_dimension", np.ones((4, 2)))


def test_cuboid_from_classes_needs_an_object():
    from cuboidmaps.labeling.classes_to_cuboid import cuboid_from_classes

    with pytest.raises(CuboidmapsError, match="classes"):
        cuboid_from_classes(["small"], view_dir=[1.0, 0.0, 0.0], centre=[0.0, 0.0, 1.5])


@pytest.mark.parametrize("kw, field", [
    ({"scalar": "median"}, "scalar"),
    ({"image": np.ones((4, 8, 3), np.uint8)}, "rgb"),
    ({"region": np.ones((4, 8), np.uint8)}, "region"),
    ({"method": "slow"}, "method"),
    ({"growth": "outward"}, "growth"),
])
def test_detect_lights_refuses_bad_arguments(kw, field):
    from cuboidmaps.labeling import lights

    kw = {"image": np.ones((4, 8, 3), np.float32), **kw}
    with pytest.raises(CuboidmapsError, match=field):
        lights.detect_lights(kw.pop("image"), **kw)


# ---------------------------------------------------------------- labeling: splits
@pytest.mark.parametrize("ids, kw, field", [
    (["h0", "h1"], {"test_fraction": 1.0}, "test_fraction"),
    (["h0", "h0"], {}, "homes"),
])
def test_make_split_refuses(ids, kw, field):
    from cuboidmaps.labeling import splits

    with pytest.raises(CuboidmapsError, match=field):
        splits.make_split(ids, **kw)


def test_a_broken_split_json_is_refused(tmp_path):
    from cuboidmaps.labeling import splits

    (tmp_path / splits.SPLIT_JSON).write_text("{not json")
    with pytest.raises(CuboidmapsError, match="split.json"):
        splits.load_or_make_split(tmp_path, ["h0", "h1"])
    assert (tmp_path / splits.SPLIT_JSON).read_text() == "{not json"


# ---------------------------------------------------------------- labeling: geometry of a home
@pytest.fixture(scope="module")
def tiny_home(tmp_path_factory):
    root = make_tiny_dataset(tmp_path_factory.mktemp("c2home") / "ds")
    hdir = root / schema.HOMES_DIR / "h0000"
    return root, schema.load_home(hdir)


def test_floor_fusion_and_alignment_need_depth(tiny_home):
    from cuboidmaps.labeling import floorplan as fp

    _, home = tiny_home
    floor = home.floors[0]
    with pytest.raises(CuboidmapsError, match="panoramas"):
        fp.fuse_floor([], floor)
    rec = fp.FloorReconstruction(points=np.zeros((0, 3)), wall_points=np.zeros((3, 2)),
                                 floor_points=np.zeros((0, 2)), voxel_m=0.03)
    with pytest.raises(CuboidmapsError, match=r"floors\[.*\]"):
        fp.align_floorplan(rec, floor)


def test_segmentation_needs_a_2d_depth(tiny_home):
    from cuboidmaps.labeling import segmentation as sg

    _, home = tiny_home
    room = home.floors[0].rooms[0].id
    with pytest.raises(CuboidmapsError, match="depth"):
        sg.segment_panorama(home, room, np.ones((4, 8, 1)), np.eye(4))
