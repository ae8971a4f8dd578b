"""ZInD converter on a tiny home the test writes in ZInD's documented layout (data_organization.md):
zind_data.json (merger -> floor -> complete room -> partial room -> pano with layout_complete,
floor_plan_transformation, camera_height 1, ceiling_height; scale_meters_per_coordinate, null for
one floor) and panos/*.jpg. Panoramas are painted with ZInD's own projection
(transformations.py: theta = atan2(-x, y), x_pix = (theta + pi) / (2 pi) (W - 1)), so the
orientation the converter gives is checked against an independent statement of it."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cuboidmaps import cli, conventions as cv, hdrio, schema
from cuboidmaps.datasets.converters import zind
from cuboidmaps.errors import UsageError
from cuboidmaps.validate import validate_dataset

H, W = 32, 64
M_PER_UNIT = 2.0   # scale_meters_per_coordinate of floor_01
LOCAL_SCALE = 0.75  # floor_plan_transformation scale: camera height 1 local = 0.75 units = 1.5 m
CAM_M = 1.5
GREY = 90  # the walls' 8-bit value: linear 0.102
CEILING_M = 2.8
#: global floor-plan units: room A [0, 2] x [0, 1.5], room B [2.05, 3.55] x [0, 1.5] (a 0.1 m wall)
ROOMS = {"complete_room_01": [(0, 0), (2, 0), (2, 1.5), (0, 1.5)],
         "complete_room_02": [(2.05, 0), (3.55, 0), (3.55, 1.5), (2.05, 1.5)]}
PANOS = {"complete_room_01": ((1.0, 0.75), 30.0), "complete_room_02": ((2.8, 0.75), -90.0)}
DOORS = {"complete_room_01": [(2.0, 0.5), (2.0, 0.95)], "complete_room_02": [(2.05, 0.95), (2.05, 0.5)]}
WINDOW = [(0.5, 0.0), (1.25, 0.0)]  # on room A's y = 0 wall, sill 0.9 m, head 2.0 m


def to_local(points, translation, rotation_deg):
    """Inverse of ZInD's Transformation2D.to_global (coordinates.dot(R) * scale + t)."""
    a = math.radians(rotation_deg)
    rm = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
    return ((np.asarray(points, float) - translation) / LOCAL_SCALE) @ rm.T


def local_heights(bottom_m, top_m):
    """(bottom, top) in ZInD's local units, the camera at 0 and the floor at -1."""
    unit = LOCAL_SCALE * M_PER_UNIT
    return [bottom_m / unit - 1.0, top_m / unit - 1.0]


def paint(bright_local_dirs, height=H, width=W):
    """An 8-bit panorama: grey, with a white blob (15 degrees) around each local direction,
    pixels placed by ZInD's sphere_to_pixel (integer pixel positions, W - 1 across)."""
    j, i = np.meshgrid(np.arange(width), np.arange(height))
    theta = j / (width - 1) * 2 * np.pi - np.pi
    phi = (1 - i / (height - 1)) * np.pi - np.pi / 2
    d = np.stack([-np.cos(phi) * np.sin(theta), np.cos(phi) * np.cos(theta), np.sin(phi)], axis=-1)
    img = np.full((height, width, 3), GREY, np.uint8)
    for b in bright_local_dirs:
        b = np.asarray(b, float) / np.linalg.norm(b)
        img[d @ b > math.cos(math.radians(15))] = 255
    return img


def pano_entry(rid, image, *, primary=True):
    t, rot = PANOS[rid]
    t = np.asarray(t)
    verts = to_local(ROOMS[rid], t, rot)
    doors = [p.tolist() for p in to_local(DOORS[rid], t, rot)] + [local_heights(0.0, 2.1)]
    windows = ([p.tolist() for p in to_local(WINDOW, t, rot)] + [local_heights(0.9, 2.0)]) if rid.endswith("01") else []
    lay = {"vertices": verts.tolist(), "doors": doors, "windows": windows, "openings": [], "internal": []}
    return {"label": "living room", "is_primary": primary, "is_inside": True, "is_ceiling_flat": True,
            "ceiling_height": CEILING_M / (LOCAL_SCALE * M_PER_UNIT), "camera_height": 1.0, "floor_number": 1,
            "image_path": image, "layout_raw": lay, "layout_complete": lay,
            "floor_plan_transformation": {"translation": t.tolist(), "rotation": rot, "scale": LOCAL_SCALE}}


