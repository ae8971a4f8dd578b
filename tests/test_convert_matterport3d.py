"""Matterport3D converter on a tiny house the test writes in Matterport3D's documented layout
(data_organization.md): house_segmentations/<house>.house (L, R, S, V, portal and panorama P
lines), undistorted_camera_parameters/<house>.conf (intrinsics_matrix, scan lines with
camera-to-world row-major, the canonical camera looking along -z with +y up), and per panorama
six perspective images: tone-mapped colour JPEGs and 16-bit depth PNGs in 0.25 mm along the
camera's z, rows from the bottom. The images are ray-cast with that camera model, not with our
equirect, so the panoramas the converter assembles are checked against it."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from cuboidmaps import cli, conventions as cv, geometry, hdrio, schema
from cuboidmaps.datasets.converters import matterport3d as mp
from cuboidmaps.validate import validate_dataset

HOUSE = "h1"
ROOM_A = ((0.0, 0.0, 0.0), (4.0, 3.0, 2.6))
ROOM_B = ((4.1, 0.0, 0.0), (7.1, 3.0, 2.6))
PANOS = {"pano0": ((1.2, 1.0, 1.5), 0), "pano1": ((5.0, 2.1, 1.4), 1)}
SIDE = 48  # perspective images SIDE x SIDE, 100 degree field of view
FOCAL = (SIDE / 2) / np.tan(np.radians(50))
#: (look, up) of the six cameras of a panorama
CAMERAS = [((1, 0, 0), (0, 0, 1)), ((0, 1, 0), (0, 0, 1)), ((-1, 0, 0), (0, 0, 1)), ((0, -1, 0), (0, 0, 1)),
           ((0, 0, 1), (1, 0, 0)), ((0, 0, -1), (1, 0, 0))]
PANEL = ((1.5, 1.1), (2.5, 1.9))  # a ceiling panel in room A, linear 5 (clips)


def camera_to_world(look, up, centre):
    look, up = np.asarray(look, float), np.asarray(up, float)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = np.cross(look, up), up, -look
    m[:3, 3] = centre
    return m


def trace(o, d, room):
    other = ROOM_B if room is ROOM_A else ROOM_A
    _, t, _, face = geometry.ray_box(o, d, *room)
    p = o + d * t[..., None]
    wall = 4.0 if room is ROOM_A else 4.1
    door = (np.abs(p[..., 0] - wall) < 1e-6) & (p[..., 1] > 1.0) & (p[..., 1] < 1.9) & (p[..., 2] < 2.1)
    _, t2, _, _ = geometry.ray_box(o, d, *other)
    t = np.where(door, t2, t)
    rgb = 0.15 + 0.1 * np.abs(d)
    if room is ROOM_A:
        panel = (face == 5) & (p[..., 0] > PANEL[0][0]) & (p[..., 0] < PANEL[1][0]) & (p[..., 1] > PANEL[0][1]) \
            & (p[..., 1] < PANEL[1][1])
        rgb[panel] = 5.0
    return rgb, t


def srgb8(lin):
    c = np.clip(lin, 0, 1)
    return np.round(np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055) * 255).astype(np.uint8)


K1 = -0.05  # the raw HDR cameras' radial distortion in the fixture


def write_raw_hdr(h: Path, name: str, ci: int, m_undistorted, centre, room) -> None:
    """The raw HDR image of one camera (JPEG XR, linear float, unclipped: the panel reads 5),
    its intrinsics (with K1) and camera-to-global pose (x right, y down, z look), ray-cast
    through the inverse of data_organization.md's distortion."""
    import imagecodecs

    c, y = ci // 3, ci % 3
    m = m_undistorted.copy()
    m[:3, :3] = m_undistorted[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    half = (SIDE - 1) / 2
    j, i = np.meshgrid(np.arange(SIDE), np.arange(SIDE))
    dx, dy = (j - half) / FOCAL, (i - half) / FOCAL
    nx, ny = dx.copy(), dy.copy()
    for _ in range(30):  # undistort: n = d / (1 + k1 |n|^2), a contraction for small k1
        s = 1 + K1 * (nx * nx + ny * ny)
        nx, ny = dx / s, dy / s
    ray = np.stack([nx, ny, np.ones_like(nx)], -1) @ m[:3, :3].T
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    rgb, _ = trace(np.asarray(centre), ray, room)
    (h / "matterport_hdr_images" / f"{name}_j{c}_{y}.jxr").write_bytes(
        imagecodecs.jpegxr_encode(rgb.astype(np.float32), level=1.0))
    (h / "matterport_camera_intrinsics" / f"{name}_intrinsics_{c}.txt").write_text(
        f"{SIDE} {SIDE} {FOCAL} {FOCAL} {half} {half} {K1} 0 0 0 0\n")
    (h / "matterport_camera_poses" / f"{name}_pose_{c}_{y}.txt").write_text(
        "\n".join(" ".join(f"{v:.9g}" for v in row) for row in m) + "\n")


def write_house(root: Path, *, hdr: bool = False) -> Path:
    h = root / HOUSE
    if hdr:
        for sub in ("matterport_hdr_images", "matterport_camera_intrinsics", "matterport_camera_poses"):
            (h / sub).mkdir(parents=True)
    for sub in ("house_segmentations", "undistorted_camera_parameters", "undistorted_color_images",
                "undistorted_depth_images"):
        (h / sub).mkdir(parents=True)
    lines = ["ASCII 1.1", "H h1 house 12 2 8 2 0 0 0 3 2 1  0 0 0 0 0  0 0 0 7.1 3 2.6  0 0 0 0 0",
             "L 0 3 floor  3.5 1.5 1.3  0 0 0 7.1 3 2.6  0 0 0 0 0"]
    for ri, (lo, hi), label in ((0, ROOM_A, "l"), (1, ROOM_B, "b"), (2, ((7.3, 0, 0), (8, 1, 2.6)), "Z")):
        lines.append(f"R {ri} 0 0 0 {label}  {(lo[0] + hi[0]) / 2} {(lo[1] + hi[1]) / 2} 1.3  "
                     f"{' '.join(map(str, lo))} {' '.join(map(str, hi))}  0 0 0 0 0")
    vi = 0
    for si, (lo, hi) in enumerate((ROOM_A, ROOM_B, ((7.3, 0, 0), (8, 1, 2.6)))):
        lines.append(f"S {si} {si} 0 floor  0 0 0  0 0 1  {' '.join(map(str, lo))} {' '.join(map(str, hi))}  0 0 0 0 0")
        for x, y in ((lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])):
            lines.append(f"V {vi} {si} floor  {x} {y} {lo[2]}  0 0 1  0 0 0")
            vi += 1
    lines.append("P 0 0 1 door  4.0 1.0 0.0 4.1 1.9 2.1  0 0 0 0")
    lines.append("P 1 1 2 door  7.1 0.2 0.0 7.3 0.8 2.1  0 0 0 0")
    conf = ["dataset matterport", f"n_images {6 * len(PANOS)}", "depth_directory undistorted_depth_images",
            "color_directory undistorted_color_images",
            f"intrinsics_matrix {FOCAL} 0 {(SIDE - 1) / 2}  0 {FOCAL} {(SIDE - 1) / 2}  0 0 1"]
    j, i = np.meshgrid(np.arange(SIDE), np.arange(SIDE))
    for k, (name, (centre, region)) in enumerate(PANOS.items()):
        lines.append(f"P {name} {k} {region} 0  {' '.join(map(str, centre))}  0 0 0 0 0")
        room = ROOM_A if region == 0 else ROOM_B
        for ci, (look, up) in enumerate(CAMERAS):
            m = camera_to_world(look, up, centre)
            y_up = (SIDE - 1) - i
            cam = np.stack([(j - (SIDE - 1) / 2) / FOCAL, (y_up - (SIDE - 1) / 2) / FOCAL, -np.ones_like(j, float)], -1)
            d = cam @ m[:3, :3].T
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            rgb, t = trace(np.asarray(centre), d, room)
            z = t * (d @ np.asarray(look, float))
            dn, cn = f"{name}_d{ci // 3}_{ci % 3}.png", f"{name}_i{ci // 3}_{ci % 3}.jpg"
            cv2.imwrite(str(h / "undistorted_depth_images" / dn), np.round(z * 4000).astype(np.uint16))
            cv2.imwrite(str(h / "undistorted_color_images" / cn), cv2.cvtColor(srgb8(rgb), cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_JPEG_QUALITY, 98])
            conf.append(f"scan {dn} {cn} " + " ".join(f"{v:.9g}" for v in m.ravel()))
            if hdr:
                write_raw_hdr(h, name, ci, m, centre, room)
    (h / "house_segmentations" / f"{HOUSE}.house").write_text("\n".join(lines) + "\n")
    (h / "undistorted_camera_parameters" / f"{HOUSE}.conf").write_text("\n".join(conf) + "\n")
    return h


