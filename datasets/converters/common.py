"""What every converter shares: the conversion report, LDR decoding, derived depth, placing a
door or window on the walls of the rooms it joins, and writing a home atomically.

A converter turns one source home at a time into the raw format (docs/format.md). A home is
written under a hidden temporary folder and renamed into `homes/<id>` only when complete, so a
killed run leaves no partial home and a rerun resumes (finished homes are kept). Whatever cannot
be converted (a missing file, a door on one room only) is recorded in the `Report` with the file
and the reason, and the rest goes on.
"""
from __future__ import annotations

import math
import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from cuboidmaps import durable
from cuboidmaps import conventions as cv
from cuboidmaps import hdrio, schema
from cuboidmaps.errors import CuboidmapsError, Problem, UsageError

#: The labelling stage's "relative" thresholds profile (labeling/lights.py RELATIVE_THRESHOLDS;
#: a test pins the two equal): converted LDR panoramas have no absolute radiance scale, so their
#: light and ambient thresholds are multiples of each panorama's median. The datasets layer sits
#: below labeling and may not import it, hence the copy.
RELATIVE_PROFILE = schema.Thresholds(name="relative", light_min=12.0, grow_fraction=0.8,
                                     min_light_fraction=0.015, ambient_max=12.0, relative=True)
REPORT_JSON = "convert_report.json"
#: A door or window may sit this far (metres) off a room's wall line and still be snapped onto
#: it: the sources give walls' faces, and a wall is at most this thick between two rooms.
MAX_WALL_OFFSET_M = 0.35
#: Two wall lines are parallel when the sine of the angle between them is below this (~1.1 deg).
PARALLEL_SINE = 0.02


# ---------------------------------------------------------------- the report
@dataclass
class Report:
    """What a conversion did: homes and panoramas written, kept from an earlier run, skipped
    (each with the file and why), and notes (what was assumed or derived)."""

    source: str
    homes: list[str] = field(default_factory=list)
    resumed: list[str] = field(default_factory=list)
    panoramas: int = 0
    skipped: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def skip(self, path, what: str, why: str) -> None:
        """Record that `what` (a field or element inside `path`) was left out, and why."""
        self.skipped.append(Problem(str(path), what, why))

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def to_json(self) -> dict:
        return {"source": self.source, "homes": self.homes, "resumed": self.resumed,
                "panoramas": self.panoramas, "skipped": [p.to_json() for p in self.skipped],
                "notes": self.notes}


