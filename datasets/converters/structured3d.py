"""Structured3D -> the raw format (`cuboidmaps convert structured3d SRC --out DATASET`).

Source layout (bertjiazheng/Structured3D, data_organization.md), per scene:
    scene_<id>/annotation_3d.json                       junctions, lines, planes, semantics,
                                                        planeLineMatrix, lineJunctionMatrix
    scene_<id>/2D_rendering/<roomID>/panorama/camera_xyz.txt        camera centre, millimetres
    scene_<id>/2D_rendering/<roomID>/panorama/layout.txt            layout corners (not read)
    scene_<id>/2D_rendering/<roomID>/panorama/<setting>/rgb_<light>light.png   8-bit sRGB
    scene_<id>/2D_rendering/<roomID>/panorama/<setting>/depth.png   uint16 millimetres, 0 = none
SRC is one scene folder or a folder of them. One home per scene, one floor ("f0"); a room per
semantic of a room type (polygon from its floor plane's lines), a passageway per door whose
planes lie on the walls of two rooms, a window per window. Quirks and assumptions are in
docs/converters.md.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import schema
from cuboidmaps.errors import CuboidmapsError, UsageError

from . import common as cm

SOURCE = "structured3d"
ANNOTATION = "annotation_3d.json"
RENDERING = "2D_rendering"
SETTINGS = ("full", "simple", "empty")
LIGHTS = ("raw", "cold", "warm")
MM = 1e-3  # Structured3D's unit (annotation, camera_xyz, depth) in metres
NOT_ROOMS = ("door", "window", "outwall")
#: metadata/room_types.txt names -> the format's kinds (the rest are rooms)
ROOM_KINDS = {"corridor": "corridor", "store room": "closet"}
#: Panorama frame -> Structured3D world: its panoramas are in world axes (visualize_mesh.py
#: projects world-minus-camera vectors with xyz_2_coorxy, no rotation), whose frame is
#: LayoutNet's; the kernel's named converter gives the rotation.
PANO_TO_WORLD = cv.to_structured3d(np.eye(3)).T


def find_scenes(src: Path) -> list[Path]:
    """The scene folders under SRC (SRC itself when it is one), sorted."""
    if not src.is_dir():
        raise UsageError(src, "SRC", "folder not found")
    if (src / ANNOTATION).exists() or (src / RENDERING).is_dir():
        return [src]
    scenes = sorted(p for p in src.iterdir() if p.is_dir() and p.name.startswith("scene_"))
    if not scenes:
        raise UsageError(src, "SRC", f"no Structured3D scene here: expected {ANNOTATION} and {RENDERING}/ "
                                     f"in SRC or in its scene_<id>/ folders")
    return scenes


def convert(src, out, *, setting: str = "full", light: str = "raw", progress: bool = True) -> dict:
    """Convert every scene of SRC into the dataset `out`; returns the report (also written to
    out/convert_report.json). Scenes already converted by the same command are kept."""
    if setting not in SETTINGS:
        raise UsageError(None, "--setting", f"expected one of {', '.join(SETTINGS)}, got {setting!r}")
    if light not in LIGHTS:
        raise UsageError(None, "--light", f"expected one of {', '.join(LIGHTS)}, got {light!r}")
    src, out = Path(src), Path(out)
    scenes = find_scenes(src)
    report = cm.begin(out, SOURCE, depth_source="rendered", options={"setting": setting, "light": light},
                      notes=["rgb: 8-bit sRGB renders decoded to linear [0, 1] (LDR: lamps clip at 1.0)",
                             "depth: Structured3D's millimetre depth along the ray; 0 (no reading) becomes inf"])
    return cm.convert_all(scenes, out, report, lambda scene, hid: convert_scene(
        scene, hid, setting=setting, light=light, report=report), progress=progress)


# ---------------------------------------------------------------- the annotation
def _annotation(scene: Path) -> dict:
    path = scene / ANNOTATION
    ann = cm.read_source_json(path, "Structured3D's structure annotation: floor plan, rooms, doors and windows")
    missing = [k for k in ("junctions", "planes", "semantics", "planeLineMatrix", "lineJunctionMatrix")
               if not isinstance(ann, dict) or k not in ann]
    if missing:
        raise CuboidmapsError(path, ", ".join(missing), "missing (needed for the floor plan)")
    return ann


class _Geometry:
    """Index lookups of one annotation_3d.json: junction coordinates (metres), the junction pairs
    of a plane's lines, and those lines as closed polygons (visualize_3d.py's
    convert_lines_to_vertices, re-implemented: lines are followed end to end)."""

    def __init__(self, ann: dict, path: Path):
        self.path = path
        try:
            self.xyz = np.array([j["coordinate"] for j in ann["junctions"]], dtype=np.float64) * MM
            self.plane_lines = np.asarray(ann["planeLineMatrix"], dtype=np.int8)
            self.line_junctions = np.asarray(ann["lineJunctionMatrix"], dtype=np.int8)
            self.planes = {int(p["ID"]): p for p in ann["planes"]}
        except (KeyError, TypeError, ValueError) as e:
            raise CuboidmapsError(path, "junctions/planes", f"unexpected structure ({e})") from None
        if self.xyz.ndim != 2 or self.xyz.shape[1] != 3:
            raise CuboidmapsError(path, "junctions", "expected 3D coordinates")
        hole_lines = set()
        for sem in ann["semantics"]:
            if sem.get("type") in ("door", "window"):
                for pid in sem.get("planeID", []):
                    hole_lines.update(self.lines_of(pid))
        self.hole_lines = hole_lines

    def lines_of(self, plane_id: int) -> list[int]:
        if not 0 <= plane_id < len(self.plane_lines):
            raise CuboidmapsError(self.path, f"planeLineMatrix[{plane_id}]", "plane index out of range")
        return np.flatnonzero(self.plane_lines[plane_id]).tolist()

    def junctions_of_line(self, line_id: int) -> list[int]:
        js = np.flatnonzero(self.line_junctions[line_id]).tolist()
        if len(js) != 2:
            raise CuboidmapsError(self.path, f"lineJunctionMatrix[{line_id}]", f"a line joins 2 junctions, got {len(js)}")
        return js

    def polygons(self, plane_id: int, *, without_holes: bool) -> list[list[int]]:
        lines = [ln for ln in self.lines_of(plane_id) if not (without_holes and ln in self.hole_lines)]
        pairs = [self.junctions_of_line(ln) for ln in lines]
        polys: list[list[int]] = []
        while pairs:
            poly = list(pairs.pop(0))
            while True:
                k = next((i for i, p in enumerate(pairs) if poly[-1] in p), None)
                if k is None:
                    break
                a, b = pairs.pop(k)
                nxt = b if a == poly[-1] else a
                if nxt == poly[0]:
                    break
                poly.append(nxt)
            polys.append(poly)
        return polys

    def plane_junctions(self, plane_id: int) -> list[int]:
        return sorted({j for ln in self.lines_of(plane_id) for j in self.junctions_of_line(ln)})


def _rooms(ann: dict, g: _Geometry, report: cm.Report) -> list[dict]:
    rooms = []
    for si, sem in enumerate(ann["semantics"]):
        kind = sem.get("type")
        if kind in NOT_ROOMS:
            continue
        rid = f"r{sem.get('ID')}"
        where = f"semantics[{si}] (room {sem.get('ID')}, {kind})"
        planes = [g.planes.get(int(p)) for p in sem.get("planeID", [])]
        floors = [(int(p), pl) for p, pl in zip(sem.get("planeID", []), planes) if pl and pl.get("type") == "floor"]
        ceilings = [int(p) for p, pl in zip(sem.get("planeID", []), planes) if pl and pl.get("type") == "ceiling"]
        if not floors or not ceilings:
            report.skip(g.path, where, "room has no floor or no ceiling plane; left out")
            continue
        polys = g.polygons(floors[0][0], without_holes=True)
        ring = max(polys, key=len) if polys else []
        if len(ring) < 3:
            report.skip(g.path, where, "its floor plane's lines form no polygon; left out")
            continue
        xy = g.xyz[ring, :2]
        floor_z = float(g.xyz[ring, 2].mean())
        ceiling_z = float(g.xyz[g.plane_junctions(ceilings[0]), 2].mean())
        room = {"id": rid, "kind": ROOM_KINDS.get(kind, "room"), "polygon": cm.rounded_polygon(xy),
                "floor_z": round(floor_z, 4), "ceiling_z": round(ceiling_z, 4)}
        why = schema.polygon_problem([tuple(p) for p in room["polygon"]])
        if why or ceiling_z <= floor_z:
            report.skip(g.path, where, f"room polygon unusable ({why or 'ceiling not above floor'}); left out")
            continue
        rooms.append(room)
    return rooms


def _openings(ann: dict, g: _Geometry, rooms: list[dict], report: cm.Report):
    parsed = [schema.Room(id=r["id"], kind=r["kind"], polygon=tuple(map(tuple, r["polygon"])),
                          floor_z=r["floor_z"], ceiling_z=r["ceiling_z"]) for r in rooms]
    passageways, windows = [], []
    for si, sem in enumerate(ann["semantics"]):
        kind = sem.get("type")
        if kind not in ("door", "window"):
            continue
        where = f"semantics[{si}] ({kind} {sem.get('ID')})"
        js = sorted({j for p in sem.get("planeID", []) for j in g.plane_junctions(int(p))})
        if len(js) < 2:
            report.skip(g.path, where, "has no junctions; left out")
            continue
        pts = g.xyz[js]
        seg = cm.segment_extent(pts[:, :2])
        bottom, top = round(float(pts[:, 2].min()), 4), round(float(pts[:, 2].max()), 4)
        if kind == "door":
            placed, why = cm.place_passageway(seg, parsed)
            if placed is None:
                report.skip(g.path, where, f"door {why}; left out")
                continue
            s, thick, pair = placed
            passageways.append({"id": f"d{sem.get('ID')}", "kind": "door", "rooms": list(pair), "segment": s,
                                "bottom_z": bottom, "top_z": top, "thickness": thick})
        else:
            placed, why = cm.place_window(seg, parsed)
            if placed is None:
                report.skip(g.path, where, f"window {why}; left out")
                continue
            s, room = placed
            windows.append({"id": f"w{sem.get('ID')}", "room": room, "segment": s, "sill_z": bottom,
                            "head_z": top, "thickness": 0.0})
    return passageways, windows


# ---------------------------------------------------------------- one scene
def convert_scene(scene: Path, hid: str, *, setting: str, light: str, report: cm.Report):
    """(home.json dict, {pano id: (rgb, depth, pose)}) of one scene; CuboidmapsError when the
    scene as a whole cannot be converted, report entries for the parts left out."""
    ann = _annotation(scene)
    g = _Geometry(ann, scene / ANNOTATION)
    rooms = _rooms(ann, g, report)
    if not rooms:
        raise CuboidmapsError(scene / ANNOTATION, "semantics", "no room could be converted")
    passageways, windows = _openings(ann, g, rooms, report)
    room_ids = {r["id"] for r in rooms}
    panos, refs = {}, []
    rendering = scene / RENDERING
    if not rendering.is_dir():
        raise CuboidmapsError(rendering, "", "folder not found (the panoramas)")
    for rdir in sorted((p for p in rendering.iterdir() if p.is_dir()), key=lambda p: (len(p.name), p.name)):
        pdir = rdir / "panorama"
        try:
            pano = _panorama(pdir, setting=setting, light=light)
        except CuboidmapsError as e:
            for p in e.problems:
                report.skip(p.path, p.field, f"{p.message} (panorama of room {rdir.name} skipped)")
            continue
        pid = f"k{rdir.name}"
        room = f"r{rdir.name}"
        if room not in room_ids:
            report.skip(pdir, "room", f"room {rdir.name} is not a converted room: the panorama is kept with "
                                      f"room null")
            room = None
        panos[pid] = pano
        refs.append({"id": pid, "floor": "f0", "room": room})
    if not panos:
        raise CuboidmapsError(rendering, "", "no panorama could be converted")
    home = {"format_version": cv.FORMAT_VERSION, "home_id": hid,
            "floors": [{"id": "f0", "rooms": rooms, "passageways": passageways, "windows": windows}],
            "panoramas": refs}
    return home, panos


def _panorama(pdir: Path, *, setting: str, light: str):
    if not pdir.is_dir():
        raise CuboidmapsError(pdir, "", "folder not found")
    xyz = cm.read_text_numbers(pdir / "camera_xyz.txt", 3) * MM
    sdir = pdir / setting
    if not sdir.is_dir():
        raise CuboidmapsError(sdir, "", f"folder not found (the '{setting}' furniture setting)")
    rgb = cm.read_ldr_rgb(sdir / f"rgb_{light}light.png")
    raw = cm.read_image(sdir / "depth.png", depth16=True)
    if raw.shape != rgb.shape[:2]:
        raise CuboidmapsError(sdir / "depth.png", "size", f"{raw.shape[1]}x{raw.shape[0]} differs from the "
                                                          f"colour image's {rgb.shape[1]}x{rgb.shape[0]}")
    if rgb.shape[1] != 2 * rgb.shape[0]:
        raise CuboidmapsError(sdir / f"rgb_{light}light.png", "size", "an equirect panorama is twice as wide as high")
    depth = np.where(raw > 0, raw.astype(np.float32) * np.float32(MM), np.float32(np.inf)).astype(np.float32)
    if not np.isfinite(depth).any():
        raise CuboidmapsError(sdir / "depth.png", "", "no pixel has a depth reading")
    pose = cm.rotation_pose(PANO_TO_WORLD, xyz)
    return rgb, depth, pose
