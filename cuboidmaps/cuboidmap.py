"""Cuboid maps (thesis §3.4): a room as an emitting box, rendered to an environment map anywhere.

A `CuboidMap` is a gravity-aligned box placed in the world (centre, yaw about z, width x depth x
height in metres) whose six inward-facing faces emit a constant ambient RGB each, with lights as
rectangles on the faces emitting their own RGB strength. `render_envmap` (cuboidmaps.cuboid_render)
turns it into an equirect environment map (H, W, 3) float32 at any 3D point; `blend_envmaps`
(cuboidmaps.cuboid_blend) mixes maps by the thesis's inverse-distance weights. This module holds
the representation (numbers, validation, JSON) and re-exports both. docs/cuboidmaps.md is the
prose version; this docstring is the short one.

Frames
    World: z up, metres (cuboidmaps.conventions). Cuboid-local frame: origin at the box centre,
    x along the width, y along the depth, z up; world = R_z(yaw) @ local + centre. Half extents
    (a, b, c) = (width, depth, height) / 2. Faces use `conventions.FACE_NAMES` in this local
    frame: floor (-z), ceiling (+z), wall_xmin (-x), wall_xmax (+x), wall_ymin (-y), wall_ymax (+y).

Face coordinates
    A point on a face has coordinates (s, t) in metres from the face centre along the two local
    axes in the face's plane, in (x, y, z) order: floor / ceiling (s, t) = (x, y); wall_xmin /
    wall_xmax (y, z); wall_ymin / wall_ymax (x, z). A light is an axis-aligned rectangle in face
    coordinates: `center` (s, t) and full `extent` (ws, wt), metres.

Viewer-relative faces
    The thesis names the walls front / back / left / right relative to a viewer who looks into
    the space through its passageway along a horizontal `view_dir` (world): back is the wall
    whose outward normal is nearest to view_dir (the far wall seen through the door), front the
    opposite one (it holds the passageway), left / right the walls to the viewer's left / right.
    `viewer_face_map`. A cuboid built from a view (`from_labels`, and through it
    `labeling.classes_to_cuboid.cuboid_from_classes`) has local +y = view_dir, so front = wall_ymin, back = wall_ymax, left = wall_xmin, right = wall_xmax; width
    is the extent across the view, depth the extent along it.

Rendering
    Pixel values are box-filtered over the pixel (area coverage in pixel coordinates): face
    boundaries and light edges are anti-aliased analytically (no supersampling), so the map
    changes continuously as the point moves; where lights overlap, the later one is seen. Points outside the box, or closer than `margin` to a
    face, are moved to the nearest point of the box shrunk by the margin (`CuboidMap.clamp_point`).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from typing import Any, Iterable, Mapping

import numpy as np

from . import conventions as cv
from .errors import CuboidmapsError, Problem
from .schema import _Reader, load_with, write_json

#: JSON `format` tag and version of the cuboid-map file (docs/cuboidmaps.md).
CUBOIDMAP_FORMAT = "cuboidmap"
CUBOIDMAP_VERSION = 1
#: Thesis §3.4.1: the dataset's mean light aspect ratio (horizontal / vertical extent).
THESIS_LIGHT_ASPECT = 1.14
#: Points closer than this (metres) to a face are moved inward (see `CuboidMap.clamp_point`).
DEFAULT_MARGIN_M = 0.01
#: The margin is never below this (metres): on a face itself the map is singular.
MIN_MARGIN_M = 1e-6
#: Lights may overhang their face by this much (metres, rounding) and still count as on it.
FACE_TOLERANCE_M = 1e-6
#: Largest magnitude a field may hold: maps are float32, so a value finite in float64 but
#: beyond float32 (e.g. a strength of 1e39) would render as inf / NaN.
FLOAT32_MAX = float(np.finfo(np.float32).max)

#: Face -> (normal axis, outward sign) in the cuboid-local frame.
FACE_NORMAL = {"floor": (2, -1), "ceiling": (2, 1), "wall_xmin": (0, -1), "wall_xmax": (0, 1),
               "wall_ymin": (1, -1), "wall_ymax": (1, 1)}
#: Face -> (s axis, t axis): the two in-plane local axes in (x, y, z) order.
FACE_AXES = {f: tuple(k for k in range(3) if k != n) for f, (n, _) in FACE_NORMAL.items()}
#: geometry.ray_box exit_axis (0..5 = -x, +x, -y, +y, -z, +z) -> index into FACE_NAMES.
EXIT_AXIS_TO_FACE = np.array([2, 3, 4, 5, 0, 1], dtype=np.int64)
#: Walls in counter-clockwise order of their outward normals (azimuth 0, pi/2, pi, 3 pi/2).
_WALLS_CCW = ("wall_xmax", "wall_ymax", "wall_xmin", "wall_ymin")



# ---------------------------------------------------------------- the representation
@dataclass(frozen=True)
class Light:
    """A rectangle on a face of the cuboid emitting `strength` (linear RGB, >= 0).

    face: one of FACE_NAMES (cuboid-local); center: (s, t) metres from the face centre; extent:
    (ws, wt) full sizes in metres, > 0, the whole rectangle on the face.
    """

    face: str
    center: tuple[float, float]
    extent: tuple[float, float]
    strength: tuple[float, float, float]

    def to_json(self) -> dict:
        return {"face": self.face, "center": list(self.center), "extent": list(self.extent),
                "strength": list(self.strength)}


@dataclass(frozen=True)
class CuboidMap:
    """A gravity-aligned emitting box (see module docstring).

    centre: (3,) world metres, the box's centre (not its floor); yaw: radians, rotation about z
    from the local frame to the world; size: (width, depth, height) metres, each > 0 and finite;
    ambient: {face: (r, g, b)} for all six FACE_NAMES, linear, >= 0; lights: Light tuple, drawn
    over the ambient in order (a later light covers an earlier one); view_dir: the horizontal
    world direction (2,) the viewer looks into the space along, or None (needed only for the
    viewer-relative names). Construction validates and raises CuboidmapsError naming the field.
    """

    centre: tuple[float, float, float]
    yaw: float
    size: tuple[float, float, float]
    ambient: Mapping[str, tuple[float, float, float]]
    lights: tuple[Light, ...] = ()
    view_dir: tuple[float, float] | None = None

    def __post_init__(self):
        c = _Checker("")
        _check_fields(self, c)
        c.raise_if_any()
        object.__setattr__(self, "centre", tuple(float(x) for x in self.centre))
        object.__setattr__(self, "yaw", float(self.yaw))
        object.__setattr__(self, "size", tuple(float(x) for x in self.size))
        object.__setattr__(self, "ambient", {f: tuple(float(x) for x in _rgb(self.ambient[f])) for f in cv.FACE_NAMES})
        object.__setattr__(self, "lights", tuple(self.lights))
        if self.view_dir is not None:
            v = np.asarray(self.view_dir, dtype=np.float64)[:2]
            v = v / np.linalg.norm(v)
            object.__setattr__(self, "view_dir", (float(v[0]), float(v[1])))

    # -------------------------------------------------- geometry
    @property
    def half(self) -> np.ndarray:
        """(3,) float64 half extents (a, b, c) metres along local x, y, z."""
        return np.asarray(self.size, dtype=np.float64) / 2.0

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) float64 local -> world rotation R_z(yaw)."""
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])

    @property
    def cuboid_to_world(self) -> np.ndarray:
        """(4, 4) float64 rigid transform local -> world."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.centre
        return m

    def to_local(self, points) -> np.ndarray:
        """World points (..., 3) -> cuboid-local (..., 3) float64."""
        p = np.asarray(points, dtype=np.float64) - np.asarray(self.centre)
        return p @ self.rotation  # (R^T p^T)^T

    def to_world(self, points) -> np.ndarray:
        """Cuboid-local points (..., 3) -> world (..., 3) float64."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + np.asarray(self.centre)

    def face_extent(self, face: str) -> tuple[float, float]:
        """(Ls, Lt) metres: the face's full size along its s and t axes."""
        s, t = FACE_AXES[_face(face)]
        return float(self.size[s]), float(self.size[t])

    def contains(self, point, margin: float = 0.0) -> bool:
        """True if the world point is inside the box shrunk by `margin` metres (boundary included)."""
        p = self.to_local(_check_point(point))
        return bool(np.all(np.abs(p) <= self.half - margin))

    def clamp_point(self, point, margin: float = DEFAULT_MARGIN_M) -> np.ndarray:
        """The point a map is rendered from: the nearest point (world, (3,) float64) of the box
        shrunk by m = min(max(margin, MIN_MARGIN_M), 0.25 * the smallest half extent) on every
        side (the cap keeps the point strictly inside however small the box).

        A cuboid map models a space seen from inside; a point outside it (or on a face, where
        the map is singular) sees it from the nearest point that is inside. Raises
        CuboidmapsError for a point that is not 3 finite numbers.
        """
        p = self.to_local(_check_point(point))
        lim = self.half - _effective_margin(self.half, margin)
        return self.to_world(np.clip(p, -lim, lim))

    # -------------------------------------------------- viewer-relative faces
    def viewer_faces(self, view_dir=None) -> dict[str, str]:
        """{viewer face name: FACE_NAMES name} for a viewer looking along `view_dir` (world,
        horizontal (2,) or (3,); default the cuboid's own view_dir). floor and ceiling map to
        themselves. See `viewer_face_map`."""
        v = self.view_dir if view_dir is None else view_dir
        if v is None:
            raise CuboidmapsError(None, "view_dir", "this cuboid has no view_dir; pass one to name "
                                                    "front / back / left / right")
        return viewer_face_map(self.yaw, v)

    def face_of(self, name: str, view_dir=None) -> str:
        """FACE_NAMES name of `name`, which is a FACE_NAMES name or a viewer-relative one."""
        if name in cv.FACE_NAMES:
            return name
        if name in cv.VIEWER_FACE_NAMES:
            return self.viewer_faces(view_dir)[name]
        raise CuboidmapsError(None, "face", f"unknown face {name!r}; expected one of "
                                            f"{', '.join(cv.FACE_NAMES + cv.VIEWER_FACE_NAMES[2:])}")

    # -------------------------------------------------- rendering
    def envmap(self, point, width: int = 256, *, yaw: float = 0.0, margin: float = DEFAULT_MARGIN_M) -> np.ndarray:
        """`render_envmap` at height = width // 2: (width // 2, width, 3) float32."""
        from .cuboid_render import render_envmap

        return render_envmap(self, point, width // 2, width, yaw=yaw, margin=margin)

    # -------------------------------------------------- JSON
    def to_json(self) -> dict:
        """The documented JSON form (docs/cuboidmaps.md); `from_json` reads it back exactly."""
        return {
            "format": CUBOIDMAP_FORMAT, "version": CUBOIDMAP_VERSION,
            "pose": {"centre": list(self.centre), "yaw": self.yaw},
            "size": {"width": self.size[0], "depth": self.size[1], "height": self.size[2]},
            "ambient": {f: list(self.ambient[f]) for f in cv.FACE_NAMES},
            "lights": [lt.to_json() for lt in self.lights],
            "view_dir": None if self.view_dir is None else list(self.view_dir),
        }

    @classmethod
    def from_json(cls, v: Any, path: str | os.PathLike = "") -> "CuboidMap":
        """Parse the JSON form, collecting every problem (field named, e.g. `size.width`,
        `lights[1].center`) into one CuboidmapsError."""
        return _parse_json(v, str(path))

    def save(self, path: str | os.PathLike):
        """Write the JSON form atomically; returns the path."""
        return write_json(path, self.to_json())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "CuboidMap":
        """Read a cuboid-map JSON file (schema.load_with: decode, then `from_json`); raises
        CuboidmapsError naming the file and every bad field."""
        return load_with(path, _parse_json_problems)

    # -------------------------------------------------- constructors
    @classmethod
    def from_labels(cls, labels: Mapping, *, view_dir, anchor=None, centre=None) -> "CuboidMap":
        """A cuboid from continuous labels.

        labels: {"width", "depth", "height": metres; "ambient": {face: value or [r, g, b]}
        (all six faces); "lights": [{"face", "strength": value or [r, g, b], "size": area
        fraction of the face in (0, 1], "aspect": horizontal / vertical (default 1.14),
        "center": [h, v] in [0, 1]^2 (default [0.5, 0.5])}]}. Faces are viewer-relative
        (floor, ceiling, front, back, left, right) or FACE_NAMES.
        (`labeling.classes_to_cuboid.cuboid_from_classes` turns predicted classes into these.)
        Light centres use the viewer's view of the face: on a wall h runs from the viewer's
        left to right when facing that wall from inside and v from bottom to top; on the ceiling
        and floor h runs along the viewer's right and v along view_dir. A rectangle that would
        overhang its face is moved (the least distance) back onto it. Placement: `anchor`
        (world (3,), the base of the passageway on the front wall's floor line, thesis §3.4.1)
        or `centre` (world (3,), the box centre); view_dir (world, horizontal) the direction
        looked along.
        """
        c = _Checker("labels")
        if not isinstance(labels, Mapping):
            raise CuboidmapsError("labels", "", f"expected an object, got {type(labels).__name__}")
        w = c.number(labels.get("width"), "width", positive=True)
        d = c.number(labels.get("depth"), "depth", positive=True)
        h = c.number(labels.get("height"), "height", positive=True)
        v = c.floats(view_dir, "view_dir", (2, 3))
        if v is not None and math.hypot(v[0], v[1]) < 1e-9:
            c.bad("view_dir", f"must have a non-zero horizontal part, got {v}")
            v = None
        c.raise_if_any()
        v = np.array(v[:2]) / math.hypot(v[0], v[1])
        yaw = math.atan2(v[1], v[0]) - math.pi / 2  # local +y = view_dir
        size = (w, d, h)
        if (anchor is None) == (centre is None):
            raise CuboidmapsError("labels", "anchor", "pass exactly one of anchor (passageway base) or centre")
        if anchor is not None:
            a = c.floats(anchor, "anchor", (3,))
            c.raise_if_any()
            ctr = np.array(a) + np.array([v[0], v[1], 0.0]) * (d / 2) + np.array([0.0, 0.0, h / 2])
        else:
            ctr = np.array(c.floats(centre, "centre", (3,)) or (0.0, 0.0, 0.0))
            c.raise_if_any()
        mapping = viewer_face_map(yaw, v)

        def world_face(name, fld):
            if name in cv.FACE_NAMES:
                return name
            if name in mapping:
                return mapping[name]
            c.bad(fld, f"unknown face {name!r}; expected one of {', '.join(cv.VIEWER_FACE_NAMES)} or "
                       f"{', '.join(cv.FACE_NAMES)}")
            return None

        amb = labels.get("ambient")
        ambient = {}
        if not isinstance(amb, Mapping):
            c.bad("ambient", "expected an object {face: value or [r, g, b]} for all six faces")
            amb = {}
        for name, val in amb.items():
            f = world_face(name, f"ambient.{name}")
            rgb = c.rgb(val, f"ambient.{name}")
            if f is not None and rgb is not None:
                if f in ambient:
                    c.bad(f"ambient.{name}", f"face {f} given twice")
                ambient[f] = rgb
        missing = [f for f in cv.FACE_NAMES if f not in ambient]
        if missing and isinstance(labels.get("ambient"), Mapping):
            c.bad("ambient", f"missing faces: {', '.join(missing)}")
        lights = []
        raw = labels.get("lights") or []
        if not isinstance(raw, list):
            c.bad("lights", f"expected a list, got {type(raw).__name__}")
            raw = []
        half = np.asarray(size) / 2
        for i, lt in enumerate(raw):
            fld = f"lights[{i}]"
            if not isinstance(lt, Mapping):
                c.bad(fld, "expected an object")
                continue
            name = lt.get("face")
            f = world_face(name, f"{fld}.face") if isinstance(name, str) else None
            if not isinstance(name, str):
                c.bad(f"{fld}.face", f"expected a face name, got {name!r}")
            rgb = c.rgb(lt.get("strength"), f"{fld}.strength")
            frac = c.number(lt.get("size"), f"{fld}.size", positive=True)
            if frac is not None and frac > 1:
                c.bad(f"{fld}.size", f"area fraction of the face must be in (0, 1], got {frac}")
                frac = None
            aspect = c.number(lt.get("aspect", THESIS_LIGHT_ASPECT), f"{fld}.aspect", positive=True)
            hv = c.floats(lt.get("center", (0.5, 0.5)), f"{fld}.center", (2,))
            if hv is not None and not all(0 <= x <= 1 for x in hv):
                c.bad(f"{fld}.center", f"expected [h, v] in [0, 1], got {hv}")
                hv = None
            if None in (f, rgb, frac, aspect, hv):
                continue
            lights.append(_viewer_light(f, half, mapping, frac, aspect, hv, rgb))
        c.raise_if_any()
        return cls(centre=tuple(ctr), yaw=yaw, size=size, ambient=ambient, lights=tuple(lights),
                   view_dir=(float(v[0]), float(v[1])))

    @classmethod
    def constant(cls, centre, size, ambient, *, yaw: float = 0.0) -> "CuboidMap":
        """A box with one ambient value (scalar or RGB) on every face and no light."""
        rgb = _rgb(ambient)
        return cls(centre=tuple(centre), yaw=yaw, size=tuple(size), ambient={f: rgb for f in cv.FACE_NAMES})

    def with_lights(self, lights: Iterable[Light]) -> "CuboidMap":
        return replace(self, lights=tuple(lights))


def light_rectangle(fraction: float, aspect: float, face_h: float, face_v: float) -> tuple[float, float]:
    """(w, h) metres of a light covering `fraction` (0, 1] of a face face_h x face_v metres with
    w / h = aspect, clamped to fit: if h would exceed face_v then h = face_v and w = fraction *
    face_h (and symmetrically); the area fraction is always kept."""
    area = fraction * face_h * face_v
    w, h = math.sqrt(area * aspect), math.sqrt(area / aspect)
    if h > face_v:
        h, w = face_v, fraction * face_h
    elif w > face_h:
        w, h = face_h, fraction * face_v
    return min(w, face_h), min(h, face_v)


def viewer_face_map(cuboid_yaw: float, view_dir) -> dict[str, str]:
    """{viewer-relative name: FACE_NAMES name} for a cuboid at `cuboid_yaw` (radians) and a viewer
    looking along the horizontal world direction `view_dir` ((2,) or (3,), z ignored).

    back = the wall whose outward normal is nearest to view_dir; left / front / right the next
    walls counter-clockwise. A view exactly between two normals picks the one counter-clockwise
    of the bisector (atan2 angle rounded half up)."""
    v = np.asarray(view_dir, dtype=np.float64).ravel()
    if v.shape[0] < 2 or not np.all(np.isfinite(v)) or math.hypot(v[0], v[1]) < 1e-12:
        raise CuboidmapsError(None, "view_dir", f"expected a finite horizontal direction, got {v.tolist()}")
    ang = math.atan2(v[1], v[0]) - cuboid_yaw
    k = int(math.floor(ang / (math.pi / 2) + 0.5)) % 4
    names = ("back", "left", "front", "right")
    out = {names[i]: _WALLS_CCW[(k + i) % 4] for i in range(4)}
    out.update(floor="floor", ceiling="ceiling")
    return out


def _viewer_light(face: str, half: np.ndarray, mapping: dict, frac: float, aspect: float, hv, rgb) -> Light:
    """A Light from viewer-frame label values (see CuboidMap.from_labels)."""
    n, sgn = FACE_NORMAL[face]
    sa, ta = FACE_AXES[face]
    if n == 2:
        h_axis = _axis_vector(mapping["right"])
        v_axis = _axis_vector(mapping["back"])
    else:
        nrm = np.zeros(3)
        nrm[n] = sgn
        h_axis = np.array([nrm[1], -nrm[0], 0.0])  # the viewer's right when facing the wall
        v_axis = np.array([0.0, 0.0, 1.0])
    e_s, e_t = np.eye(3)[sa], np.eye(3)[ta]
    L = 2 * half
    h_len = float(np.abs(h_axis) @ L)
    v_len = float(np.abs(v_axis) @ L)
    w, h = light_rectangle(frac, aspect, h_len, v_len)
    # offset from the face centre along h / v, then kept on the face
    off = (hv[0] - 0.5) * h_len * h_axis + (hv[1] - 0.5) * v_len * v_axis
    ext3 = w * np.abs(h_axis) + h * np.abs(v_axis)
    es, et = float(ext3 @ e_s), float(ext3 @ e_t)
    cs = float(np.clip(off @ e_s, -(L[sa] - es) / 2, (L[sa] - es) / 2))
    ct = float(np.clip(off @ e_t, -(L[ta] - et) / 2, (L[ta] - et) / 2))
    return Light(face=face, center=(cs, ct), extent=(es, et), strength=tuple(rgb))


def _axis_vector(face: str) -> np.ndarray:
    n, sgn = FACE_NORMAL[face]
    v = np.zeros(3)
    v[n] = sgn
    return v


# ---------------------------------------------------------------- validation
class _Checker(_Reader):
    """The kernel's JSON field reader (`schema._Reader`: collects Problems (path, field,
    message) instead of raising) with the cuboid map's value kinds: numbers within float32
    range, lists of them, RGB values, classes by name or index."""

    def raise_if_any(self) -> None:
        if self.problems:
            raise CuboidmapsError.from_problems(self.problems)

    def number(self, v, fld, *, positive=False, nonneg=False):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            self.bad(fld, f"expected a number, got {_short(v)}")
            return None
        x = float(v)
        if not math.isfinite(x):
            self.bad(fld, f"must be finite, got {x}")
            return None
        if abs(x) > FLOAT32_MAX:
            self.bad(fld, f"{x:g} is beyond float32 range (|x| <= {FLOAT32_MAX:.4g}); maps are float32")
            return None
        if positive and x <= 0:
            self.bad(fld, f"must be > 0, got {x:g}")
            return None
        if nonneg and x < 0:
            self.bad(fld, f"must be >= 0, got {x:g}")
            return None
        return x

    def floats(self, v, fld, lengths, *, positive=False, nonneg=False):
        if isinstance(v, np.ndarray):
            v = v.tolist()
        if not isinstance(v, (list, tuple)) or (lengths is not None and len(v) not in lengths):
            want = "a list" if lengths is None else " or ".join(f"{n} numbers" for n in lengths)
            self.bad(fld, f"expected {want}, got {_short(v)}")
            return None
        out = []
        for i, x in enumerate(v):
            y = self.number(x, f"{fld}[{i}]", positive=positive, nonneg=nonneg)
            if y is None:
                return None
            out.append(y)
        return out

    def rgb(self, v, fld):
        """A value or [r, g, b], finite and >= 0 -> (r, g, b) floats."""
        if isinstance(v, (list, tuple, np.ndarray)):
            vals = self.floats(v, fld, (3,), nonneg=True)
            return None if vals is None else tuple(vals)
        x = self.number(v, fld, nonneg=True)
        return None if x is None else (x, x, x)


def _short(v) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _rgb(v) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=np.float64).ravel()
    if a.size == 1:
        return (float(a[0]),) * 3
    return tuple(float(x) for x in a[:3])