def write_home(root: Path, name="000") -> Path:
    home = root / name
    (home / "panos").mkdir(parents=True)
    merger = {"floor_01": {}, "floor_02": {}}
    for k, rid in enumerate(ROOMS, start=1):
        image = f"panos/floor_01_partial_room_0{k}_pano_{k}.jpg"
        entry = pano_entry(rid, image)
        merger["floor_01"][rid] = {f"partial_room_0{k}": {f"pano_{k}": entry}}
        bright = []
        if rid.endswith("01"):  # the window's centre, in this pano's local frame (camera at z 0)
            c = to_local([(0.875, 0.0)], np.asarray(PANOS[rid][0]), PANOS[rid][1])[0]
            bright.append([c[0], c[1], np.mean(local_heights(0.9, 2.0))])
        cv2.imwrite(str(home / image), cv2.cvtColor(paint(bright), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 98])
    # an upper floor without a metric scale: one room, one panorama
    up = pano_entry("complete_room_01", "panos/floor_02_partial_room_01_pano_9.jpg")
    merger["floor_02"]["complete_room_01"] = {"partial_room_01": {"pano_9": up}}
    cv2.imwrite(str(home / up["image_path"]), paint([]))
    data = {"merger": merger, "redraw": {}, "floorplan_to_redraw_transformation": {},
            "scale_meters_per_coordinate": {"floor_01": M_PER_UNIT, "floor_02": None}}
    (home / zind.ZIND_JSON).write_text(json.dumps(data))
    return home


@pytest.fixture
def home(tmp_path):
    return write_home(tmp_path / "src")


def test_convert_validates_and_keeps_the_geometry(home, tmp_path):
    out = tmp_path / "ds"
    rep = zind.convert(home, out, progress=False)
    assert rep["homes"] == ["000"] and rep["panoramas"] == 2
    assert validate_dataset(out) == []
    meta = schema.load_dataset_meta(out)
    assert meta.ldr and meta.depth_source == "derived"
    h = schema.load_home(out / "homes" / "000")
    (floor,) = h.floors
    rooms = h.rooms()
    a, b = rooms["floor_01_complete_room_01"], rooms["floor_01_complete_room_02"]
    # metres (x 2 m per unit), mirrored in x (ZInD's plans are mirror images)
    assert a.bbox == pytest.approx((-4.0, 0.0, 0.0, 3.0), abs=1e-4)
    assert b.bbox == pytest.approx((-7.1, 0.0, -4.1, 3.0), abs=1e-4)
    assert a.ceiling_z == pytest.approx(CEILING_M)
    (door,) = floor.passageways  # one door, though both rooms' layouts list it
    assert set(door.rooms) == {a.id, b.id} and door.thickness == pytest.approx(0.1, abs=1e-4)
    assert (door.bottom_z, door.top_z) == pytest.approx((0.0, 2.1))
    (win,) = floor.windows
    assert win.room == a.id and (win.sill_z, win.head_z) == pytest.approx((0.9, 2.0))
    (up,) = [p for p in rep["skipped"] if "floor_02" in p["field"]]
    assert "is null" in up["message"]
    # orientation: the window's centre, seen through the converted pose, is where ZInD painted it
    pd = out / "homes" / "000" / "panos" / "floor_01_partial_room_01_pano_1"
    pose = schema.load_pose(pd)
    assert pose[:3, 3] == pytest.approx([-2.0, 1.5, CAM_M])
    target = np.array([-1.75, 0.0, 1.45])
    d_pano = pose[:3, :3].T @ (target - pose[:3, 3])
    x, y = cv.direction_to_pixel(d_pano, H, W)
    rgb = hdrio.read_rgb(pd / "rgb.exr")
    assert rgb[int(y), int(x)].min() > 0.95
    assert rgb[int(y), int((x + W / 2) % W)].max() < 0.2
    # the derived depth there is the distance to the window's wall
    depth = hdrio.read_depth(pd / "depth.exr")
    assert float(depth[int(y), int(x)]) == pytest.approx(float(np.linalg.norm(target - pose[:3, 3])), rel=0.08)


def test_assumed_camera_height_converts_the_unscaled_floor(home, tmp_path):
    out = tmp_path / "ds"
    rep = zind.convert(home, out, assume_camera_height=1.6, progress=False)
    assert rep["panoramas"] == 3 and validate_dataset(out) == []
    h = schema.load_home(out / "homes" / "000")
    pd = out / "homes" / "000" / "panos" / "floor_02_partial_room_01_pano_9"
    assert schema.load_pose(pd)[2, 3] == pytest.approx(1.6)
    assert any("assumed camera height 1.6" in n for n in rep["notes"])
    assert [f.id for f in h.floors] == ["floor_01", "floor_02"]


