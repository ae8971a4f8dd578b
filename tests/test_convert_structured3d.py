"""Structured3D converter on a tiny scene the test writes in Structured3D's documented layout
(data_organization.md): annotation_3d.json with junctions / lines / planes / semantics and their
matrices in millimetres, 2D_rendering/<room>/panorama/{camera_xyz.txt, layout.txt,
full/rgb_rawlight.png, full/depth.png}. The panoramas are ray-cast with Structured3D's own
projection (misc/panorama.py xyz_2_coorxy, HorizonNet's pixel centres), not ours, so the
orientation the converter gives is checked against an independent statement of it."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from cuboidmaps import cli, geometry, hdrio, schema
from cuboidmaps.datasets.converters import common as cm
from cuboidmaps.datasets.converters import structured3d as s3d
from cuboidmaps.validate import validate_dataset

H, W = 32, 64
ROOM_A = ((0.0, 0.0, 0.0), (4.0, 3.0, 2.8))
ROOM_B = ((4.1, 0.0, 0.0), (7.1, 3.0, 2.8))
#: off-centre, so that a half turn or a mirror image of the panorama has other depths
CAMERAS = {"0": (1.2, 1.0, 1.5), "1": (5.0, 2.1, 1.4)}
#: a ceiling panel in room 0 (x 1.5..2.5, y 1.1..1.9), linear value 5: clipped to 255 in the PNG
PANEL = ((1.5, 1.1), (2.5, 1.9))


class _Ann:
    """Builds annotation_3d.json: every plane a rectangle with its own junctions and lines."""

    def __init__(self):
        self.junctions, self.lines, self.planes = [], [], []

    def rect(self, kind, corners_m, normal):
        js = []
        for c in corners_m:
            self.junctions.append({"ID": len(self.junctions), "coordinate": [round(v * 1000.0, 3) for v in c]})
            js.append(len(self.junctions) - 1)
        lines = []
        for i in range(4):
            a, b = js[i], js[(i + 1) % 4]
            self.lines.append((a, b))
            lines.append(len(self.lines) - 1)
        self.planes.append({"ID": len(self.planes), "type": kind, "normal": list(normal), "offset": 0.0,
                            "_lines": lines})
        return len(self.planes) - 1

    def box(self, lo, hi):
        (x0, y0, z0), (x1, y1, z1) = lo, hi
        ids = [self.rect("floor", [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0)], (0, 0, 1)),
               self.rect("ceiling", [(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)], (0, 0, -1))]
        for (a, b), n in ((((x0, y0), (x1, y0)), (0, 1, 0)), (((x1, y0), (x1, y1)), (-1, 0, 0)),
                          (((x1, y1), (x0, y1)), (0, -1, 0)), (((x0, y1), (x0, y0)), (1, 0, 0))):
            ids.append(self.rect("wall", [(a[0], a[1], z0), (b[0], b[1], z0), (b[0], b[1], z1), (a[0], a[1], z1)], n))
        return ids

    def hole(self, faces):
        """A door / window: one vertical rectangle per wall face, ((x, y) a, (x, y) b, z0, z1)."""
        return [self.rect("wall", [(a[0], a[1], z0), (b[0], b[1], z0), (b[0], b[1], z1), (a[0], a[1], z1)], (1, 0, 0))
                for a, b, z0, z1 in faces]

    def to_json(self, semantics):
        plm = np.zeros((len(self.planes), len(self.lines)), int)
        for p in self.planes:
            plm[p["ID"], p.pop("_lines")] = 1
        ljm = np.zeros((len(self.lines), len(self.junctions)), int)
        for i, (a, b) in enumerate(self.lines):
            ljm[i, [a, b]] = 1
        return {"junctions": self.junctions,
                "lines": [{"ID": i, "point": self.junctions[a]["coordinate"], "direction": [0, 0, 0]}
                          for i, (a, b) in enumerate(self.lines)],
                "planes": self.planes, "semantics": semantics, "planeLineMatrix": plm.tolist(),
                "lineJunctionMatrix": ljm.tolist(), "cuboids": [], "manhattan": []}


def s3d_directions(height, width):
    """Structured3D world directions of pixel centres (inverse of misc/panorama.py xyz_2_coorxy
    with coorx2u / coory2v's pixel centres): us = atan2(x, y), vs = -atan(z / r)."""
    j, i = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    us = (j / width - 0.5) * 2 * np.pi
    vs = (i / height - 0.5) * np.pi
    return np.stack([np.sin(us) * np.cos(vs), np.cos(us) * np.cos(vs), -np.sin(vs)], axis=-1)


def render(cam, room, other, d):
    """(linear rgb (H, W, 3), depth m (H, W)): the box `room`, the door to `other` open, the
    window on y = 0 of room A glowing, the panel on room A's ceiling."""
    o = np.asarray(cam, float)
    _, t, _, face = geometry.ray_box(o, d, *room)
    p = o + d * t[..., None]
    rgb = 0.15 + 0.1 * np.abs(d)
    door = (np.abs(p[..., 0] - (4.0 if room is ROOM_A else 4.1)) < 1e-6) & (p[..., 1] > 1.0) & (p[..., 1] < 1.9) \
        & (p[..., 2] < 2.1)
    _, t2, _, _ = geometry.ray_box(o, d, *other)
    t = np.where(door, t2, t)
    rgb[door] *= 0.6
    if room is ROOM_A:
        win = (face == 2) & (p[..., 0] > 1.0) & (p[..., 0] < 2.5) & (p[..., 2] > 0.9) & (p[..., 2] < 2.0)
        rgb[win] = 3.0
        panel = (face == 5) & (p[..., 0] > PANEL[0][0]) & (p[..., 0] < PANEL[1][0]) & (p[..., 1] > PANEL[0][1]) \
            & (p[..., 1] < PANEL[1][1])
        rgb[panel] = 5.0
    return rgb, t


def encode_srgb(lin):
    c = np.clip(lin, 0, 1)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


def write_scene(root: Path, name="scene_00000") -> Path:
    scene = root / name
    ann = _Ann()
    a, b = ann.box(*ROOM_A), ann.box(*ROOM_B)
    door = ann.hole([((4.0, 1.0), (4.0, 1.9), 0.0, 2.1), ((4.1, 1.0), (4.1, 1.9), 0.0, 2.1)])
    window = ann.hole([((1.0, 0.0), (2.5, 0.0), 0.9, 2.0), ((1.0, -0.1), (2.5, -0.1), 0.9, 2.0)])
    front = ann.hole([((7.1, 0.5), (7.1, 1.4), 0.0, 2.1), ((7.2, 0.5), (7.2, 1.4), 0.0, 2.1)])
    sem = [{"ID": 0, "type": "living room", "planeID": a}, {"ID": 1, "type": "bedroom", "planeID": b},
           {"ID": 10, "type": "door", "planeID": door}, {"ID": 11, "type": "window", "planeID": window},
           {"ID": 12, "type": "door", "planeID": front}, {"ID": 13, "type": "outwall", "planeID": []}]
    scene.mkdir(parents=True)
    (scene / s3d.ANNOTATION).write_text(json.dumps(ann.to_json(sem)))
    d = s3d_directions(H, W)
    for rid, room, other in (("0", ROOM_A, ROOM_B), ("1", ROOM_B, ROOM_A)):
        pdir = scene / s3d.RENDERING / rid / "panorama"
        (pdir / "full").mkdir(parents=True)
        cam = CAMERAS[rid]
        (pdir / "camera_xyz.txt").write_text(" ".join(f"{v * 1000:.1f}" for v in cam) + "\n")
        (pdir / "layout.txt").write_text("0 10\n0 22\n16 10\n16 22\n32 10\n32 22\n48 10\n48 22\n")
        lin, depth = render(cam, room, other, d)
        cv2.imwrite(str(pdir / "full" / "rgb_rawlight.png"), cv2.cvtColor(encode_srgb(lin), cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(pdir / "full" / "depth.png"), np.round(depth * 1000).astype(np.uint16))
    return scene


@pytest.fixture
def scene(tmp_path):
    return write_scene(tmp_path / "src")


def test_convert_validates_and_keeps_the_geometry(scene, tmp_path):
    out = tmp_path / "ds"
    rep = s3d.convert(scene, out, progress=False)
    assert rep["homes"] == ["scene_00000"] and rep["panoramas"] == 2
    assert validate_dataset(out) == []
    meta = schema.load_dataset_meta(out)
    assert meta.ldr is True and meta.depth_source == "rendered" and meta.thresholds.relative
    home = schema.load_home(out / "homes" / "scene_00000")
    rooms = home.rooms()
    assert sorted(rooms) == ["r0", "r1"] and rooms["r0"].bbox == (0.0, 0.0, 4.0, 3.0)
    assert rooms["r1"].ceiling_z == pytest.approx(2.8)
    (door,) = home.floors[0].passageways
    assert set(door.rooms) == {"r0", "r1"} and door.thickness == pytest.approx(0.1)
    assert [p[0] for p in door.segment] == pytest.approx([4.05, 4.05]) and door.top_z == pytest.approx(2.1)
    (win,) = home.floors[0].windows
    assert win.room == "r0" and win.sill_z == pytest.approx(0.9)
    # the front door has a room on one side only: skipped, with the reason
    (front,) = [p for p in rep["skipped"] if "door 12" in p["field"]]
    assert "a passageway joins two rooms" in front["message"]
    # orientation: our rays through the converted pose meet the box where Structured3D's did
    pd = out / "homes" / "scene_00000" / "panos" / "k0"
    depth = hdrio.read_depth(pd / "depth.exr")
    o, d = geometry.equirect_rays(H, W, schema.load_pose(pd), dtype=np.float64)
    _, t, _, _ = geometry.ray_box(o, d, *ROOM_A)
    _, t2, _, _ = geometry.ray_box(o, d, *ROOM_B)
    p = o + d * t[..., None]
    door_px = (np.abs(p[..., 0] - 4.0) < 1e-6) & (p[..., 1] > 1.0) & (p[..., 1] < 1.9) & (p[..., 2] < 2.1)
    expect = np.where(door_px, t2, t)
    assert np.mean(np.abs(depth - expect) < 2e-3) > 0.97
    assert np.abs(depth - expect).max() < 1e-3  # millimetre steps
    # a quarter or half turn, or a mirror image, would fail: the check tells them apart
    for wrong in (np.roll(expect, W // 4, axis=1), np.roll(expect, W // 2, axis=1), expect[:, ::-1]):
        assert np.abs(depth - wrong).mean() > 0.2  # measured: 0.35 (mirror) to 0.60 m (half turn)
    rgb = hdrio.read_rgb(pd / "rgb.exr")
    assert float(rgb.max()) == pytest.approx(1.0) and float(rgb.min()) >= 0


def test_label_runs_on_the_converted_scene(scene, tmp_path):
    from cuboidmaps.labeling import label_stage

    out = tmp_path / "ds"
    s3d.convert(scene, out, progress=False)
    rep = label_stage.label_dataset(out, progress=False)
    assert rep["rooms"] == 2 and rep["rows"] > 0
    labels = json.loads((out / "derived/labels/homes/scene_00000/labels.json").read_text())
    lit = {r: [f for f, v in room["faces"].items() if v["light"] and v["light"]["present"]]
           for r, room in labels["rooms"].items()}
    # measured: the LDR panel and window clip at 1.0 = 5.2x the panorama's median; the relative profile's
    # light threshold is 12x, so labelling finds no light on an LDR Structured3D render
    assert lit == {"r0": [], "r1": []}


def test_relative_profile_is_the_labelling_stages():
    from cuboidmaps.labeling.lights import RELATIVE_THRESHOLDS

    assert cm.RELATIVE_PROFILE == RELATIVE_THRESHOLDS


def test_missing_files_are_named_and_the_rest_converted(scene, tmp_path):
    (scene / s3d.RENDERING / "1" / "panorama" / "full" / "rgb_rawlight.png").unlink()
    broken = write_scene(tmp_path / "src", "scene_00001")
    (broken / s3d.ANNOTATION).unlink()
    out = tmp_path / "ds"
    rep = s3d.convert(tmp_path / "src", out, progress=False)
    assert rep["homes"] == ["scene_00000"] and rep["panoramas"] == 1
    msgs = [f"{p['path']}: {p['message']}" for p in rep["skipped"]]
    assert any("1/panorama/full/rgb_rawlight.png: file not found" in m for m in msgs)
    assert any(m.startswith(str(broken / s3d.ANNOTATION)) and "home scene_00001 skipped" in m for m in msgs)
    assert validate_dataset(out) == []
    assert json.loads((out / cm.REPORT_JSON).read_text())["skipped"] == rep["skipped"]


def test_cli_resumes_and_refuses_other_options(scene, tmp_path, capsys):
    out = tmp_path / "ds"
    assert cli.main(["convert", "structured3d", str(scene), "--out", str(out), "--json"]) == 1  # front door skipped
    first = json.loads(capsys.readouterr().out)
    assert first["homes"] == ["scene_00000"]
    assert cli.main(["validate", str(out)]) == 0
    capsys.readouterr()
    assert cli.main(["convert", "structured3d", str(scene), "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["resumed"] == ["scene_00000"]
    assert cli.main(["convert", "structured3d", str(scene), "--out", str(out), "--setting", "empty"]) == 2
    assert "other options" in capsys.readouterr().err
    assert cli.main(["convert", "structured3d", str(tmp_path / "nope"), "--out", str(tmp_path / "x")]) == 2
    shutil.rmtree(out)