def _face(name: str) -> str:
    if name not in FACE_NORMAL:
        raise CuboidmapsError(None, "face", f"unknown face {name!r}; expected one of {', '.join(cv.FACE_NAMES)}")
    return name


def _check_fields(m: CuboidMap, c: _Checker) -> None:
    """Validate a CuboidMap's fields (used by the constructor and by from_json)."""
    c.floats(m.centre, "pose.centre", (3,))
    c.number(m.yaw, "pose.yaw")
    size = None
    if isinstance(m.size, (list, tuple, np.ndarray)) and len(m.size) == 3:
        size = []
        for k, name in enumerate(("width", "depth", "height")):
            size.append(c.number(m.size[k], f"size.{name}", positive=True))
        size = None if None in size else size
    else:
        c.bad("size", f"expected (width, depth, height), got {_short(m.size)}")
    if not isinstance(m.ambient, Mapping):
        c.bad("ambient", f"expected an object with all six faces, got {_short(m.ambient)}")
    else:
        for f in m.ambient:
            if f not in cv.FACE_NAMES:
                c.bad(f"ambient.{f}", f"unknown face; expected one of {', '.join(cv.FACE_NAMES)}")
        for f in cv.FACE_NAMES:
            if f not in m.ambient:
                c.bad(f"ambient.{f}", "missing")
            else:
                c.rgb(m.ambient[f], f"ambient.{f}")
    if m.view_dir is not None:
        v = c.floats(m.view_dir, "view_dir", (2, 3))
        if v is not None and math.hypot(v[0], v[1]) < 1e-12:
            c.bad("view_dir", f"must have a non-zero horizontal part, got {v}")
    for i, lt in enumerate(m.lights):
        fld = f"lights[{i}]"
        if not isinstance(lt, Light):
            c.bad(fld, f"expected a Light, got {type(lt).__name__}")
            continue
        if lt.face not in FACE_NORMAL:
            c.bad(f"{fld}.face", f"unknown face {lt.face!r}; expected one of {', '.join(cv.FACE_NAMES)}")
            continue
        ctr = c.floats(lt.center, f"{fld}.center", (2,))
        ext = c.floats(lt.extent, f"{fld}.extent", (2,), positive=True)
        rgb = c.floats(lt.strength, f"{fld}.strength", (3,), nonneg=True)
        del rgb
        if size is None or ctr is None or ext is None:
            continue
        sa, ta = FACE_AXES[lt.face]
        for k, (ax, nm) in enumerate(((sa, "s"), (ta, "t"))):
            lim = size[ax] / 2
            lo, hi = ctr[k] - ext[k] / 2, ctr[k] + ext[k] / 2
            if lo < -lim - FACE_TOLERANCE_M or hi > lim + FACE_TOLERANCE_M:
                c.bad(f"{fld}.center", f"rectangle spans {nm} in [{lo:.4g}, {hi:.4g}] m, outside its face "
                                       f"{lt.face} ([{-lim:.4g}, {lim:.4g}] m)")


