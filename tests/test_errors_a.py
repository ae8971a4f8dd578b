"""Every refusal of the dataset converters (datasets/converters: common, structured3d, zind,
matterport3d) raised through `cuboidmaps convert ...`, the path a user takes: the one line on
stderr names the file and the field, no traceback, exit 1 (2 for usage), and nothing partial is
left (no temporary home folder; a home is either complete or absent).

The source trees are the converters' own test fixtures (tests/test_convert_*.py write tiny homes
in each dataset's documented layout); each case breaks one thing in a fresh copy."""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import test_convert_matterport3d as mpfx
import test_convert_structured3d as s3dfx
import test_convert_zind as zfx
from cuboidmaps import cli
from cuboidmaps.datasets.converters import common as cm
from cuboidmaps.datasets.converters import matterport3d as mp
from cuboidmaps.datasets.converters import structured3d as s3d
from cuboidmaps.datasets.converters import zind
from cuboidmaps.errors import CuboidmapsError, UsageError


def one_line(path, field, message) -> str:
    """The CLI's `PATH: FIELD: MESSAGE` with empty parts left out."""
    return ": ".join(str(p) for p in (path, field, message) if p not in (None, ""))


def convert(capsys, source, src, out, *extra) -> tuple[int, str]:
    """Run `cuboidmaps convert SOURCE SRC --out OUT EXTRA...`; (exit code, stderr). Checks that
    no traceback was printed and no temporary (partial) home was left."""
    rc = cli.main(["convert", source, str(src), "--out", str(out), "--no-progress", *map(str, extra)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert not list(Path(out).glob("homes/.*")), "a partial home was left"
    return rc, err


def assert_names(err: str, path, field, message) -> None:
    want = one_line(path, field, message)
    assert any(want in line for line in err.splitlines()), f"{want!r} not in:\n{err}"


def edit_json(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


# ---------------------------------------------------------------- common (dataset folder)
@pytest.mark.parametrize("name, text, code, field, message", [
    ("dataset.json", "{not json", 1, "line 1 column 2", "invalid JSON"),
    ("notes.txt", "mine", 2, "--out", "folder exists and is not empty"),
], ids=["unreadable-dataset-json", "non-empty-out"])
def test_out_folder_that_is_not_this_conversion_is_refused(name, text, code, field, message, tmp_path, capsys):
    scene = s3dfx.write_scene(tmp_path / "src")
    out = tmp_path / "ds"
    out.mkdir()
    (out / name).write_text(text)
    rc, err = convert(capsys, "structured3d", scene, out)
    assert rc == code
    assert_names(err, out / name if name == "dataset.json" else out, field, message)
    assert sorted(p.name for p in out.iterdir()) == [name]  # nothing written


def test_start_dataset_refuses_to_write_an_invalid_dataset_json(tmp_path):
    # converters always build a valid dataset.json (common.dataset_meta): this guard is reached
    # only through the public function with a broken meta
    out = tmp_path / "ds"
    with pytest.raises(CuboidmapsError, match="thresholds"):
        cm.start_dataset(out, {"format_version": 1, "name": "x", "source": "structured3d"})
    assert not out.exists()


@pytest.mark.parametrize("source", ["structured3d", "zind", "matterport3d"])
def test_src_with_no_home_is_a_usage_error(source, tmp_path, capsys):
    src = tmp_path / "empty"
    src.mkdir()
    rc, err = convert(capsys, source, src, tmp_path / "ds")
    assert rc == 2
    assert_names(err, src, "SRC", "no ")
    assert not (tmp_path / "ds").exists()


def test_matterport_src_not_found_is_a_usage_error(tmp_path, capsys):
    rc, err = convert(capsys, "matterport3d", tmp_path / "nope", tmp_path / "ds")
    assert rc == 2
    assert_names(err, tmp_path / "nope", "SRC", "folder not found")


@pytest.mark.parametrize("source, flag", [("structured3d", "--setting"), ("structured3d", "--light"),
                                          ("zind", "--layout")])
def test_unknown_option_value_is_a_usage_error(source, flag, tmp_path, capsys):
    src = tmp_path / "src"
    src.mkdir()
    rc, err = convert(capsys, source, src, tmp_path / "ds", flag, "bogus")
    assert rc == 2 and f"error: {flag}: expected one of" in err and "'bogus'" in err
    assert not (tmp_path / "ds").exists()


def test_zind_convert_refuses_a_non_positive_camera_height(tmp_path):
    # the CLI refuses it first (converters/cli.py options_for); the public function too
    with pytest.raises(UsageError, match="assume-camera-height"):
        zind.convert(tmp_path, tmp_path / "ds", assume_camera_height=0.0, progress=False)
    assert not (tmp_path / "ds").exists()


# ---------------------------------------------------------------- Structured3D
def _pano(scene: Path, room: str = "1") -> Path:
    return scene / s3d.RENDERING / room / "panorama"


def _ann(scene: Path) -> Path:
    return scene / s3d.ANNOTATION


def _garbage_rgb(scene):
    p = _pano(scene) / "full" / "rgb_rawlight.png"
    p.write_bytes(b"not a png")
    return p, "", "cannot be decoded as an image"


def _8bit_depth(scene):
    p = _pano(scene) / "full" / "depth.png"
    cv2.imwrite(str(p), np.zeros((s3dfx.H, s3dfx.W), np.uint8))
    return p, "", "expected a one-channel 16-bit depth image, got uint8"


def _no_camera_xyz(scene):
    p = _pano(scene) / "camera_xyz.txt"
    p.unlink()
    return p, "", "file not found"


def _words_camera_xyz(scene):
    p = _pano(scene) / "camera_xyz.txt"
    p.write_text("one two three\n")
    return p, "", "expected 3 numbers, got 'one two three'"


def _short_camera_xyz(scene):
    p = _pano(scene) / "camera_xyz.txt"
    p.write_text("1200 1000\n")
    return p, "", "expected 3 finite numbers, got 2"


def _no_panorama_folder(scene):
    p = scene / s3d.RENDERING / "2" / "panorama"
    p.parent.mkdir()
    return p, "", "folder not found"


def _depth_size(scene):
    p = _pano(scene) / "full" / "depth.png"
    cv2.imwrite(str(p), np.full((s3dfx.H // 2, s3dfx.W // 2), 1000, np.uint16))
    return p, "size", f"{s3dfx.W // 2}x{s3dfx.H // 2} differs from the colour image's {s3dfx.W}x{s3dfx.H}"


def _square_panorama(scene):
    full = _pano(scene) / "full"
    cv2.imwrite(str(full / "rgb_rawlight.png"), np.full((s3dfx.H, s3dfx.H, 3), 90, np.uint8))
    cv2.imwrite(str(full / "depth.png"), np.full((s3dfx.H, s3dfx.H), 1000, np.uint16))
    return full / "rgb_rawlight.png", "size", "an equirect panorama is twice as wide as high"


def _no_depth_reading(scene):
    p = _pano(scene) / "full" / "depth.png"
    cv2.imwrite(str(p), np.zeros((s3dfx.H, s3dfx.W), np.uint16))
    return p, "", "no pixel has a depth reading"


@pytest.mark.parametrize("breaks", [_garbage_rgb, _8bit_depth, _no_camera_xyz, _words_camera_xyz,
                                    _short_camera_xyz, _no_panorama_folder, _depth_size, _square_panorama,
                                    _no_depth_reading], ids=lambda f: f.__name__.strip("_"))
def test_structured3d_panorama_left_out_is_named_and_the_rest_converted(breaks, tmp_path, capsys):
    scene = s3dfx.write_scene(tmp_path / "src")
    path, field, message = breaks(scene)
    out = tmp_path / "ds"
    rc, err = convert(capsys, "structured3d", scene, out)
    assert rc == 1
    assert_names(err, path, field, message)
    assert "panorama of room" in err
    # the home is written, complete, without the broken panorama
    home = json.loads((out / "homes" / scene.name / "home.json").read_text())
    ids = [p["id"] for p in home["panoramas"]]
    assert "k0" in ids and f"k{path.relative_to(scene / s3d.RENDERING).parts[0]}" not in ids


def _missing_planes(ann):
    del ann["planes"]
    return "planes", "missing (needed for the floor plan)"


def _junctions_without_coordinates(ann):
    ann["junctions"] = [{"ID": j["ID"]} for j in ann["junctions"]]
    return "junctions/planes", "unexpected structure ('coordinate')"


def _planar_junctions(ann):
    for j in ann["junctions"]:
        j["coordinate"] = j["coordinate"][:2]
    return "junctions", "expected 3D coordinates"


def _door_plane_out_of_range(ann):
    door = next(s for s in ann["semantics"] if s["type"] == "door")
    door["planeID"].append(9999)
    return "planeLineMatrix[9999]", "plane index out of range"


def _line_of_three_junctions(ann):
    ann["lineJunctionMatrix"][0][-1] = 1  # line 0 (room 0's floor) gets a third junction
    return "lineJunctionMatrix[0]", "a line joins 2 junctions, got 3"


def _rooms_without_planes(ann):
    for s in ann["semantics"]:
        if s["type"] not in s3d.NOT_ROOMS:
            s["planeID"] = []
    return "semantics", "no room could be converted"


def _duplicate_room(ann):
    # a second semantic with room 0's ID: the converter would write two rooms r0, which
    # schema.parse_home refuses before anything is written (common.write_home)
    room = next(s for s in ann["semantics"] if s["ID"] == 0)
    ann["semantics"].append(dict(room))
    return "id", "duplicate room id 'r0'"


@pytest.mark.parametrize("breaks", [_missing_planes, _junctions_without_coordinates, _planar_junctions,
                                    _door_plane_out_of_range, _line_of_three_junctions, _rooms_without_planes,
                                    _duplicate_room], ids=lambda f: f.__name__.strip("_"))
def test_structured3d_broken_annotation_skips_the_scene(breaks, tmp_path, capsys):
    scene = s3dfx.write_scene(tmp_path / "src")
    result = {}
    edit_json(_ann(scene), lambda ann: result.setdefault("want", breaks(ann)))
    field, message = result["want"]
    out = tmp_path / "ds"
    rc, err = convert(capsys, "structured3d", scene, out)
    assert rc == 1
    # write_home#1 names the home.json it refused to write, under --out as given
    path = out / "homes" / scene.name / "home.json" if breaks is _duplicate_room else _ann(scene)
    assert f"{path}: " in err and field in err and message in err and f"home {scene.name} skipped" in err, err
    assert not (out / "homes" / scene.name).exists()


def test_structured3d_scene_without_renderings_is_skipped(tmp_path, capsys):
    scene = s3dfx.write_scene(tmp_path / "src")
    shutil.rmtree(scene / s3d.RENDERING)
    rc, err = convert(capsys, "structured3d", scene, tmp_path / "ds")
    assert rc == 1
    assert_names(err, scene / s3d.RENDERING, "", "folder not found (the panoramas)")
    assert not (tmp_path / "ds" / "homes" / scene.name).exists()


def test_structured3d_missing_setting_skips_every_panorama_and_the_scene(tmp_path, capsys):
    scene = s3dfx.write_scene(tmp_path / "src")
    rc, err = convert(capsys, "structured3d", scene, tmp_path / "ds", "--setting", "simple")
    assert rc == 1
    assert_names(err, _pano(scene, "0") / "simple", "", "folder not found (the 'simple' furniture setting)")
    assert_names(err, scene / s3d.RENDERING, "", "no panorama could be converted")
    assert not (tmp_path / "ds" / "homes" / scene.name).exists()


# ---------------------------------------------------------------- ZInD
def _zpano(data, room="complete_room_02"):
    k = room[-1]
    return data["merger"]["floor_01"][room][f"partial_room_0{k}"][f"pano_{k}"]


def _no_scale(data):
    del _zpano(data, "complete_room_01")["floor_plan_transformation"]["scale"]
    return "pano_1.floor_plan_transformation", "unexpected structure ('scale')"


def _zero_scale(data):
    _zpano(data, "complete_room_01")["floor_plan_transformation"]["scale"] = 0
    return "pano_1.floor_plan_transformation", "scale must be > 0 and values finite"


def _door_of_four_points(data):
    doors = _zpano(data, "complete_room_01")["layout_complete"]["doors"]
    doors.append(doors[0])
    return "pano_1.layout_complete.doors", "expected triples of [x, y] points, got shape (4, 2)"


def _no_image_path(data):
    del _zpano(data)["image_path"]
    return "pano_2.image_path", "missing"


def _outside(data):
    _zpano(data)["is_inside"] = False
    return "pano_2.is_inside", "the camera is outside its room's layout"


def _no_camera_height(data):
    del _zpano(data)["camera_height"]
    return "pano_2.camera_height", "missing or not a number"


def _camera_off_its_polygon(data):
    lay = _zpano(data)["layout_complete"]
    lay["vertices"] = [[x + 10.0, y] for x, y in lay["vertices"]]
    return "pano_2.floor_plan_transformation", "the camera is not inside its room's polygon"


@pytest.mark.parametrize("breaks", [_no_scale, _zero_scale, _door_of_four_points, _no_image_path, _outside,
                                    _no_camera_height, _camera_off_its_polygon],
                         ids=lambda f: f.__name__.strip("_"))
def test_zind_part_left_out_is_named_and_the_rest_converted(breaks, tmp_path, capsys):
    home = zfx.write_home(tmp_path / "src")
    result = {}
    edit_json(home / zind.ZIND_JSON, lambda d: result.setdefault("want", breaks(d)))
    field, message = result["want"]
    out = tmp_path / "ds"
    rc, err = convert(capsys, "zind", home, out)
    assert rc == 1
    assert any(str(home / zind.ZIND_JSON) in ln and field in ln and message in ln for ln in err.splitlines()), err
    assert (out / "homes" / home.name / "home.json").is_file()  # the rest is written, whole


def test_zind_panorama_of_the_wrong_shape_is_named(tmp_path, capsys):
    home = zfx.write_home(tmp_path / "src")
    image = home / "panos" / "floor_01_partial_room_02_pano_2.jpg"
    cv2.imwrite(str(image), np.full((zfx.H, zfx.H, 3), zfx.GREY, np.uint8))
    rc, err = convert(capsys, "zind", home, tmp_path / "ds")
    assert rc == 1
    assert_names(err, image, "size", f"an equirect panorama is twice as wide as high, got {zfx.H}x{zfx.H}")


def _not_json(path: Path):
    path.write_text("{not json")
    return ""


def _no_merger(path: Path):
    path.write_text(json.dumps({"redraw": {}}))
    return "merger: missing (the floors, rooms and panoramas)"


def _no_scales(path: Path):
    edit_json(path, lambda d: d["scale_meters_per_coordinate"].update(floor_01=None))
    return "merger: no floor could be converted"


@pytest.mark.parametrize("breaks", [_not_json, _no_merger, _no_scales], ids=lambda f: f.__name__.strip("_"))
def test_zind_home_that_cannot_be_converted_is_skipped(breaks, tmp_path, capsys):
    home = zfx.write_home(tmp_path / "src")
    message = breaks(home / zind.ZIND_JSON)
    rc, err = convert(capsys, "zind", home, tmp_path / "ds")
    assert rc == 1
    assert any(ln.startswith(f"skipped: {home / zind.ZIND_JSON}") and message in ln and "home 000 skipped" in ln
               for ln in err.splitlines()), err
    assert not (tmp_path / "ds" / "homes" / home.name).exists()


# ---------------------------------------------------------------- Matterport3D
WIDTH = 16  # equirect width: the smallest that still assembles every view


def _house_file(h: Path) -> Path:
    return h / "house_segmentations" / f"{mpfx.HOUSE}.house"


def _conf(h: Path) -> Path:
    return h / "undistorted_camera_parameters" / f"{mpfx.HOUSE}.conf"


def _append(path: Path, line: str) -> int:
    """Append a line; returns its line number."""
    lines = path.read_text().splitlines() + [line]
    path.write_text("\n".join(lines) + "\n")
    return len(lines)


def _no_house_file(h):
    _house_file(h).unlink()
    return _house_file(h), "", "file not found (the house segmentation"


def _bad_region_line(h):
    n = _append(_house_file(h), "R x 0")
    return _house_file(h), f"line {n}", "unexpected R line: 'R x 0'"


def _no_conf(h):
    _conf(h).unlink()
    return _conf(h), "", "file not found (the undistorted cameras' intrinsics and poses)"


def _scan_before_intrinsics(h):
    lines = [ln for ln in _conf(h).read_text().splitlines() if not ln.startswith("intrinsics_matrix")]
    _conf(h).write_text("\n".join(lines) + "\n")
    first = next(i for i, ln in enumerate(lines, start=1) if ln.startswith("scan"))
    return _conf(h), f"line {first}", "scan before any intrinsics_matrix"


def _words_in_conf(h):
    n = _append(_conf(h), "intrinsics_matrix a b c")
    return _conf(h), f"line {n}", "unexpected line: 'intrinsics_matrix a b c'"


def _no_surfaces(h):
    lines = [ln for ln in _house_file(h).read_text().splitlines() if not ln.startswith(("S ", "V "))]
    _house_file(h).write_text("\n".join(lines) + "\n")
    return _house_file(h), "R", "no region could be converted into a room"


def _no_colour_images(h):
    shutil.rmtree(h / "undistorted_color_images")
    return h, "", "no panorama could be converted"


@pytest.mark.parametrize("breaks", [_no_house_file, _bad_region_line, _no_conf, _scan_before_intrinsics,
                                    _words_in_conf, _no_surfaces, _no_colour_images],
                         ids=lambda f: f.__name__.strip("_"))
def test_matterport_house_that_cannot_be_converted_is_skipped(breaks, tmp_path, capsys):
    h = mpfx.write_house(tmp_path / "src")
    path, field, message = breaks(h)
    rc, err = convert(capsys, "matterport3d", h, tmp_path / "ds", "--width", WIDTH)
    assert rc == 1
    assert_names(err, path, field, message)
    assert f"home {mpfx.HOUSE} skipped" in err
    assert not (tmp_path / "ds" / "homes" / mpfx.HOUSE).exists()


def _pano_without_scans(h):
    _append(_house_file(h), "P pano9 2 0 0  1.0 1.0 1.2  0 0 0 0 0")
    return h / "undistorted_camera_parameters", "pano9", "no scan line for this panorama"


def _depth_of_other_size(h):
    p = h / "undistorted_depth_images" / "pano1_d0_0.png"
    cv2.imwrite(str(p), np.full((mpfx.SIDE // 2, mpfx.SIDE // 2), 4000, np.uint16))
    return p, "size", f"{mpfx.SIDE // 2}x{mpfx.SIDE // 2} differs from its colour image's {mpfx.SIDE}x{mpfx.SIDE}"


def _scaled_camera(h):
    lines = _conf(h).read_text().splitlines()
    i = next(i for i, ln in enumerate(lines) if ln.startswith("scan pano1_d0_0.png"))
    t = lines[i].split()
    m = np.array([float(v) for v in t[3:19]]).reshape(4, 4)
    m[:3, :3] *= 2.0
    lines[i] = " ".join(t[:3] + [f"{v:.9g}" for v in m.ravel()])
    _conf(h).write_text("\n".join(lines) + "\n")
    return h / "undistorted_camera_parameters", "pano1_d0_0.png", "camera-to-world is not rigid"


@pytest.mark.parametrize("breaks", [_pano_without_scans, _depth_of_other_size, _scaled_camera],
                         ids=lambda f: f.__name__.strip("_"))
def test_matterport_panorama_left_out_is_named_and_the_rest_converted(breaks, tmp_path, capsys):
    h = mpfx.write_house(tmp_path / "src")
    path, field, message = breaks(h)
    out = tmp_path / "ds"
    rc, err = convert(capsys, "matterport3d", h, out, "--width", WIDTH)
    assert rc == 1
    assert_names(err, path, field, message)
    home = json.loads((out / "homes" / mpfx.HOUSE / "home.json").read_text())
    assert "pano0" in [p["id"] for p in home["panoramas"]]


def _jxr(h, name="pano0_j0_0.jxr") -> Path:
    return h / "matterport_hdr_images" / name


def _no_jxr(h):
    return _jxr(h), "", "file not found (the raw HDR image)"


def _garbage_jxr(h):
    _jxr(h).parent.mkdir(exist_ok=True)
    _jxr(h).write_bytes(b"not jpeg xr")
    return _jxr(h), "", "cannot be decoded as JPEG XR"


def _grey_jxr(h):
    import imagecodecs

    _jxr(h).parent.mkdir(exist_ok=True)
    _jxr(h).write_bytes(imagecodecs.jpegxr_encode(np.full((mpfx.SIDE, mpfx.SIDE), 0.5, np.float32)))
    return _jxr(h), "", f"expected finite RGB values, got shape ({mpfx.SIDE}, {mpfx.SIDE})"


def _intrinsics_of_other_size(h):
    p = h / "matterport_camera_intrinsics" / "pano0_intrinsics_0.txt"
    p.write_text("10 12 " + " ".join(p.read_text().split()[2:]) + "\n")
    return p, "width height", f"10x12 differs from the HDR image's {mpfx.SIDE}x{mpfx.SIDE}"


def _scaled_hdr_pose(h):
    p = h / "matterport_camera_poses" / "pano0_pose_0_0.txt"
    m = np.array(p.read_text().split(), float).reshape(4, 4)
    m[:3, :3] *= 2.0
    p.write_text("\n".join(" ".join(f"{v:.9g}" for v in row) for row in m) + "\n")
    return p, "", "camera-to-global is not rigid"


def _no_intrinsics(h):
    p = h / "matterport_camera_intrinsics" / "pano0_intrinsics_0.txt"
    p.unlink()
    return p, "", "file not found"


@pytest.mark.parametrize("breaks, raw", [(_no_jxr, False), (_garbage_jxr, False), (_grey_jxr, False),
                                         (_intrinsics_of_other_size, True), (_scaled_hdr_pose, True),
                                         (_no_intrinsics, True)],
                         ids=lambda v: v.__name__.strip("_") if callable(v) else ("with-raw-files" if v else "plain"))
def test_matterport_hdr_panorama_left_out_is_named(breaks, raw, tmp_path, capsys):
    h = mpfx.write_house(tmp_path / "src", hdr=raw)
    path, field, message = breaks(h)
    rc, err = convert(capsys, "matterport3d", h, tmp_path / "ds", "--width", WIDTH, "--hdr")
    assert rc == 1
    assert_names(err, path, field, message)
    assert "(panorama pano0 skipped)" in err


def test_matterport_hdr_without_imagecodecs_is_named(tmp_path, capsys, monkeypatch):
    h = mpfx.write_house(tmp_path / "src")
    monkeypatch.setitem(sys.modules, "imagecodecs", None)  # import imagecodecs -> ImportError
    rc, err = convert(capsys, "matterport3d", h, tmp_path / "ds", "--width", WIDTH, "--hdr")
    assert rc == 1
    # refused once for the run, before any work (not once per panorama), and nothing written
    assert [ln for ln in err.splitlines() if ln.strip()] == \
        ["cuboidmaps convert: error: --hdr: needs the imagecodecs package (JPEG XR decoding)"]
    assert not (tmp_path / "ds").exists()


def test_zind_non_numeric_camera_height_of_a_primary_panorama_is_named(tmp_path, capsys):
    home = zfx.write_home(tmp_path / "src")
    edit_json(home / zind.ZIND_JSON, lambda d: _zpano(d, "complete_room_01").update(camera_height="tall"))
    rc, err = convert(capsys, "zind", home, tmp_path / "ds")
    assert rc == 1 and "pano_1.camera_height" in err