@pytest.fixture
def house(tmp_path):
    return write_house(tmp_path / "src")


def test_convert_validates_and_keeps_the_geometry(house, tmp_path):
    out = tmp_path / "ds"
    rep = mp.convert(house, out, width=64, progress=False)
    assert rep["homes"] == [HOUSE] and rep["panoramas"] == 2
    assert validate_dataset(out) == []
    meta = schema.load_dataset_meta(out)
    assert meta.ldr and meta.depth_source == "sensor"
    home = schema.load_home(out / "homes" / HOUSE)
    assert sorted(home.rooms()) == ["region0", "region1"]
    assert home.rooms()["region0"].bbox == (0.0, 0.0, 4.0, 3.0)
    (door,) = home.floors[0].passageways
    assert set(door.rooms) == {"region0", "region1"} and door.thickness == pytest.approx(0.1)
    assert door.kind == "door" and [p[0] for p in door.segment] == pytest.approx([4.05, 4.05])
    skipped = {p["field"]: p["message"] for p in rep["skipped"]}
    assert "junk" in skipped["R 2 (Z)"] and "not two converted rooms" in skipped["P portal 1 (door)"]
    for name, (centre, region) in PANOS.items():
        pd = out / "homes" / HOUSE / "panos" / name
        pose = schema.load_pose(pd)
        assert pose[:3, 3] == pytest.approx(centre)
        depth = hdrio.read_depth(pd / "depth.exr")
        o, d = geometry.equirect_rays(32, 64, pose, dtype=np.float64)
        _, expect = trace(o, d, ROOM_A if region == 0 else ROOM_B)
        rel = np.abs(depth - expect) / expect
        # measured: median 0.5 %, 95th percentile 1.9 % (the point the nearest pixel of a 48 px
        # view measured, up to half a pixel off the equirect's ray; the worst pixels are at the
        # door's edge, where the neighbour room's depth is picked)
        assert np.median(rel) < 0.01 and np.quantile(rel, 0.95) < 0.04
        # a quarter turn or a mirror image is far off (measured mean 0.36 to 0.54 m)
        for wrong in (np.roll(expect, 16, axis=1), expect[:, ::-1]):
            assert np.abs(depth - wrong).mean() > 0.2
    # the ceiling panel is where it is: straight up from pano0 (under its centre) is bright
    rgb = hdrio.read_rgb(out / "homes" / HOUSE / "panos" / "pano0" / "rgb.exr")
    x, y = cv.direction_to_pixel(np.array([2.0 - 1.2, 1.5 - 1.0, 2.6 - 1.5]), 32, 64)
    assert rgb[int(y), int(x)].min() > 0.95 and rgb[int(y), int((x + 32) % 64)].max() < 0.5


