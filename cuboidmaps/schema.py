"""The raw dataset format (version 1) as dataclasses, with validation in code.

Each `parse_*` function takes decoded JSON plus the file it came from and returns
(object or None, problems). Problems name the file, the field (``rooms[2].polygon``) and what was
expected; a parser never raises on bad data and never stops at the first problem. `load_*`
wraps a parser and raises CuboidmapsError with every problem found. The format is documented
in docs/format.md; keep the two in step.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import durable
from .conventions import FORMAT_VERSION, UNITS, check_rigid
from .errors import CuboidmapsError, Problem

DATASET_JSON = "dataset.json"
HOME_JSON = "home.json"
POSE_JSON = "pose.json"
RGB_EXR = "rgb.exr"
DEPTH_EXR = "depth.exr"
HOMES_DIR = "homes"
PANOS_DIR = "panos"
ROOM_KINDS = ("room", "corridor", "closet")
PASSAGEWAY_KINDS = ("door", "arch")
SOURCES = ("synthetic", "zind", "structured3d", "matterport3d", "capture", "other")
#: Optional dataset.json flags (docs/format.md): `ldr` true when rgb.exr holds linearised 8-bit
#: display images (clipped at 1 x hdr_scale), `depth_source` where depth.exr comes from.
LDR_FIELD = "ldr"
DEPTH_SOURCE_FIELD = "depth_source"
DEPTH_SOURCES = ("rendered", "sensor", "derived")
#: How far (metres) a passageway or window may sit off its room's wall line (beyond half the
#: wall's thickness) and still count as on it.
WALL_TOLERANCE_M = 0.02


# ---------------------------------------------------------------- thresholds
@dataclass(frozen=True)
class Thresholds:
    """Light and ambient thresholds (thesis §3.1.2), in the dataset's HDR units.

    light_min: a global maximum above this starts a light search (thesis: 15000);
    grow_fraction: the patch grows while a value >= this fraction of the maximum remains (0.8);
    min_light_fraction: a light needs at least this fraction of its face's pixels (0.015);
    ambient_max: values above this are dropped from the ambient mean (15000);
    relative: True for panoramas of unknown scale, whose thresholds follow the panorama's own
    statistics (see the labeling stage).
    """

    name: str = "thesis"
    light_min: float = 15000.0
    grow_fraction: float = 0.8
    min_light_fraction: float = 0.015
    ambient_max: float = 15000.0
    relative: bool = False


THESIS_THRESHOLDS = Thresholds()


# ---------------------------------------------------------------- dataset.json
@dataclass(frozen=True)
class DatasetMeta:
    """dataset.json: name, source, format version, units (always metres), HDR scale (the
    factor from the renderer's or camera's linear values to the stored values) and the
    thresholds profile the labelling stages use."""

    name: str
    source: str
    format_version: int = FORMAT_VERSION
    units: str = UNITS
    hdr_scale: float = 1.0
    thresholds: Thresholds = THESIS_THRESHOLDS
    extra: dict = field(default_factory=dict)

    @property
    def ldr(self) -> bool:
        """True when the panoramas are linearised LDR images (dataset.json `ldr`; default False)."""
        return bool(self.extra.get(LDR_FIELD, False))

    @property
    def depth_source(self) -> str | None:
        """`rendered`, `sensor` or `derived` (dataset.json `depth_source`), None when unstated."""
        return self.extra.get(DEPTH_SOURCE_FIELD)

    def to_json(self) -> dict:
        d = asdict(self)
        extra = d.pop("extra")
        d.update(extra)
        return d


# ---------------------------------------------------------------- home.json
@dataclass(frozen=True)
class Room:
    """A space: polygon (N + 1, 2) world metres, closed (last vertex = first), counter-clockwise
    or clockwise, simple; floor_z < ceiling_z in metres."""

    id: str
    kind: str
    polygon: tuple[tuple[float, float], ...]
    floor_z: float
    ceiling_z: float

    @property
    def vertices(self) -> np.ndarray:
        """(N, 2) float64, without the repeated closing vertex."""
        return np.asarray(self.polygon[:-1], dtype=np.float64)

    @property
    def bbox(self) -> tuple[float, float, float, float]:
        v = self.vertices
        return float(v[:, 0].min()), float(v[:, 1].min()), float(v[:, 0].max()), float(v[:, 1].max())


@dataclass(frozen=True)
class Passageway:
    """A door or open arch: segment ((x0, y0), (x1, y1)) on the centre line of a wall shared by
    `rooms` (two room ids), from bottom_z to top_z metres; wall `thickness` metres (0 for walls
    of no thickness)."""

    id: str
    kind: str
    rooms: tuple[str, str]
    segment: tuple[tuple[float, float], tuple[float, float]]
    bottom_z: float
    top_z: float
    thickness: float = 0.0


@dataclass(frozen=True)
class Window:
    """A window: segment on the centre line of a wall of `room`, sill_z to head_z metres."""

    id: str
    room: str
    segment: tuple[tuple[float, float], tuple[float, float]]
    sill_z: float
    head_z: float
    thickness: float = 0.0


@dataclass(frozen=True)
class Floor:
    id: str
    rooms: tuple[Room, ...]
    passageways: tuple[Passageway, ...]
    windows: tuple[Window, ...]


@dataclass(frozen=True)
class PanoramaRef:
    """A panorama of the home: its folder panos/<id>/, the floor and (if known) room it is in."""

    id: str
    floor: str
    room: str | None


@dataclass(frozen=True)
class Home:
    id: str
    floors: tuple[Floor, ...]
    panoramas: tuple[PanoramaRef, ...]
    format_version: int = FORMAT_VERSION

    def rooms(self) -> dict[str, Room]:
        return {r.id: r for f in self.floors for r in f.rooms}

    def to_json(self) -> dict:
        def seg(s):
            return [list(s[0]), list(s[1])]

        return {
            "format_version": self.format_version,
            "home_id": self.id,
            "floors": [{
                "id": f.id,
                "rooms": [{"id": r.id, "kind": r.kind, "polygon": [list(p) for p in r.polygon],
                           "floor_z": r.floor_z, "ceiling_z": r.ceiling_z} for r in f.rooms],
                "passageways": [{"id": p.id, "kind": p.kind, "rooms": list(p.rooms), "segment": seg(p.segment),
                                 "bottom_z": p.bottom_z, "top_z": p.top_z, "thickness": p.thickness}
                                for p in f.passageways],
                "windows": [{"id": w.id, "room": w.room, "segment": seg(w.segment), "sill_z": w.sill_z,
                             "head_z": w.head_z, "thickness": w.thickness} for w in f.windows],
            } for f in self.floors],
            "panoramas": [{"id": p.id, "floor": p.floor, "room": p.room} for p in self.panoramas],
        }


# ---------------------------------------------------------------- the reader that collects problems
class _Reader:
    """Typed field access on decoded JSON that records a Problem instead of raising."""

    def __init__(self, path: str):
        self.path = path
        self.problems: list[Problem] = []

    def bad(self, fld: str, msg: str) -> None:
        self.problems.append(Problem(self.path, fld, msg))

    def obj(self, v: Any, fld: str) -> dict | None:
        if not isinstance(v, dict):
            self.bad(fld, f"expected an object, got {_kind(v)}")
            return None
        return v

    def get(self, d: dict, key: str, fld: str, kind: str, *, required: bool = True, default=None):
        f = f"{fld}.{key}" if fld else key
        if key not in d:
            if required:
                self.bad(f, "missing")
            return default
        v = d[key]
        if kind == "str":
            if not isinstance(v, str) or not v:
                self.bad(f, f"expected a non-empty string, got {_kind(v)}")
                return default
        elif kind == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                self.bad(f, f"expected an integer, got {_kind(v)}")
                return default
        elif kind == "num":
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                self.bad(f, f"expected a finite number, got {_kind(v)}")
                return default
            v = float(v)
        elif kind == "bool":
            if not isinstance(v, bool):
                self.bad(f, f"expected true or false, got {_kind(v)}")
                return default
        elif kind == "list":
            if not isinstance(v, list):
                self.bad(f, f"expected a list, got {_kind(v)}")
                return default
        elif kind == "obj":
            if not isinstance(v, dict):
                self.bad(f, f"expected an object, got {_kind(v)}")
                return default
        return v

    def point(self, v: Any, fld: str) -> tuple[float, float] | None:
        if (not isinstance(v, list) or len(v) != 2
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in v)):
            self.bad(fld, f"expected a point [x, y] of two finite numbers (metres), got {_short(v)}")
            return None
        return float(v[0]), float(v[1])

    def segment(self, v: Any, fld: str):
        if not isinstance(v, list) or len(v) != 2:
            self.bad(fld, f"expected a segment [[x0, y0], [x1, y1]], got {_short(v)}")
            return None
        a, b = self.point(v[0], f"{fld}[0]"), self.point(v[1], f"{fld}[1]")
        if a is None or b is None:
            return None
        if math.dist(a, b) < 1e-6:
            self.bad(fld, "segment has zero length")
            return None
        return a, b


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return f"boolean {str(v).lower()}"
    if isinstance(v, (int, float)):
        return f"number {v}"
    if isinstance(v, str):
        return f"string {v[:40]!r}"
    if isinstance(v, list):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "an object"
    return type(v).__name__


def _short(v: Any) -> str:
    s = json.dumps(v) if isinstance(v, (list, dict, int, float, str, bool, type(None))) else repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


# ---------------------------------------------------------------- JSON files
def read_json(path: str | os.PathLike) -> tuple[Any, list[Problem]]:
    """Decode a JSON file; (value, []) or (None, [problem]) for missing / unreadable / invalid."""
    p = Path(path)
    if not p.is_file():
        return None, [Problem(str(p), "", "file not found")]
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        return None, [Problem(str(p), "", f"cannot be read as UTF-8 text ({e})")]
    try:
        return json.loads(text), []
    except json.JSONDecodeError as e:
        return None, [Problem(str(p), f"line {e.lineno} column {e.colno}", f"invalid JSON: {e.msg}")]


def write_json(path: str | os.PathLike, value: Any) -> Path:
    """Write JSON atomically and durably (`durable.write_text`: a temporary file in the same
    folder, fsynced, renamed, the folder fsynced; removed on failure), sorted keys and a
    trailing newline so that the same value gives the same bytes."""
    return durable.write_text(path, json.dumps(value, indent=1, sort_keys=True) + "\n")


# ---------------------------------------------------------------- parsers
def parse_thresholds(v: Any, r: _Reader, fld: str) -> Thresholds:
    d = r.obj(v, fld)
    if d is None:
        return THESIS_THRESHOLDS
    t = Thresholds(
        name=r.get(d, "name", fld, "str", default="thesis"),
        light_min=r.get(d, "light_min", fld, "num", default=15000.0),
        grow_fraction=r.get(d, "grow_fraction", fld, "num", default=0.8),
        min_light_fraction=r.get(d, "min_light_fraction", fld, "num", default=0.015),
        ambient_max=r.get(d, "ambient_max", fld, "num", default=15000.0),
        relative=r.get(d, "relative", fld, "bool", required=False, default=False),
    )
    if t.light_min <= 0:
        r.bad(f"{fld}.light_min", f"must be > 0, got {t.light_min}")
    if not 0 < t.grow_fraction < 1:
        r.bad(f"{fld}.grow_fraction", f"must be in (0, 1), got {t.grow_fraction}")
    if not 0 < t.min_light_fraction < 1:
        r.bad(f"{fld}.min_light_fraction", f"must be in (0, 1), got {t.min_light_fraction}")
    if t.ambient_max <= 0:
        r.bad(f"{fld}.ambient_max", f"must be > 0, got {t.ambient_max}")
    return t


def parse_dataset_meta(v: Any, path: str) -> tuple[DatasetMeta | None, list[Problem]]:
    r = _Reader(path)
    d = r.obj(v, "")
    if d is None:
        return None, r.problems
    version = r.get(d, "format_version", "", "int")
    if version is not None and version != FORMAT_VERSION:
        r.bad("format_version", f"this cuboidmaps reads format version {FORMAT_VERSION}, got {version}")
    name = r.get(d, "name", "", "str")
    source = r.get(d, "source", "", "str")
    if source is not None and source not in SOURCES:
        r.bad("source", f"expected one of {', '.join(SOURCES)}, got {source!r}")
    units = r.get(d, "units", "", "str")
    if units is not None and units != UNITS:
        r.bad("units", f"expected {UNITS!r}, got {units!r}")
    scale = r.get(d, "hdr_scale", "", "num")
    if scale is not None and scale <= 0:
        r.bad("hdr_scale", f"must be > 0, got {scale}")
    th = parse_thresholds(d.get("thresholds"), r, "thresholds") if "thresholds" in d else None
    if th is None:
        r.bad("thresholds", "missing (the light / ambient thresholds profile)")
    known = {"format_version", "name", "source", "units", "hdr_scale", "thresholds"}
    extra = {k: d[k] for k in d if k not in known}
    # optional flags of converted sources (absent = HDR panoramas; depth of unstated origin)
    if LDR_FIELD in d and not isinstance(d[LDR_FIELD], bool):
        r.bad(LDR_FIELD, f"expected true or false, got {_kind(d[LDR_FIELD])}")
    if DEPTH_SOURCE_FIELD in d and d[DEPTH_SOURCE_FIELD] not in DEPTH_SOURCES:
        r.bad(DEPTH_SOURCE_FIELD, f"expected one of {', '.join(DEPTH_SOURCES)}, got {_kind(d[DEPTH_SOURCE_FIELD])}")
    if r.problems:
        return None, r.problems
    return DatasetMeta(name=name, source=source, format_version=version, units=units,
                       hdr_scale=scale, thresholds=th, extra=extra), []


def parse_pose(v: Any, path: str) -> tuple[np.ndarray | None, list[Problem]]:
    """pose.json: {"camera_to_world": 4x4 list of rows}. Returns (4, 4) float64."""
    r = _Reader(path)
    d = r.obj(v, "")
    if d is None:
        return None, r.problems
    m = r.get(d, "camera_to_world", "", "list")
    if m is None:
        return None, r.problems
    if (len(m) != 4 or not all(isinstance(row, list) and len(row) == 4 for row in m)
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for row in m for x in row)):
        r.bad("camera_to_world", f"expected a 4x4 matrix of numbers (list of 4 rows), got {_short(m)}")
        return None, r.problems
    a = np.asarray(m, dtype=np.float64)
    why = check_rigid(a)
    if why:
        r.bad("camera_to_world", f"not a rigid transform: {why}")
        return None, r.problems
    return a, []


def pose_json(camera_to_world) -> dict:
    return {"camera_to_world": np.asarray(camera_to_world, dtype=np.float64).tolist()}


def _ids_unique(r: _Reader, items: list[tuple[str, str]], what: str) -> None:
    seen: dict[str, str] = {}
    for fld, i in items:
        if i in seen:
            r.bad(f"{fld}.id", f"duplicate {what} id {i!r} (also at {seen[i]})")
        else:
            seen[i] = fld


def parse_home(v: Any, path: str) -> tuple[Home | None, list[Problem]]:
    """home.json; checks types, closed simple polygons, heights, ids, and that passageways and
    windows lie on walls of the rooms they name."""
    r = _Reader(path)
    d = r.obj(v, "")
    if d is None:
        return None, r.problems
    version = r.get(d, "format_version", "", "int")
    if version is not None and version != FORMAT_VERSION:
        r.bad("format_version", f"this cuboidmaps reads format version {FORMAT_VERSION}, got {version}")
    home_id = r.get(d, "home_id", "", "str")
    floors_v = r.get(d, "floors", "", "list", default=[])
    if floors_v is not None and not floors_v and "floors" in d:
        r.bad("floors", "expected at least one floor")
    floors: list[Floor] = []
    all_rooms: dict[str, Room] = {}
    all_declared: set[str] = set()
    room_ids, pass_ids, win_ids, floor_ids = [], [], [], []
    for fi, fv in enumerate(floors_v or []):
        ff = f"floors[{fi}]"
        fd = r.obj(fv, ff)
        if fd is None:
            continue
        fid = r.get(fd, "id", ff, "str")
        floor_ids.append((ff, fid))
        rooms = []
        rooms_v = r.get(fd, "rooms", ff, "list", default=[]) or []
        # ids of rooms that are declared, valid or not: a broken room is reported once, not
        # again by every passageway and panorama that names it
        declared = {rv["id"] for rv in rooms_v if isinstance(rv, dict) and isinstance(rv.get("id"), str)}
        all_declared.update(declared)
        for ri, rv in enumerate(rooms_v):
            room = _parse_room(rv, r, f"{ff}.rooms[{ri}]")
            if room is not None:
                rooms.append(room)
                room_ids.append((f"{ff}.rooms[{ri}]", room.id))
                all_rooms.setdefault(room.id, room)
        passes = []
        for pi, pv in enumerate(r.get(fd, "passageways", ff, "list", required=False, default=[]) or []):
            pf = f"{ff}.passageways[{pi}]"
            pw = _parse_passageway(pv, r, pf)
            if pw is not None:
                pass_ids.append((pf, pw.id))
                passes.append((pf, pw))
        wins = []
        for wi, wv in enumerate(r.get(fd, "windows", ff, "list", required=False, default=[]) or []):
            wf = f"{ff}.windows[{wi}]"
            w = _parse_window(wv, r, wf)
            if w is not None:
                win_ids.append((wf, w.id))
                wins.append((wf, w))
        floor_rooms = {rm.id: rm for rm in rooms}
        for pf, pw in passes:
            for k, rid in enumerate(pw.rooms):
                if rid not in declared:
                    r.bad(f"{pf}.rooms[{k}]", f"room {rid!r} is not a room of floor {fid!r}")
            if pw.rooms[0] == pw.rooms[1]:
                r.bad(f"{pf}.rooms", f"a passageway joins two different rooms, got {list(pw.rooms)}")
            elif all(rid in floor_rooms for rid in pw.rooms):
                for rid in pw.rooms:
                    if not _on_wall(pw.segment, floor_rooms[rid], pw.thickness):
                        r.bad(f"{pf}.segment", f"not on a wall of room {rid!r} (a passageway must lie on a "
                                               f"wall shared by the two rooms it joins, within "
                                               f"{pw.thickness / 2 + WALL_TOLERANCE_M:.3f} m)")
            for rid in pw.rooms:
                rm = floor_rooms.get(rid)
                if rm is not None and (pw.bottom_z < rm.floor_z - WALL_TOLERANCE_M or pw.top_z > rm.ceiling_z + WALL_TOLERANCE_M):
                    r.bad(f"{pf}", f"heights {pw.bottom_z}..{pw.top_z} m leave room {rid!r}'s "
                                   f"{rm.floor_z}..{rm.ceiling_z} m")
        for wf, w in wins:
            rm = floor_rooms.get(w.room)
            if w.room not in declared:
                r.bad(f"{wf}.room", f"room {w.room!r} is not a room of floor {fid!r}")
            elif rm is not None and not _on_wall(w.segment, rm, w.thickness):
                r.bad(f"{wf}.segment", f"not on a wall of room {w.room!r}")
        floors.append(Floor(id=fid, rooms=tuple(rooms), passageways=tuple(p for _, p in passes),
                            windows=tuple(w for _, w in wins)))
    _ids_unique(r, floor_ids, "floor")
    _ids_unique(r, room_ids, "room")
    _ids_unique(r, pass_ids, "passageway")
    _ids_unique(r, win_ids, "window")
    panos: list[PanoramaRef] = []
    pano_ids = []
    fids = {fid for _, fid in floor_ids}
    for ki, kv in enumerate(r.get(d, "panoramas", "", "list", default=[]) or []):
        kf = f"panoramas[{ki}]"
        kd = r.obj(kv, kf)
        if kd is None:
            continue
        pid = r.get(kd, "id", kf, "str")
        fl = r.get(kd, "floor", kf, "str")
        room = kd.get("room")
        if room is not None and not isinstance(room, str):
            r.bad(f"{kf}.room", f"expected a room id or null, got {_kind(room)}")
            room = None
        if fl is not None and fl not in fids:
            r.bad(f"{kf}.floor", f"floor {fl!r} is not a floor of this home")
        if room is not None and room not in all_declared:
            r.bad(f"{kf}.room", f"room {room!r} is not a room of this home")
        if pid is not None:
            if "/" in pid or "\\" in pid or pid.startswith("."):
                r.bad(f"{kf}.id", f"must be a plain folder name, got {pid!r}")
            pano_ids.append((kf, pid))
            panos.append(PanoramaRef(id=pid, floor=fl, room=room))
    _ids_unique(r, pano_ids, "panorama")
    if r.problems:
        return None, r.problems
    return Home(id=home_id, floors=tuple(floors), panoramas=tuple(panos), format_version=version), []


def _parse_room(v: Any, r: _Reader, fld: str) -> Room | None:
    d = r.obj(v, fld)
    if d is None:
        return None
    n0 = len(r.problems)
    rid = r.get(d, "id", fld, "str")
    kind = r.get(d, "kind", fld, "str")
    if kind is not None and kind not in ROOM_KINDS:
        r.bad(f"{fld}.kind", f"expected one of {', '.join(ROOM_KINDS)}, got {kind!r}")
    fz = r.get(d, "floor_z", fld, "num")
    cz = r.get(d, "ceiling_z", fld, "num")
    if fz is not None and cz is not None and cz <= fz:
        r.bad(f"{fld}.ceiling_z", f"must be above floor_z ({fz} m), got {cz} m")
    poly_v = r.get(d, "polygon", fld, "list")
    poly = None
    if poly_v is not None:
        pts = [r.point(p, f"{fld}.polygon[{i}]") for i, p in enumerate(poly_v)]
        if all(p is not None for p in pts):
            why = polygon_problem(pts)
            if why:
                r.bad(f"{fld}.polygon", why)
            else:
                poly = tuple(pts)
    if len(r.problems) > n0 or poly is None:
        return None
    return Room(id=rid, kind=kind, polygon=poly, floor_z=fz, ceiling_z=cz)


def polygon_problem(pts: list[tuple[float, float]]) -> str | None:
    """None if `pts` is a closed (last = first), simple polygon of >= 3 distinct vertices with
    non-zero area; else why not."""
    if len(pts) < 4:
        return f"expected a closed ring of at least 3 vertices plus the repeated first, got {len(pts)} points"
    if math.dist(pts[0], pts[-1]) > 1e-9:
        return f"not closed: the last vertex {list(pts[-1])} must repeat the first {list(pts[0])}"
    v = pts[:-1]
    n = len(v)
    for i in range(n):
        if math.dist(v[i], v[(i + 1) % n]) < 1e-9:
            return f"vertices {i} and {(i + 1) % n} coincide"
    for i in range(n):
        a, b = v[i], v[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or j == (i + 1) % n:
                continue
            c, dd = v[j], v[(j + 1) % n]
            if _segments_intersect(a, b, c, dd):
                return f"not simple: edge {i} crosses edge {j}"
    area = 0.5 * sum(v[i][0] * v[(i + 1) % n][1] - v[(i + 1) % n][0] * v[i][1] for i in range(n))
    if abs(area) < 1e-9:
        return "has zero area"
    return None


def _segments_intersect(a, b, c, d) -> bool:
    def orient(p, q, s):
        return (q[0] - p[0]) * (s[1] - p[1]) - (q[1] - p[1]) * (s[0] - p[0])

    def on(p, q, s):
        return min(p[0], q[0]) - 1e-12 <= s[0] <= max(p[0], q[0]) + 1e-12 and \
            min(p[1], q[1]) - 1e-12 <= s[1] <= max(p[1], q[1]) + 1e-12

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    if (o1 > 0) != (o2 > 0) and (o3 > 0) != (o4 > 0) and o1 and o2 and o3 and o4:
        return True
    return ((o1 == 0 and on(a, b, c)) or (o2 == 0 and on(a, b, d))
            or (o3 == 0 and on(c, d, a)) or (o4 == 0 and on(c, d, b)))


def wall_edge(seg, room: Room, thickness: float):
    """The polygon edge a segment lies along: (edge index k, (s0, s1) metres along the edge from
    its first vertex), or None. On the edge means within half the wall thickness plus
    WALL_TOLERANCE_M of its line and inside its extent (the same tolerance)."""
    tol = thickness / 2 + WALL_TOLERANCE_M
    p0, p1 = np.asarray(seg[0], dtype=np.float64), np.asarray(seg[1], dtype=np.float64)
    v = room.vertices
    for k in range(len(v)):
        a, b = v[k], v[(k + 1) % len(v)]
        e = b - a
        L = float(np.linalg.norm(e))
        t = e / L
        nrm = np.array([-t[1], t[0]])
        s = sorted((float((p0 - a) @ t), float((p1 - a) @ t)))
        off = max(abs(float((p0 - a) @ nrm)), abs(float((p1 - a) @ nrm)))
        if off <= tol and s[0] >= -WALL_TOLERANCE_M and s[1] <= L + WALL_TOLERANCE_M:
            return k, (s[0], s[1])
    return None


def _on_wall(seg, room: Room, thickness: float) -> bool:
    return wall_edge(seg, room, thickness) is not None


def _parse_passageway(v: Any, r: _Reader, fld: str) -> Passageway | None:
    d = r.obj(v, fld)
    if d is None:
        return None
    n0 = len(r.problems)
    pid = r.get(d, "id", fld, "str")
    kind = r.get(d, "kind", fld, "str")
    if kind is not None and kind not in PASSAGEWAY_KINDS:
        r.bad(f"{fld}.kind", f"expected one of {', '.join(PASSAGEWAY_KINDS)}, got {kind!r}")
    rooms = r.get(d, "rooms", fld, "list")
    if rooms is not None and (len(rooms) != 2 or not all(isinstance(x, str) for x in rooms)):
        r.bad(f"{fld}.rooms", f"expected two room ids, got {_short(rooms)}")
    seg = r.segment(d["segment"], f"{fld}.segment") if "segment" in d else r.bad(f"{fld}.segment", "missing")
    bz = r.get(d, "bottom_z", fld, "num")
    tz = r.get(d, "top_z", fld, "num")
    if bz is not None and tz is not None and tz <= bz:
        r.bad(f"{fld}.top_z", f"must be above bottom_z ({bz} m), got {tz} m")
    th = r.get(d, "thickness", fld, "num", required=False, default=0.0)
    if th is not None and th < 0:
        r.bad(f"{fld}.thickness", f"must be >= 0 metres, got {th}")
    if len(r.problems) > n0:
        return None
    return Passageway(id=pid, kind=kind, rooms=(rooms[0], rooms[1]), segment=seg, bottom_z=bz, top_z=tz,
                      thickness=th)


def _parse_window(v: Any, r: _Reader, fld: str) -> Window | None:
    d = r.obj(v, fld)
    if d is None:
        return None
    n0 = len(r.problems)
    wid = r.get(d, "id", fld, "str")
    room = r.get(d, "room", fld, "str")
    seg = r.segment(d["segment"], f"{fld}.segment") if "segment" in d else r.bad(f"{fld}.segment", "missing")
    sz = r.get(d, "sill_z", fld, "num")
    hz = r.get(d, "head_z", fld, "num")
    if sz is not None and hz is not None and hz <= sz:
        r.bad(f"{fld}.head_z", f"must be above sill_z ({sz} m), got {hz} m")
    th = r.get(d, "thickness", fld, "num", required=False, default=0.0)
    if th is not None and th < 0:
        r.bad(f"{fld}.thickness", f"must be >= 0 metres, got {th}")
    if len(r.problems) > n0:
        return None
    return Window(id=wid, room=room, segment=seg, sill_z=sz, head_z=hz, thickness=th)


# ---------------------------------------------------------------- loaders that raise
def read_table(path: str | os.PathLike, columns, what: str, missing_hint: str = ""):
    """A Parquet table of a derived folder (queries, records, renders) as a pandas DataFrame,
    refused with one problem naming the file when it is absent (`missing_hint` says how to make
    it), not readable as Parquet, or lacks any of `columns`."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise CuboidmapsError(path, what, "missing" + (f": {missing_hint}" if missing_hint else ""))
    try:
        df = pd.read_parquet(path)
    except Exception as e:  # pyarrow raises several types for a damaged file
        raise CuboidmapsError(path, what, f"not a readable Parquet table ({type(e).__name__})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise CuboidmapsError(path, "columns", f"missing {', '.join(missing)}")
    return df


def load_with(path, parser):
    """Decode a JSON file and parse it with `parser(value, path) -> (object, problems)`;
    CuboidmapsError with every problem (file, field, expectation) when either step finds any."""
    v, probs = read_json(path)
    if probs:
        raise CuboidmapsError.from_problems(probs)
    obj, probs = parser(v, str(path))
    if probs:
        raise CuboidmapsError.from_problems(probs)
    return obj


def load_dataset_meta(dataset_dir: str | os.PathLike) -> DatasetMeta:
    return load_with(Path(dataset_dir) / DATASET_JSON, parse_dataset_meta)


def load_home(home_dir: str | os.PathLike) -> Home:
    return load_with(Path(home_dir) / HOME_JSON, parse_home)


def load_pose(pano_dir: str | os.PathLike) -> np.ndarray:
    return load_with(Path(pano_dir) / POSE_JSON, parse_pose)


def home_dirs(dataset_dir: str | os.PathLike) -> list[Path]:
    """Home folders of a dataset, sorted by name (hidden and temporary folders skipped)."""
    root = Path(dataset_dir) / HOMES_DIR
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
