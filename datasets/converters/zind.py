"""ZInD (Zillow Indoor Dataset) -> the raw format (`cuboidmaps convert zind SRC --out DATASET`).

Source layout (zillow/zind, data_organization.md), per home:
    <home id>/zind_data.json     merger: floor -> complete room -> partial room -> pano, each pano
                                 with layout_raw / layout_complete (vertices, doors, windows,
                                 openings), floor_plan_transformation, camera and ceiling height;
                                 scale_meters_per_coordinate per floor (may be null)
    <home id>/panos/floor_<f>_partial_room_<r>_pano_<p>.jpg     8-bit equirect
SRC is one home folder or a folder of them. A room per complete room (layout_complete of its
first primary panorama) or, with --layout raw, per partial room (layout_raw); a passageway per
door (kind door) or opening (kind arch) that lies on walls of two rooms; a window per window.
ZInD has no depth: each panorama's depth is derived from the layout (its room's walls, floor and
ceiling, and the next room through a door or opening; dataset.json depth_source "derived"). Quirks and assumptions: docs/converters.md.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import schema
from cuboidmaps.errors import CuboidmapsError, UsageError

from . import common as cm

SOURCE = "zind"
ZIND_JSON = "zind_data.json"
LAYOUTS = {"complete": "layout_complete", "raw": "layout_raw"}
#: ZInD's pano-local frame is LayoutNet's with x mirrored (transformations.py cartesian_to_sphere:
#: theta = atan2(-x, y), "the x-axis flip to align the handedness of the pano and room shape
#: coordinate systems"): its floor plans are mirror images of the homes. The world is their
#: mirror in x, which makes it right-handed again; then a pano's direction d maps to the world
#: as Rz(-rotation) @ to_structured3d(d) (mirror, rotate, mirror = rotate the other way).
_MIRROR_X = np.diag([-1.0, 1.0, 1.0])
_PANO_TO_LOCAL = _MIRROR_X @ cv.to_structured3d(np.eye(3)).T
ROOM_KINDS = {"closet": "closet", "hallway": "corridor", "hall": "corridor", "corridor": "corridor"}


def find_homes(src: Path) -> list[Path]:
    if not src.is_dir():
        raise UsageError(src, "SRC", "folder not found")
    if (src / ZIND_JSON).exists() or (src / "panos").is_dir():
        return [src]
    homes = sorted(p for p in src.iterdir() if p.is_dir() and ((p / ZIND_JSON).exists() or (p / "panos").is_dir()))
    if not homes:
        raise UsageError(src, "SRC", f"no ZInD home here: expected {ZIND_JSON} and panos/ in SRC or in its "
                                     f"<home id>/ folders")
    return homes


def convert(src, out, *, layout: str = "complete", assume_camera_height: float | None = None,
            progress: bool = True) -> dict:
    """Convert every ZInD home of SRC into the dataset `out`; returns the report (also written to
    out/convert_report.json). Homes already converted by the same command are kept."""
    if layout not in LAYOUTS:
        raise UsageError(None, "--layout", f"expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    if assume_camera_height is not None and not assume_camera_height > 0:
        raise UsageError(None, "--assume-camera-height", f"must be > 0 metres, got {assume_camera_height}")
    src, out = Path(src), Path(out)
    homes = find_homes(src)
    report = cm.begin(out, SOURCE, depth_source="derived",
                      options={"layout": layout, "assume_camera_height": assume_camera_height},
                      notes=["rgb: 8-bit sRGB panoramas decoded to linear [0, 1] (LDR: lamps and windows clip at 1.0)",
                             "depth: derived from each room's layout (walls, floor, ceiling), on through doors and "
                             "openings into the next room; no furniture"])
    return cm.convert_all(homes, out, report, lambda hdir, hid: convert_home(
        hdir, hid, layout=LAYOUTS[layout], assume_camera_height=assume_camera_height, report=report),
        progress=progress)


# ---------------------------------------------------------------- geometry of one panorama
class _Placement:
    """A panorama's local -> world map: ZInD's floor_plan_transformation (rotation degrees,
    translation, scale: global = Rot(rotation) local * scale + translation, transformations.py
    Transformation2D), then metres (scale_meters_per_coordinate) and the x mirror."""

    def __init__(self, tr: dict, metres_per_unit: float, where: str, path: Path):
        try:
            self.rotation = math.radians(float(tr["rotation"]))
            self.translation = np.asarray(tr["translation"], dtype=np.float64).reshape(2)
            self.scale = float(tr["scale"])
        except (KeyError, TypeError, ValueError) as e:
            raise CuboidmapsError(path, f"{where}.floor_plan_transformation", f"unexpected structure ({e})") from None
        if not (self.scale > 0 and math.isfinite(self.rotation) and np.all(np.isfinite(self.translation))):
            raise CuboidmapsError(path, f"{where}.floor_plan_transformation", "scale must be > 0 and values finite")
        self.m = metres_per_unit

    def plan(self, local_xy) -> np.ndarray:
        """(N, 2) local coordinates -> world metres."""
        p = np.asarray(local_xy, dtype=np.float64).reshape(-1, 2)
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        g = np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]], axis=1) * self.scale + self.translation
        return g * np.array([-1.0, 1.0]) * self.m

    def height(self, local_h: float) -> float:
        """A height in local units (camera height = 1) -> metres."""
        return float(local_h) * self.scale * self.m

    def pose(self, camera_height_local: float) -> np.ndarray:
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        r = _MIRROR_X @ rot @ _PANO_TO_LOCAL
        pos = np.append(self.plan([[0.0, 0.0]])[0], self.height(camera_height_local))
        return cm.rotation_pose(r, pos)


def _wdo(values, where: str, path: Path):
    """ZInD's doors / windows / openings list: three points per element, its left and right
    ends (local plan) and (bottom, top) heights (local, the camera at 0)."""
    v = np.asarray(values, dtype=np.float64) if values else np.zeros((0, 2))
    if v.ndim != 2 or v.shape[1] != 2 or len(v) % 3:
        raise CuboidmapsError(path, where, f"expected triples of [x, y] points, got shape {v.shape}")
    return [(v[i:i + 2], v[i + 2]) for i in range(0, len(v), 3)]


# ---------------------------------------------------------------- one home
def convert_home(hdir: Path, hid: str, *, layout: str, assume_camera_height, report: cm.Report):
    path = hdir / ZIND_JSON
    data = cm.read_source_json(path, "ZInD's annotation: floors, rooms, panoramas")
    if not isinstance(data, dict) or not isinstance(data.get("merger"), dict):
        raise CuboidmapsError(path, "merger", "missing (the floors, rooms and panoramas)")
    scales = data.get("scale_meters_per_coordinate") or {}
    floors, panos, refs = [], {}, []
    for floor_id in sorted(data["merger"]):
        groups = _groups(data["merger"][floor_id], floor_id, layout)
        m = scales.get(floor_id) if isinstance(scales, dict) else None
        if m is None:
            if assume_camera_height is None:
                report.skip(path, f"scale_meters_per_coordinate.{floor_id}",
                            "is null: the floor's size in metres is unknown; floor skipped (pass "
                            "--assume-camera-height METRES to convert it at an assumed scale)")
                continue
            units = [float(p["camera_height"]) * float(p["floor_plan_transformation"]["scale"])
                     for g in groups.values() for _, p in g]
            m = assume_camera_height / float(np.median(units))
            report.note(f"{hid}/{floor_id}: scale_meters_per_coordinate is null; assumed camera height "
                        f"{assume_camera_height} m ({m:.6g} m per coordinate)")
        floor = _floor(hdir, path, floor_id, groups, float(m), report, panos, refs)
        if floor is not None:
            floors.append(floor)
    if not floors:
        raise CuboidmapsError(path, "merger", "no floor could be converted")
    home = {"format_version": cv.FORMAT_VERSION, "home_id": hid, "floors": floors, "panoramas": refs}
    return home, panos


def _groups(floor_data: dict, floor_id: str, layout: str) -> dict:
    """{room id: [(where, pano dict)]}: complete rooms, or partial rooms for the raw layout."""
    groups: dict[str, list] = {}
    for cr in sorted(floor_data):
        for pr in sorted(floor_data[cr]):
            rid = f"{floor_id}_{cr}" if layout == "layout_complete" else f"{floor_id}_{pr}"
            for pk in sorted(floor_data[cr][pr], key=lambda k: (len(k), k)):
                groups.setdefault(rid, []).append((f"merger.{floor_id}.{cr}.{pr}.{pk}", floor_data[cr][pr][pk]))
    return groups


def _floor(hdir, path, floor_id, groups, m, report, panos, refs):
    rooms, placed_rooms, room_layouts = [], [], {}
    for rid, members in groups.items():
        shaped = [(w, p) for w, p in members if isinstance(p, dict) and isinstance(p.get(_layout_key(p)), dict)]
        primary = sorted(shaped, key=lambda wp: not wp[1].get("is_primary", False))
        if not primary:
            report.skip(path, members[0][0], "room has no panorama with a layout; left out")
            continue
        where, pano = primary[0]
        key = _layout_key(pano)
        try:
            place = _Placement(pano.get("floor_plan_transformation") or {}, m, where, path)
            verts = place.plan(pano[key]["vertices"])
            ceiling = place.height(float(pano["ceiling_height"]))
        except (KeyError, TypeError, ValueError) as e:
            report.skip(path, f"{where}.{key}", f"unexpected layout ({e}); room left out")
            continue
        except CuboidmapsError as e:
            report.skip(e.path, e.field, f"{e.message}; room left out")
            continue
        kind = ROOM_KINDS.get(str(pano.get("label", "")).lower(), "room")
        room = {"id": rid, "kind": kind, "polygon": cm.rounded_polygon(verts), "floor_z": 0.0,
                "ceiling_z": round(ceiling, 4)}
        why = schema.polygon_problem([tuple(p) for p in room["polygon"]])
        if why or not ceiling > 0:
            report.skip(path, f"{where}.{key}.vertices", f"room polygon unusable ({why or 'ceiling not above floor'}); "
                                                        f"left out")
            continue
        rooms.append(room)
        placed_rooms.append(schema.Room(id=rid, kind=kind, polygon=tuple(map(tuple, room["polygon"])),
                                        floor_z=0.0, ceiling_z=room["ceiling_z"]))
        room_layouts[rid] = (where, pano, key, place)
    if not rooms:
        report.skip(path, f"merger.{floor_id}", "no room of this floor could be converted; floor skipped")
        return None
    passageways, windows = _openings(path, floor_id, placed_rooms, room_layouts, report)
    by_id = {r.id: r for r in placed_rooms}
    parsed_pws = [schema.Passageway(id=q["id"], kind=q["kind"], rooms=tuple(q["rooms"]),
                                    segment=tuple(map(tuple, q["segment"])), bottom_z=q["bottom_z"],
                                    top_z=q["top_z"], thickness=q["thickness"]) for q in passageways]
    for rid, members in groups.items():
        if rid not in by_id:
            continue
        for where, pano in members:
            try:
                pid, pano_data = _panorama(hdir, path, where, pano, m, by_id[rid], by_id, parsed_pws)
            except CuboidmapsError as e:
                for p in e.problems:
                    report.skip(p.path, p.field, f"{p.message} (panorama skipped)")
                continue
            panos[pid] = pano_data
            refs.append({"id": pid, "floor": floor_id, "room": rid})
    if not any(r["floor"] == floor_id for r in refs):
        report.skip(path, f"merger.{floor_id}", "no panorama of this floor could be converted; floor skipped")
        return None
    return {"id": floor_id, "rooms": rooms, "passageways": passageways, "windows": windows}


def _layout_key(pano: dict) -> str:
    """layout_complete, falling back to layout_raw (ZInD leaves some small rooms without one)."""
    for k in ("layout_complete", "layout_raw"):
        if isinstance(pano, dict) and isinstance(pano.get(k), dict):
            return k
    return "layout_complete"


def _openings(path, floor_id, rooms, room_layouts, report):
    passageways, windows = [], []
    for rid, (where, pano, key, place) in room_layouts.items():
        try:
            cam = float(pano.get("camera_height", 1.0))
        except (TypeError, ValueError):
            raise CuboidmapsError(path, f"{where}.camera_height",
                                  f"expected a number (floor-plan units), got {pano.get('camera_height')!r}") from None
        for kind, field in (("door", "doors"), ("arch", "openings"), ("window", "windows")):
            try:
                items = _wdo(pano[key].get(field, []), f"{where}.{key}.{field}", path)
            except CuboidmapsError as e:
                report.skip(e.path, e.field, f"{e.message}; left out")
                continue
            for i, (ends, heights) in enumerate(items):
                at = f"{where}.{key}.{field}[{i}]"
                seg = place.plan(ends)
                lo = max(0.0, place.height(float(min(heights)) + cam))
                hi = place.height(float(max(heights)) + cam)
                if not hi > lo:
                    report.skip(path, at, f"heights {heights.tolist()} give no opening; left out")
                    continue
                if kind == "window":
                    placed, why = cm.place_window(seg, [r for r in rooms if r.id == rid])
                    if placed is None:
                        report.skip(path, at, f"window {why}; left out")
                        continue
                    s, room = placed
                    windows.append({"id": f"{floor_id}_w{len(windows)}", "room": room, "segment": s,
                                    "sill_z": round(lo, 4), "head_z": round(hi, 4), "thickness": 0.0})
                    continue
                placed, why = cm.place_passageway(seg, rooms)
                if placed is None:
                    report.skip(path, at, f"{'door' if kind == 'door' else 'opening'} {why}; left out")
                    continue
                s, thick, pair = placed
                if any(set(p["rooms"]) == set(pair) and _same_segment(p["segment"], s) for p in passageways):
                    continue  # the same door seen from the room on its other side
                rz = [r for r in rooms if r.id in pair]
                top = min(hi, *(r.ceiling_z for r in rz))
                passageways.append({"id": f"{floor_id}_d{len(passageways)}", "kind": kind, "rooms": list(pair),
                                    "segment": s, "bottom_z": round(lo, 4), "top_z": round(top, 4),
                                    "thickness": thick})
    return passageways, windows


def _same_segment(a, b, tol: float = 0.1) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return bool(min(np.abs(a - b).max(), np.abs(a - b[::-1]).max()) <= tol)


def _panorama(hdir: Path, path: Path, where: str, pano: dict, m: float, room: schema.Room, rooms: dict,
              passageways: list):
    if not isinstance(pano, dict) or "image_path" not in pano:
        raise CuboidmapsError(path, f"{where}.image_path", "missing")
    if pano.get("is_inside") is False:
        raise CuboidmapsError(path, f"{where}.is_inside", "the camera is outside its room's layout: no depth can "
                                                          "be derived")
    image = hdir / str(pano["image_path"])
    rgb = cm.read_ldr_rgb(image)
    if rgb.shape[1] != 2 * rgb.shape[0]:
        raise CuboidmapsError(image, "size", f"an equirect panorama is twice as wide as high, got "
                                             f"{rgb.shape[1]}x{rgb.shape[0]}")
    place = _Placement(pano.get("floor_plan_transformation") or {}, m, where, path)
    try:
        cam = float(pano["camera_height"])
    except (KeyError, TypeError, ValueError):
        raise CuboidmapsError(path, f"{where}.camera_height", "missing or not a number") from None
    pose = place.pose(cam)
    depth = cm.layout_depth(pose, rgb.shape[0], rgb.shape[1], room, rooms, passageways)
    if np.isinf(depth).mean() > 0.01:
        raise CuboidmapsError(path, f"{where}.floor_plan_transformation", "the camera is not inside its room's "
                                                                           "polygon: no depth can be derived")
    return Path(str(pano["image_path"])).stem, (rgb, depth, pose)