# ---------------------------------------------------------------- reading source files
def read_image(path: Path, *, depth16: bool = False) -> np.ndarray:
    """Decode a PNG / JPEG with OpenCV. Colour: (H, W, 3) uint8 RGB; `depth16`: (H, W) uint16.
    CuboidmapsError naming the file when it is missing, undecodable or of another kind."""
    if not path.is_file():
        raise CuboidmapsError(path, "", "file not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED if depth16 else cv2.IMREAD_COLOR)
    if img is None:
        raise CuboidmapsError(path, "", "cannot be decoded as an image")
    if depth16:
        if img.ndim != 2 or img.dtype != np.uint16:
            raise CuboidmapsError(path, "", f"expected a one-channel 16-bit depth image, got {img.dtype} "
                                            f"with shape {img.shape}")
        return img
    # IMREAD_COLOR always decodes to 8-bit BGR (a 16-bit PNG or a float TIFF included)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def srgb_to_linear(img: np.ndarray) -> np.ndarray:
    """8-bit sRGB-encoded values -> linear light in [0, 1] (IEC 61966-2-1 decoding).

    img: (...,) uint8. Returns float32 of the same shape; 255 -> 1.0, so anything brighter than
    the display's white (a lamp, a window) is clipped at 1.0: LDR."""
    c = np.asarray(img, dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return lin.astype(np.float32)


def read_ldr_rgb(path: Path) -> np.ndarray:
    """An 8-bit sRGB panorama as (H, W, 3) float32 linear RGB in [0, 1]."""
    return srgb_to_linear(read_image(path))


def read_text_numbers(path: Path, count: int) -> np.ndarray:
    """The first `count` whitespace-separated numbers of a text file, float64; CuboidmapsError
    naming the file when it is missing or holds fewer / non-numeric values."""
    if not path.is_file():
        raise CuboidmapsError(path, "", "file not found")
    words = path.read_text(encoding="utf-8", errors="replace").split()
    try:
        vals = [float(w) for w in words[:count]]
    except ValueError:
        raise CuboidmapsError(path, "", f"expected {count} numbers, got {' '.join(words[:count])!r}") from None
    if len(vals) < count or not all(math.isfinite(v) for v in vals):
        raise CuboidmapsError(path, "", f"expected {count} finite numbers, got {len(vals)}")
    return np.asarray(vals, dtype=np.float64)


# ---------------------------------------------------------------- derived depth
def prism_depth(camera_to_world, height: int, width: int, polygon, floor_z: float,
                ceiling_z: float) -> np.ndarray:
    """Depth panorama of a camera inside a room given only by its layout: the vertical prism
    over `polygon` ((N, 2) or closed (N + 1, 2), world metres) from floor_z to ceiling_z.

    Each pixel's ray (conventions.equirect_directions, rotated by the pose) is cut with every
    wall (2D ray-segment intersection on the plan) and with the floor and ceiling planes; the
    nearest hit is the distance along the ray in metres. Returns (H, W) float32; inf where a ray
    meets nothing (a camera outside its layout)."""
    m = np.asarray(camera_to_world, dtype=np.float64)
    d = cv.rotate(cv.equirect_directions(height, width, dtype=np.float64), m[:3, :3])
    return _prism_hits(m[:3, 3], d, polygon, floor_z, ceiling_z, 0.0).astype(np.float32)


def _prism_hits(o, d, polygon, floor_z: float, ceiling_z: float, t_min) -> np.ndarray:
    """Distance (float64, shape d.shape[:-1]) along rays o + t d (d unit, (..., 3)) to the
    first wall, floor or ceiling of a prism beyond t_min (scalar or per ray), the ray being
    inside the prism from t_min on; inf when no wall is met."""
    poly = np.asarray(polygon, dtype=np.float64)
    if len(poly) > 1 and np.allclose(poly[0], poly[-1]):
        poly = poly[:-1]
    hx, hy, hz = d[..., 0], d[..., 1], d[..., 2]
    t_min = np.broadcast_to(np.asarray(t_min, dtype=np.float64), hx.shape)
    best = np.full(hx.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(len(poly)):
            a, b = poly[k], poly[(k + 1) % len(poly)]
            ex, ey = b[0] - a[0], b[1] - a[1]
            ax, ay = a[0] - o[0], a[1] - o[1]
            den = hx * ey - hy * ex  # cross(h, e)
            t = (ax * ey - ay * ex) / den  # cross(a - o, e) / cross(h, e)
            s = (ax * hy - ay * hx) / den  # cross(a - o, h) / cross(h, e)
            ok = (np.abs(den) > 1e-12) & (t > t_min + 1e-9) & (s >= 0.0) & (s <= 1.0)
            best = np.where(ok & (t < best), t, best)
        t_ceiling = np.where(hz > 1e-12, (ceiling_z - o[2]) / hz, np.inf)
        t_floor = np.where(hz < -1e-12, (floor_z - o[2]) / hz, np.inf)
    t_flat = np.where(t_ceiling > t_min, t_ceiling, np.inf)
    t_flat = np.minimum(t_flat, np.where(t_floor > t_min, t_floor, np.inf))
    # the floor / ceiling is met only inside the prism: it is nearer than the wall the ray reaches
    return np.minimum(best, np.where(np.isfinite(best), t_flat, np.inf))


def layout_depth(camera_to_world, height: int, width: int, room, rooms: dict, passageways) -> np.ndarray:
    """Depth derived from a floor's layout: `prism_depth` in the camera's `room` (schema.Room),
    and where a ray leaves it through a passageway's opening (schema.Passageway: within its
    segment, half its thickness + 2 cm of its line, between bottom_z and top_z) it goes on
    through the wall into the neighbour (`rooms`: id -> schema.Room) to that room's first wall,
    floor or ceiling (one passageway deep). Returns (H, W) float32 metres."""
    m = np.asarray(camera_to_world, dtype=np.float64)
    d = cv.rotate(cv.equirect_directions(height, width, dtype=np.float64), m[:3, :3])
    o = m[:3, 3]
    t = _prism_hits(o, d, room.vertices, room.floor_z, room.ceiling_z, 0.0)
    out = t.copy()
    p = o + d * np.where(np.isfinite(t), t, 0.0)[..., None]
    for pw in passageways:
        if room.id not in pw.rooms:
            continue
        other = rooms.get(pw.rooms[1] if pw.rooms[0] == room.id else pw.rooms[0])
        if other is None:
            continue
        a, b = np.asarray(pw.segment[0], dtype=np.float64), np.asarray(pw.segment[1], dtype=np.float64)
        L = float(np.hypot(*(b - a)))
        u = (b - a) / L
        n = np.array([-u[1], u[0]])
        rel = p[..., :2] - a
        along, across = rel @ u, rel @ n
        half = pw.thickness / 2 + schema.WALL_TOLERANCE_M
        through = (np.isfinite(t) & (along >= 0) & (along <= L) & (np.abs(across) <= half)
                   & (p[..., 2] >= pw.bottom_z) & (p[..., 2] <= pw.top_z))
        if not through.any():
            continue
        # skip the wall's thickness: the ray goes on from where it leaves the opening's far side
        cos_n = np.abs(d[through][:, :2] @ n)
        t_far = t[through] + (pw.thickness + 2 * schema.WALL_TOLERANCE_M) / np.maximum(cos_n, 0.05)
        out[through] = _prism_hits(o, d[through], other.vertices, other.floor_z, other.ceiling_z, t_far)
    return out.astype(np.float32)


# ---------------------------------------------------------------- doors and windows on walls
@dataclass(frozen=True)
class WallHit:
    """A room wall that a plan segment runs along: `offset` metres from the segment along its
    left normal, the edge index and the room id."""

    room: str
    offset: float
    edge: int


def walls_along(segment, rooms) -> list[WallHit]:
    """For every room (schema.Room) with a wall parallel to `segment` ((2, 2) metres) within
    MAX_WALL_OFFSET_M whose extent covers the segment (5 cm tolerance), its nearest such wall;
    sorted by |offset|."""
    p0, p1 = np.asarray(segment[0], dtype=np.float64), np.asarray(segment[1], dtype=np.float64)
    t = p1 - p0
    L = float(np.hypot(*t))
    if L < 1e-6:
        return []
    t /= L
    n = np.array([-t[1], t[0]])
    hits = []
    for room in rooms:
        v = room.vertices
        best = None
        for k in range(len(v)):
            a, b = v[k], v[(k + 1) % len(v)]
            e = b - a
            le = float(np.hypot(*e))
            if le < 1e-9 or abs(float(t[0] * e[1] - t[1] * e[0])) / le > PARALLEL_SINE:
                continue
            off = float((a - p0) @ n)
            u = e / le
            s = sorted((float((p0 - a) @ u), float((p1 - a) @ u)))
            if abs(off) <= MAX_WALL_OFFSET_M and s[0] >= -0.05 and s[1] <= le + 0.05:
                if best is None or abs(off) < abs(best.offset):
                    best = WallHit(room.id, off, k)
        if best is not None:
            hits.append(best)
    return sorted(hits, key=lambda h: (abs(h.offset), h.room))


def place_passageway(segment, rooms):
    """Put a door / opening of the plan on the centre line of the wall two rooms share.

    segment: (2, 2) metres, anywhere across the wall's thickness. Returns (segment on the centre
    line, thickness metres, (room a, room b)) or (None, why) when fewer than two rooms have a
    wall along it (a door to the outside, or a room that was not converted)."""
    hits = walls_along(segment, rooms)
    if len(hits) < 2:
        return None, (f"lies on a wall of {len(hits)} converted room(s) "
                      f"({', '.join(h.room for h in hits) or 'none'}); a passageway joins two rooms")
    a = hits[0]
    b = next((h for h in hits[1:] if abs(h.offset - a.offset) <= MAX_WALL_OFFSET_M), None)
    if b is None:
        return None, "the rooms on either side are farther apart than a wall is thick"
    seg = _shift(segment, (a.offset + b.offset) / 2)
    thickness = abs(a.offset - b.offset)
    return (seg, round(thickness, 6), (a.room, b.room)), None


def place_window(segment, rooms):
    """Put a window on the nearest wall of the room it belongs to: (segment, room id) or
    (None, why)."""
    hits = walls_along(segment, rooms)
    if not hits:
        return None, "lies on no wall of a converted room"
    return (_shift(segment, hits[0].offset), hits[0].room), None


def _shift(segment, offset: float):
    p0, p1 = np.asarray(segment[0], dtype=np.float64), np.asarray(segment[1], dtype=np.float64)
    t = (p1 - p0) / float(np.hypot(*(p1 - p0)))
    n = np.array([-t[1], t[0]]) * offset
    return [_r(p0 + n), _r(p1 + n)]


def _r(p) -> list[float]:
    """A plan point rounded to 0.1 mm, so the same source gives the same bytes."""
    return [round(float(p[0]), 4), round(float(p[1]), 4)]


def rounded_polygon(vertices) -> list[list[float]]:
    """(N, 2) vertices -> a closed ring (last = first) rounded to 0.1 mm."""
    pts = [_r(p) for p in vertices]
    if pts[0] != pts[-1]:
        pts.append(list(pts[0]))
    return pts


def segment_extent(points, axis_hint=None):
    """The plan segment a door's / window's corner points span: along their principal axis
    (or `axis_hint`), through their centroid. points: (K, 2) metres. Returns (2, 2)."""
    p = np.asarray(points, dtype=np.float64)
    c = p.mean(axis=0)
    if axis_hint is None:
        w, vecs = np.linalg.eigh(np.cov((p - c).T) if len(p) > 2 else np.outer(p[1] - p[0], p[1] - p[0]))
        t = vecs[:, int(np.argmax(w))]
    else:
        t = np.asarray(axis_hint, dtype=np.float64)
        t = t / np.hypot(*t)
    s = (p - c) @ t
    return np.stack([c + t * s.min(), c + t * s.max()])


# ---------------------------------------------------------------- writing
def start_dataset(out: Path, meta: dict) -> None:
    """Create the dataset folder with dataset.json, or check an existing one is the same
    conversion (same source and options): a rerun resumes, other options are refused."""
    dj = out / schema.DATASET_JSON
    if dj.exists():
        prev, probs = schema.read_json(dj)
        if probs:
            raise CuboidmapsError.from_problems(probs)
        if prev != meta:
            raise UsageError(dj, "converter", "the folder holds another dataset or a conversion with other "
                                              "options; choose a new --out folder")
        return
    if out.exists() and any(out.iterdir()):
        raise UsageError(out, "--out", "folder exists and is not empty (and holds no dataset.json)")
    _, probs = schema.parse_dataset_meta(meta, str(dj))
    if probs:  # a converter bug: never write a dataset.json that validate would refuse
        raise CuboidmapsError.from_problems(probs)
    schema.write_json(dj, meta)


def dataset_meta(name: str, source: str, *, depth_source: str, options: dict, ldr: bool = True) -> dict:
    """dataset.json of a converted dataset: relative thresholds (no absolute scale), the LDR
    and depth flags, and the converter's name and options (its identity)."""
    return {"format_version": cv.FORMAT_VERSION, "name": name, "source": source, "units": cv.UNITS,
            "hdr_scale": 1.0, "thresholds": dict(RELATIVE_PROFILE.__dict__),
            schema.LDR_FIELD: ldr, schema.DEPTH_SOURCE_FIELD: depth_source,
            "converter": {"name": f"cuboidmaps convert {source}", "version": 1, "options": options}}


def begin(out: Path, source: str, *, depth_source: str, options: dict, notes: list[str],
          ldr: bool = True) -> Report:
    """Start (or resume) a conversion into `out`: dataset.json (start_dataset) and the report
    with the source's standing notes."""
    meta = dataset_meta(out.name, source, depth_source=depth_source, options=options, ldr=ldr)
    start_dataset(out, meta)
    report = Report(source=source)
    for n in notes:
        report.note(n)
    return report


def home_done(out: Path, home_id: str) -> bool:
    return (out / schema.HOMES_DIR / home_id / schema.HOME_JSON).is_file()


def write_home(out: Path, home: dict, panoramas: dict) -> None:
    """Write one home: home.json and panos/<id>/{rgb.exr, depth.exr, pose.json}.

    home: home.json content (checked with schema.parse_home first: a converter never writes a
    home that validate would refuse); panoramas: {id: (rgb (H, W, 3) float32, depth (H, W)
    float32 metres, camera_to_world (4, 4))}. Written under homes/.<id>.tmp, then renamed."""
    hid = home["home_id"]
    final = out / schema.HOMES_DIR / hid
    # named by the file it would be (under --out as the user typed it, like every other path the
    # converters report), though it is never written
    _, probs = schema.parse_home(home, str(final / schema.HOME_JSON))
    if probs:
        raise CuboidmapsError.from_problems(probs)
    tmp = out / schema.HOMES_DIR / f".{hid}.{os.getpid()}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        for pid, (rgb, depth, pose) in panoramas.items():
            pd = tmp / schema.PANOS_DIR / pid
            # LDR values are <= 1: half keeps 11 bits, more than the 8 the source had
            hdrio.write_rgb(pd / schema.RGB_EXR, rgb, half=bool(np.nanmax(rgb) <= cv.HALF_MAX))
            hdrio.write_depth(pd / schema.DEPTH_EXR, depth)
            schema.write_json(pd / schema.POSE_JSON, schema.pose_json(np.round(pose, 9)))
        schema.write_json(tmp / schema.HOME_JSON, home)
        if final.exists():
            shutil.rmtree(final)
        durable.replace(tmp, final)  # the folder and its files are on disk before and after the rename
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_source_json(path: Path, what: str):
    """Decode a source's annotation file; CuboidmapsError naming it (and `what` it holds) when
    it is missing or not JSON."""
    if not path.is_file():
        raise CuboidmapsError(path, "", f"file not found ({what})")
    data, probs = schema.read_json(path)
    if probs:
        raise CuboidmapsError.from_problems(probs)
    return data


def convert_all(items: list[Path], out: Path, report: Report, convert_one, *, progress: bool) -> dict:
    """The loop every converter runs: each source folder (home id = its name) is converted by
    `convert_one(folder, home_id) -> (home.json dict, panoramas)` and written, or kept from an
    earlier run, or skipped with its problems in the report. Returns the written report."""
    for folder in tqdm(items, desc=report.source, unit="home", disable=not progress, file=sys.stderr):
        hid = folder.name
        if home_done(out, hid):
            report.resumed.append(hid)
            continue
        try:
            home, panos = convert_one(folder, hid)
            write_home(out, home, panos)
        except CuboidmapsError as e:
            for p in e.problems:
                report.skip(p.path, p.field, f"{p.message} (home {hid} skipped)")
            continue
        report.homes.append(hid)
        report.panoramas += len(panos)
    return write_report(out, report)


def write_report(out: Path, report: Report) -> dict:
    rep = report.to_json()
    schema.write_json(out / REPORT_JSON, rep)
    return rep


def rotation_pose(rotation, position) -> np.ndarray:
    """camera_to_world (4, 4) from a 3x3 rotation (panorama frame -> world) and a position."""
    m = np.eye(4)
    m[:3, :3] = np.asarray(rotation, dtype=np.float64)
    m[:3, 3] = np.asarray(position, dtype=np.float64)
    why = cv.check_rigid(m)
    if why:
        raise ValueError(f"not a rigid pose: {why}")
    return m