def _parse_json_problems(v: Any, path: str) -> tuple[CuboidMap | None, list[Problem]]:
    """`schema.load_with`'s parser form of `_parse_json`: (map, []) or (None, problems)."""
    try:
        return _parse_json(v, path), []
    except CuboidmapsError as e:
        return None, list(e.problems)


def _parse_json(v: Any, path: str) -> CuboidMap:
    c = _Checker(path)
    if not isinstance(v, dict):
        raise CuboidmapsError(path, "", f"expected a cuboid-map object, got {type(v).__name__}")
    if v.get("format", CUBOIDMAP_FORMAT) != CUBOIDMAP_FORMAT:
        c.bad("format", f"expected {CUBOIDMAP_FORMAT!r}, got {_short(v.get('format'))}")
    if v.get("version", CUBOIDMAP_VERSION) != CUBOIDMAP_VERSION:
        c.bad("version", f"expected {CUBOIDMAP_VERSION}, got {_short(v.get('version'))}")
    pose = v.get("pose")
    centre, yaw = None, None
    if not isinstance(pose, dict):
        c.bad("pose", "expected {\"centre\": [x, y, z], \"yaw\": radians} or {\"cuboid_to_world\": 4x4}")
    elif "cuboid_to_world" in pose:
        try:
            m = np.asarray(pose["cuboid_to_world"], dtype=np.float64)
            why = cv.check_rigid(m)
        except (TypeError, ValueError):
            why = "expected a 4x4 matrix of numbers"
        if why is None and not np.allclose(m[2, :3], [0, 0, 1], atol=1e-6):
            why = "rotation must be about z only (a cuboid is gravity-aligned)"
        if why:
            c.bad("pose.cuboid_to_world", why)
        else:
            centre, yaw = tuple(m[:3, 3]), math.atan2(m[1, 0], m[0, 0])
    else:
        centre = c.floats(pose.get("centre"), "pose.centre", (3,))
        yaw = c.number(pose.get("yaw", 0.0), "pose.yaw")
    size = v.get("size")
    dims = None
    if not isinstance(size, dict):
        c.bad("size", "expected {\"width\", \"depth\", \"height\"} in metres")
    else:
        dims = [c.number(size.get(k), f"size.{k}", positive=True) for k in ("width", "depth", "height")]
        dims = None if None in dims else dims
    amb = v.get("ambient")
    ambient = {}
    if not isinstance(amb, dict):
        c.bad("ambient", "expected an object {face: [r, g, b]} for all six faces")
    else:
        for f, val in amb.items():
            if f not in cv.FACE_NAMES:
                c.bad(f"ambient.{f}", f"unknown face; expected one of {', '.join(cv.FACE_NAMES)}")
                continue
            rgb = c.rgb(val, f"ambient.{f}")
            if rgb is not None:
                ambient[f] = rgb
        for f in cv.FACE_NAMES:
            if f not in amb:
                c.bad(f"ambient.{f}", "missing")
    lights = []
    raw = v.get("lights", [])
    if not isinstance(raw, list):
        c.bad("lights", f"expected a list, got {_short(raw)}")
        raw = []
    for i, lt in enumerate(raw):
        fld = f"lights[{i}]"
        if not isinstance(lt, dict):
            c.bad(fld, "expected an object {face, center, extent, strength}")
            continue
        face = lt.get("face")
        if face not in FACE_NORMAL:
            c.bad(f"{fld}.face", f"unknown face {_short(face)}; expected one of {', '.join(cv.FACE_NAMES)}")
        ctr = c.floats(lt.get("center"), f"{fld}.center", (2,))
        ext = c.floats(lt.get("extent"), f"{fld}.extent", (2,), positive=True)
        rgb = c.rgb(lt.get("strength"), f"{fld}.strength")
        if face in FACE_NORMAL and None not in (ctr, ext, rgb):
            lights.append(Light(face=face, center=tuple(ctr), extent=tuple(ext), strength=tuple(rgb)))
    view = v.get("view_dir")
    if view is not None:
        view = c.floats(view, "view_dir", (2, 3))
    c.raise_if_any()
    try:  # field checks that need the whole object (lights on their faces), with this path
        return CuboidMap(centre=tuple(centre), yaw=yaw, size=tuple(dims), ambient=ambient, lights=tuple(lights),
                         view_dir=None if view is None else tuple(view[:2]))
    except CuboidmapsError as e:
        raise CuboidmapsError.from_problems([Problem(path, q.field, q.message) for q in e.problems]) from None