@pytest.mark.parametrize("grey", [90, 60])
def test_label_runs_on_derived_depth(home, tmp_path, monkeypatch, grey):
    """Measured: the clipped window blob (1.0) is 9.8x the median of walls at 8-bit 90 (linear
    0.102), under the relative profile's 12x: no light; at 8-bit 60 (linear 0.045, 22x) it is
    found on its wall, where it is, but its strength is the clip level 1.0, not the window's."""
    from cuboidmaps.labeling import label_stage

    monkeypatch.setattr(sys.modules[__name__], "GREY", grey)
    src = write_home(tmp_path / f"src{grey}")
    out = tmp_path / "ds"
    zind.convert(src, out, progress=False)
    rep = label_stage.label_dataset(out, progress=False)
    assert rep["rooms"] == 2 and rep["rows"] > 0
    labels = json.loads((out / "derived/labels/homes/000/labels.json").read_text())
    lit = {r: {f: v["light"] for f, v in room["faces"].items() if v["light"] and v["light"]["present"]}
           for r, room in labels["rooms"].items()}
    if grey == 90:
        assert lit == {"floor_01_complete_room_01": {}, "floor_01_complete_room_02": {}}
        return
    assert list(lit["floor_01_complete_room_01"]) == ["wall_ymin"] and not lit["floor_01_complete_room_02"]
    light = lit["floor_01_complete_room_01"]["wall_ymin"]
    assert light["strength_scalar"] == pytest.approx(1.0, abs=0.01)
    # the window's centre is 1.75 m along the 4 m wall from x = -4 (u = 0.5625 from the left
    # seen from inside, or 0.4375 from the other end), at mid-height of 0.9..2.0 (v = 0.52)
    assert light["position"][0] == pytest.approx(0.4375, abs=0.05)
    assert light["position"][1] == pytest.approx(1.45 / CEILING_M, abs=0.05)


def test_missing_image_is_named_and_the_rest_converted(home, tmp_path, capsys):
    (home / "panos" / "floor_01_partial_room_02_pano_2.jpg").unlink()
    out = tmp_path / "ds"
    assert cli.main(["convert", "zind", str(home), "--out", str(out), "--json"]) == 1
    rep = json.loads(capsys.readouterr().out)
    assert rep["panoramas"] == 1 and cli.main(["validate", str(out)]) == 0
    (miss,) = [p for p in rep["skipped"] if p["path"].endswith("floor_01_partial_room_02_pano_2.jpg")]
    assert miss["message"].startswith("file not found")
    assert cli.main(["convert", "zind", str(tmp_path / "empty"), "--out", str(tmp_path / "x")]) == 2


def test_raw_layout_makes_a_room_per_partial_room(home, tmp_path):
    out = tmp_path / "ds"
    rep = zind.convert(home, out, layout="raw", progress=False)
    assert rep["panoramas"] == 2 and validate_dataset(out) == []
    rooms = schema.load_home(out / "homes" / "000").rooms()
    assert sorted(rooms) == ["floor_01_partial_room_01", "floor_01_partial_room_02"]
    with pytest.raises(UsageError, match="other options"):
        zind.convert(home, out, layout="complete", progress=False)


def test_derived_depth_sees_through_the_door_and_pairs_form(home, tmp_path):
    from cuboidmaps.labeling import label_stage, pair_stage

    out = tmp_path / "ds"
    zind.convert(home, out, progress=False)
    pd = out / "homes" / "000" / "panos" / "floor_01_partial_room_01_pano_1"
    pose = schema.load_pose(pd)
    depth = hdrio.read_depth(pd / "depth.exr")
    x, y = cv.direction_to_pixel(pose[:3, :3].T @ (np.array([-4.05, 1.45, 1.0]) - pose[:3, 3]), H, W)
    d = pose[:3, :3] @ cv.pixel_to_direction(int(x) + 0.5, int(y) + 0.5, H, W)
    # through the door, the ray ends on room B's far wall x = -7.1
    assert float(depth[int(y), int(x)]) == pytest.approx((-7.1 - pose[0, 3]) / d[0], rel=1e-4)
    label_stage.label_dataset(out, progress=False)
    rep = pair_stage.pair_dataset(out, progress=False)
    assert rep["pairs"] > 0  # measured: 2 (0 before depth went through passageways)