def test_label_runs_on_sensor_depth(house, tmp_path):
    from cuboidmaps.labeling import label_stage

    out = tmp_path / "ds"
    mp.convert(house, out, width=64, progress=False)
    rep = label_stage.label_dataset(out, progress=False)
    assert rep["rooms"] == 2 and rep["rows"] > 0
    labels = json.loads((out / f"derived/labels/homes/{HOUSE}/labels.json").read_text())
    lit = {r: [f for f, v in room["faces"].items() if v["light"] and v["light"]["present"]]
           for r, room in labels["rooms"].items()}
    assert lit == {"region0": [], "region1": []}


def test_missing_depth_image_is_named_and_the_rest_converted(house, tmp_path, capsys):
    (house / "undistorted_depth_images" / "pano1_d0_1.png").unlink()
    out = tmp_path / "ds"
    assert cli.main(["convert", "matterport3d", str(house), "--out", str(out), "--width", "64", "--json"]) == 1
    rep = json.loads(capsys.readouterr().out)
    assert rep["panoramas"] == 1 and cli.main(["validate", str(out)]) == 0
    (miss,) = [p for p in rep["skipped"] if p["path"].endswith("pano1_d0_1.png")]
    assert miss["message"].startswith("file not found") and "pano1 skipped" in miss["message"]
    assert cli.main(["convert", "matterport3d", str(house), "--out", str(tmp_path / "x"), "--width", "63"]) == 2