def _check_point(point) -> np.ndarray:
    try:
        p = np.asarray(point, dtype=np.float64)
    except (TypeError, ValueError):
        raise CuboidmapsError(None, "point", f"expected 3 numbers (x, y, z) metres, got {_short(point)}") from None
    if p.shape != (3,):
        raise CuboidmapsError(None, "point", f"expected 3 numbers (x, y, z) metres, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise CuboidmapsError(None, "point", f"must be finite, got {p.tolist()}")
    return p


def _effective_margin(half: np.ndarray, margin: float) -> float:
    if isinstance(margin, bool) or not isinstance(margin, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(margin) and margin >= 0):
        raise CuboidmapsError(None, "margin", f"must be a finite number >= 0, got {_short(margin)}")
    # a quarter of the smallest half extent caps it (the clamped point stays strictly inside
    # however small the box); the floor applies only where the box leaves room for it
    quarter = 0.25 * float(half.min())
    return min(max(float(margin), MIN_MARGIN_M), quarter)


def _check_size(height, width) -> None:
    for name, n in (("height", height), ("width", width)):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise CuboidmapsError(None, name, f"map {name} must be a positive integer, got {_short(n)}")


def _check_finite_map(m: np.ndarray, what: str) -> None:
    """Raise CuboidmapsError if a produced map holds NaN or inf: no caller ever gets (or writes)
    a non-finite map. Field validation keeps values within float32, so this is a last guard."""
    lo, hi = float(m.min()), float(m.max())  # two reductions; NaN propagates through both
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise CuboidmapsError(None, what, "the map would hold non-finite values (NaN or inf); refused")


# The renderers and blending live in their own modules (split by role); every public name stays
# importable from here, resolved on first use (PEP 562) so that either module may be imported
# first (they import the representation above).
_MOVED = {"render_envmap": "cuboid_render", "render_envmap_reference": "cuboid_render",
          "_face_pieces": "cuboid_render", "blend_weights": "cuboid_blend", "blend_envmaps": "cuboid_blend",
          "blend_at": "cuboid_blend"}


def __getattr__(name: str):
    mod = _MOVED.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"{__package__}.{mod}"), name)


__all__ = ["CUBOIDMAP_FORMAT", "CUBOIDMAP_VERSION", "THESIS_LIGHT_ASPECT", "DEFAULT_MARGIN_M", "MIN_MARGIN_M",
           "FACE_TOLERANCE_M", "FLOAT32_MAX", "FACE_NORMAL", "FACE_AXES", "EXIT_AXIS_TO_FACE",
           "Light", "CuboidMap", "light_rectangle", "viewer_face_map", "render_envmap", "render_envmap_reference",
           "blend_weights", "blend_envmaps", "blend_at"]