def test_equirect_from_six_cube_views_round_trips():
    """Six 90+ degree views of a scene given as a function of direction (a smooth colour, and a
    sphere of radius 2 m around the centre: z depth = 2 cos(angle off the axis)) come back as
    the equirect of the same function; the sphere's distance along every ray is exactly 2."""
    side, centre = 40, np.array([0.3, -0.2, 1.1])
    focal = (side / 2) / np.tan(np.radians(50))
    k = np.array([[focal, 0, (side - 1) / 2], [0, focal, (side - 1) / 2], [0, 0, 1]])
    j, i = np.meshgrid(np.arange(side), np.arange(side))

    def colour(d):
        return (0.3 + 0.2 * d[..., [0, 1, 2]] ** 2 + 0.1 * d[..., [1, 2, 0]]).astype(np.float32)

    views = []
    for look, up in CAMERAS:
        m = camera_to_world(look, up, centre)
        cam = np.stack([(j - k[0, 2]) / focal, ((side - 1 - i) - k[1, 2]) / focal, -np.ones_like(j, float)], -1)
        d = cam @ m[:3, :3].T
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        views.append((colour(d), (2.0 * (d @ np.asarray(look, float))).astype(np.float32), k, m))
    rgb, depth = mp.equirect_from_views(views, centre, 24, 48)
    assert np.isfinite(depth).all() and depth == pytest.approx(2.0, abs=1e-5)
    want = colour(cv.equirect_directions(24, 48, dtype=np.float64))
    assert np.abs(rgb - want).max() < 0.01


def test_hdr_colour_keeps_the_lamp_and_labelling_finds_it(tmp_path):
    """With --hdr the colour comes from the raw JPEG XR images through their distortion: the
    ceiling panel reads its true 5.0 (the JPEGs clip it at 1.0), and labelling finds it."""
    from cuboidmaps.labeling import label_stage

    house = write_house(tmp_path / "src", hdr=True)
    out = tmp_path / "ds"
    rep = mp.convert(house, out, width=64, hdr=True, progress=False)
    assert rep["panoramas"] == 2 and validate_dataset(out) == []
    assert schema.load_dataset_meta(out).ldr is False
    pd = out / "homes" / HOUSE / "panos" / "pano0"
    rgb = hdrio.read_rgb(pd / "rgb.exr")
    o, d = geometry.equirect_rays(32, 64, schema.load_pose(pd), dtype=np.float64)
    want, _ = trace(o, d, ROOM_A)
    panel = want.min(axis=-1) > 4.0
    # measured: the panel's median pixel 5.0 (2.5 at its bilinear edges), walls within 0.02 % (median)
    assert np.median(rgb[panel]) == pytest.approx(5.0, rel=0.01)
    assert np.median(np.abs(rgb[~panel] - want[~panel]) / want[~panel]) < 0.01
    label_stage.label_dataset(out, progress=False)
    labels = json.loads((out / f"derived/labels/homes/{HOUSE}/labels.json").read_text())
    light = labels["rooms"]["region0"]["faces"]["ceiling"]["light"]
    # measured: strength 4.97, centred at (0.495, 0.498) of the ceiling (truly 0.5, 0.5)
    assert light["present"] and light["strength_scalar"] == pytest.approx(5.0, rel=0.1)
    assert light["position"] == pytest.approx([0.5, 0.5], abs=0.03)
    assert not labels["rooms"]["region1"]["faces"]["ceiling"]["light"]["present"]
