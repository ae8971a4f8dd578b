"""Cuboid maps (thesis §3.4): a room as an emitting box, rendered to an environment map anywhere.

A `CuboidMap` is a gravity-aligned box placed in the world (centre, yaw about z, width x depth x
height in metres) whose six inward-facing faces emit a constant ambient RGB each, with lights as
rectangles on the faces emitting their own RGB strength. `render_envmap` turns it into an
equirect environment map (H, W, 3) float32 at any 3D point; `blend_envmaps` mixes maps by the
thesis's inverse-distance weights. docs/cuboidmaps.md is the prose version; this docstring is the
short one.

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
    `viewer_face_map`. A cuboid built from a view (`from_classes`, `from_labels`) has local +y =
    view_dir, so front = wall_ymin, back = wall_ymax, left = wall_xmin, right = wall_xmax; width
    is the extent across the view, depth the extent along it.

Rendering
    Pixel values are box-filtered over the pixel (area coverage in pixel coordinates): face
    boundaries and light edges are anti-aliased analytically (no supersampling), so the map
    changes continuously as the point moves. Points outside the box, or closer than `margin` to a
    face, are moved to the nearest point of the box shrunk by the margin (`CuboidMap.clamp_point`).
"""
from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass, replace
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from . import conventions as cv
from . import geometry
from .errors import CuboidmapsError, Problem
from .schema import read_json, write_json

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

SIZE_CLASSES = ("small", "medium", "large")
AMBIENT_CLASSES = ("dark", "intermediate", "bright")
STRENGTH_CLASSES = ("dark", "intermediate", "bright")
LIGHT_SIZE_CLASSES = ("small", "medium", "large")
_CLASS_ALIASES = {"intermed": "intermediate"}  # the thesis's own spelling
#: Faces that can hold a light in the thesis's classes (the floor never does).
LIGHT_FACES_VIEWER = ("ceiling", "front", "back", "left", "right")


# ---------------------------------------------------------------- bins (Table 3.1)
@dataclass(frozen=True)
class Bins:
    """Class -> value tables for `CuboidMap.from_classes` (thesis Table 3.1 by default).

    dimension: per size class (small, medium, large) the cuboid's (width, depth, height) metres.
        Table 3.1's row is OCR-damaged: "(2.5,.2) | (4.5.3) | (9,5)". The project reads each
        pair as (horizontal side, height) (docs/labels.md, the bins the labelling stage writes):
        small = 2.5 x 2.5 x 2 m, medium 4.5 x 4.5 x 3 m, large 9 x 9 x 5 m.
    ambient: per ambient class (dark, intermediate, bright), HDR units: 250, 1250, 3500.
    strength: per strength class, HDR units: 14000, 22000, 42500.
    wall_light_size / ceiling_light_size: per light size class, the light's area as a fraction
        of its face: walls 5 %, 50 %, 92.5 %; ceiling 2.5 %, 17.5 %, 50 %.
    light_aspect: horizontal / vertical extent of a light rectangle (1.14, §3.4.1).
    """

    dimension: tuple[tuple[float, float, float], ...] = ((2.5, 2.5, 2.0), (4.5, 4.5, 3.0), (9.0, 9.0, 5.0))
    ambient: tuple[float, ...] = (250.0, 1250.0, 3500.0)
    strength: tuple[float, ...] = (14000.0, 22000.0, 42500.0)
    wall_light_size: tuple[float, ...] = (0.05, 0.5, 0.925)
    ceiling_light_size: tuple[float, ...] = (0.025, 0.175, 0.5)
    light_aspect: float = THESIS_LIGHT_ASPECT

    def to_json(self) -> dict:
        return {"dimension": [list(d) for d in self.dimension], "ambient": list(self.ambient),
                "strength": list(self.strength), "wall_light_size": list(self.wall_light_size),
                "ceiling_light_size": list(self.ceiling_light_size), "light_aspect": self.light_aspect}

    @classmethod
    def from_json(cls, v: Any, path: str = "") -> "Bins":
        """Bins from a dict of the `to_json` form, or from the labelling stage's bins.json
        (docs/labels.md: {"parameters": {name: {"values": ...}}}, light sizes in percent);
        missing keys keep Table 3.1's values; raises CuboidmapsError naming the field for a bad
        one. A dimension is [side, height] (a square footprint) or [width, depth, height]."""
        if not isinstance(v, dict):
            raise CuboidmapsError(path, "", f"bins must be an object, got {type(v).__name__}")
        if isinstance(v.get("parameters"), dict):  # the labelling stage's bins.json
            prm = v["parameters"]

            def vals(name, per=1.0):
                e = prm.get(name)
                if not isinstance(e, dict) or "values" not in e:
                    return None
                x = e["values"]
                return x if per == 1.0 or not isinstance(x, list) else [
                    y / per if isinstance(y, (int, float)) and not isinstance(y, bool) else y for y in x]

            mine = {"dimension": vals("cuboid_dimension"), "ambient": vals("ambient"),
                    "strength": vals("light_strength"), "wall_light_size": vals("wall_light_size", 100.0),
                    "ceiling_light_size": vals("ceiling_light_size", 100.0)}
            v = {k: x for k, x in mine.items() if x is not None}
        c = _Checker(path)
        kw = {}
        if "dimension" in v:
            dims = []
            rows = v["dimension"]
            if not isinstance(rows, list) or not rows:
                c.bad("dimension", "expected a non-empty list of [width, depth(, height)] metres")
            else:
                for i, row in enumerate(rows):
                    vals = c.floats(row, f"dimension[{i}]", (2, 3), positive=True)
                    if vals is not None:
                        dims.append(tuple(vals) if len(vals) == 3 else (vals[0], vals[0], vals[1]))
                kw["dimension"] = tuple(dims)
        for key in ("ambient", "strength"):
            if key in v:
                vals = c.floats(v[key], key, None, nonneg=True)
                kw[key] = tuple(vals or ())
        for key in ("wall_light_size", "ceiling_light_size"):
            if key in v:
                vals = c.floats(v[key], key, None, positive=True)
                if vals is not None and any(x > 1 for x in vals):
                    c.bad(key, f"fractions of the face must be in (0, 1], got {vals}")
                kw[key] = tuple(vals or ())
        if "light_aspect" in v:
            a = c.number(v["light_aspect"], "light_aspect", positive=True)
            kw["light_aspect"] = a if a is not None else THESIS_LIGHT_ASPECT
        c.raise_if_any()
        return cls(**kw)


THESIS_BINS = Bins()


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
        v, probs = read_json(path)
        if probs:
            raise CuboidmapsError.from_problems(probs)
        return cls.from_json(v, path)

    # -------------------------------------------------- constructors
    @classmethod
    def from_classes(cls, classes: Mapping, *, view_dir, anchor=None, centre=None,
                     bins: Bins = THESIS_BINS) -> "CuboidMap":
        """A cuboid from predicted classes (the thesis model's heads) and bin values.

        classes: {"size": class, "ambient": {face: class} (all six), "light_presence":
        {face: bool}, "light_size": {face: class}, "light_strength": {face: class}}; faces are
        viewer-relative (floor, ceiling, front, back, left, right) or FACE_NAMES; a class is its
        name (size small / medium / large, ambient and strength dark / intermediate / bright,
        light size small / medium / large) or its index 0..2. A present light sits at its face's
        centre with area fraction = the size bin (ceiling or wall bins) and aspect
        bins.light_aspect (clamped to fit the face, area kept; see `light_rectangle`).
        Placement: `anchor` (world (3,), the base of the passageway on the front wall's floor
        line, thesis §3.4.1) or `centre` (world (3,), the box centre); view_dir (world,
        horizontal) the direction looked along. Raises CuboidmapsError naming the field.
        """
        c = _Checker("classes")
        if not isinstance(classes, Mapping):
            raise CuboidmapsError("classes", "", f"expected an object, got {type(classes).__name__}")
        k = c.cls(classes.get("size"), "size", SIZE_CLASSES, len(bins.dimension))
        dims = bins.dimension[k] if k is not None else (1.0, 1.0, 1.0)
        amb_cls = classes.get("ambient")
        ambient = {}
        if not isinstance(amb_cls, Mapping):
            c.bad("ambient", "expected an object {face: class} for all six faces")
            amb_cls = {}
        for name, val in amb_cls.items():
            a = c.cls(val, f"ambient.{name}", AMBIENT_CLASSES, len(bins.ambient))
            if a is not None:
                ambient[name] = bins.ambient[a]
        presence = classes.get("light_presence") or {}
        sizes = classes.get("light_size") or {}
        strengths = classes.get("light_strength") or {}
        lights = []
        for name, present in (presence.items() if isinstance(presence, Mapping) else []):
            if name not in LIGHT_FACES_VIEWER and name not in cv.FACE_NAMES[1:]:
                c.bad(f"light_presence.{name}", f"no light class for this face; expected one of "
                                                f"{', '.join(LIGHT_FACES_VIEWER)} (the floor holds none)")
                continue
            if isinstance(present, str):
                present = {"yes": True, "no": False, "true": True, "false": False}.get(present.lower(), present)
            if not isinstance(present, (bool, np.bool_)) and present not in (0, 1):
                c.bad(f"light_presence.{name}", f"expected true / false (or yes / no), got {present!r}")
                continue
            if not present:
                continue
            table = bins.ceiling_light_size if name == "ceiling" else bins.wall_light_size
            si = c.cls(sizes.get(name), f"light_size.{name}", LIGHT_SIZE_CLASSES, len(table))
            ti = c.cls(strengths.get(name), f"light_strength.{name}", STRENGTH_CLASSES, len(bins.strength))
            if si is not None and ti is not None:
                lights.append({"face": name, "size": table[si], "strength": bins.strength[ti],
                               "aspect": bins.light_aspect})
        c.raise_if_any()
        labels = {"width": dims[0], "depth": dims[1], "height": dims[2], "ambient": ambient, "lights": lights}
        return cls.from_labels(labels, view_dir=view_dir, anchor=anchor, centre=centre)

    @classmethod
    def from_labels(cls, labels: Mapping, *, view_dir, anchor=None, centre=None) -> "CuboidMap":
        """A cuboid from continuous labels.

        labels: {"width", "depth", "height": metres; "ambient": {face: value or [r, g, b]}
        (all six faces); "lights": [{"face", "strength": value or [r, g, b], "size": area
        fraction of the face in (0, 1], "aspect": horizontal / vertical (default 1.14),
        "center": [h, v] in [0, 1]^2 (default [0.5, 0.5])}]}. Faces as in `from_classes`.
        Light centres use the viewer's view of the face: on a wall h runs from the viewer's
        left to right when facing that wall from inside and v from bottom to top; on the ceiling
        and floor h runs along the viewer's right and v along view_dir. A rectangle that would
        overhang its face is moved (the least distance) back onto it. Placement as in
        `from_classes`.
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
class _Checker:
    """Collects Problems (path, field, message) for one CuboidmapsError."""

    def __init__(self, path: str):
        self.path = path
        self.problems: list[Problem] = []

    def bad(self, fld: str, msg: str) -> None:
        self.problems.append(Problem(self.path, fld, msg))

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

    def cls(self, v, fld, names, n):
        """A class given by name or index -> index in [0, n)."""
        if isinstance(v, str):
            key = _CLASS_ALIASES.get(v.lower(), v.lower())
            if key in names and names.index(key) < n:
                return names.index(key)
            self.bad(fld, f"unknown class {v!r}; expected one of {', '.join(names[:n])} or 0..{n - 1}")
            return None
        if isinstance(v, (int, np.integer)) and not isinstance(v, bool) and 0 <= int(v) < n:
            return int(v)
        self.bad(fld, f"expected a class name ({', '.join(names[:n])}) or index 0..{n - 1}, got {_short(v)}")
        return None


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


# ---------------------------------------------------------------- fast analytic rendering
@functools.lru_cache(maxsize=16)
def _columns(width: int):
    """Per-column panorama-frame azimuth of the pixel centres: (W,) float64, read-only."""
    phi = (0.5 - (np.arange(width) + 0.5) / width) * (2 * np.pi)
    phi.flags.writeable = False
    return phi


@functools.lru_cache(maxsize=16)
def _rows(height: int):
    """Per-row latitude trig of the pixel centres, float64 (H,) each, read-only:
    (theta, sin, cos, tan, row centre y = i + 0.5 as float32)."""
    th = (0.5 - (np.arange(height) + 0.5) / height) * np.pi
    out = (th, np.sin(th), np.cos(th), np.tan(th), (np.arange(height) + 0.5).astype(np.float32))
    for a in out:
        a.flags.writeable = False
    return out


def render_envmap(cmap: CuboidMap, point, height: int, width: int, *, yaw: float = 0.0,
                  margin: float = DEFAULT_MARGIN_M) -> np.ndarray:
    """The cuboid's environment map at a world point: (height, width, 3) float32, linear RGB.

    point: (3,) world metres; yaw: world azimuth (radians, counter-clockwise from +x) of the
    map's centre column, i.e. the map is the panorama of pose `pose_from_position_yaw(point,
    yaw)` (conventions). Each pixel is the box-filtered radiance over its area in pixel
    coordinates: the ambient of the face its rays leave the box through, lights composited over
    it in order. Edges are anti-aliased analytically, exact for an edge that is straight across
    the pixel: face boundaries by the box-filtered coverage of the boundary curve given its
    slope, wall corners by the exact azimuth overlap per column, light rectangles by the
    coverage of the pixel's footprint (a parallelogram in face coordinates, from the analytic
    derivatives of the hit point) per face axis. A point outside the box or within `margin`
    metres of a face is clamped (`CuboidMap.clamp_point`). Raises CuboidmapsError for a
    non-finite point or a bad size.
    """
    _check_size(height, width)
    if isinstance(yaw, bool) or not isinstance(yaw, (int, float, np.integer, np.floating)) or not math.isfinite(yaw):
        raise CuboidmapsError(None, "yaw", f"must be a finite number of radians, got {_short(yaw)}")
    P = _check_point(point)
    half = cmap.half
    lim = half - _effective_margin(half, margin)
    p = np.clip(cmap.to_local(P), -lim, lim)
    H, W = int(height), int(width)
    rot = float(yaw) - cmap.yaw  # local azimuth = panorama azimuth + rot
    psi = _columns(W) + rot
    ux, uy = np.cos(psi), np.sin(psi)
    amb = np.array([cmap.ambient[f] for f in cv.FACE_NAMES], dtype=np.float64)
    out = np.empty((H, 3 * W), dtype=np.float32)  # flat (H, W*3): contiguous loops, no 3-wide inner loops
    _draw_ambient(out, amb, p, half, psi, ux, uy, H, W)
    _corner_columns(out, amb, p, half, rot, H, W)
    exact: list = []
    for lt in _face_pieces(cmap):
        _draw_light(out, lt, p, half, rot, ux, uy, H, W, amb[cv.FACE_NAMES.index(lt.face)], exact)
    if exact:
        _apply_exact(out, exact, W)
    _check_finite_map(out, "envmap")
    return out.reshape(H, W, 3)


#: Smallest ratio of the footprint's short to long side used in the coverage formula (below it
#: the trapezoid is a box to within KMIN / 8 of coverage).
_KMIN = 1e-3


def _cdf(u, k, c1, inv2k):
    """P(X + k Y < u) for X, Y uniform on [-1/2, 1/2] (the box filter of a straight edge whose
    footprint is a parallelogram of sides 1 and k, 0 < k <= 1; c1 = (1 + k) / 2, inv2k =
    1 / (2 k)): float32 arrays broadcasting together. Piecewise quadratic, exact; u is consumed."""
    a = np.abs(u)
    q = np.subtract(c1, a, out=a)        # distance to the outer end of the ramp
    np.maximum(q, 0.0, out=q)
    m = np.minimum(q, k)
    q -= m
    m *= m
    m *= inv2k
    q += m                               # = 1 - F(|u|)
    np.subtract(np.float32(0.5), q, out=q)
    np.copysign(q, u, out=q)
    q += np.float32(0.5)
    return q


def _footprint(gx, gy):
    """(A, 1 / A, k, (1 + k) / 2, 1 / (2 k)) float32 for footprint sides gx, gy (>= 0, same
    units; consumed): A = max, k = min / max floored at _KMIN."""
    A = np.maximum(gx, gy)
    k = np.minimum(gx, gy, out=gx)
    np.maximum(A, np.float32(1e-30), out=A)
    k /= A
    np.maximum(k, np.float32(_KMIN), out=k)
    inv_a = np.divide(np.float32(1.0), A, out=gy)
    c1 = k * np.float32(0.5)
    c1 += np.float32(0.5)
    return A, inv_a, k, c1, np.float32(0.5) / k


def _interval_cov(e, hw, gx, gy):
    """Coverage in [0, 1] of |e| <= hw by a pixel whose footprint has sides gx, gy along the
    axis (e: the pixel centre's offset from the interval's centre; all float32, consumed):
    F((hw - e) / A) + F((hw + e) / A) - 1, one term when the footprint is narrower than hw."""
    A, inv_a, k, c1, inv2k = _footprint(gx, gy)
    a = np.abs(e)
    if float(A.max()) <= hw:  # then F((hw + |e|) / A) = 1: one edge at a time
        u = np.subtract(hw, a, out=a)
        u *= inv_a
        return _cdf(u, k, c1, inv2k)
    a *= inv_a
    h = hw * inv_a
    c = _cdf(h - a, k, c1, inv2k)
    c += _cdf(h + a, k, c1, inv2k)
    c -= np.float32(1.0)
    return np.maximum(c, 0.0, out=c)


def _draw_ambient(out, amb, p, half, psi, ux, uy, H, W) -> None:
    """The six faces' ambient into out (H, 3W) float32: per column a wall colour (corners
    mixed by azimuth overlap) between the ceiling and floor boundary curves."""
    a, b, c = (float(x) for x in half)
    px, py, pz = (float(x) for x in p)
    # horizontal distance r from p to the walls along each column's azimuth, and dr/dpsi
    sx = np.where(ux >= 0, a, -a) - px
    sy = np.where(uy >= 0, b, -b) - py
    rx = np.divide(sx, ux, out=np.full(W, np.inf), where=ux != 0)
    ry = np.divide(sy, uy, out=np.full(W, np.inf), where=uy != 0)
    on_x = rx <= ry
    r = np.where(on_x, rx, ry)
    t_x = np.divide(uy, ux, out=np.zeros(W), where=ux != 0)
    t_y = np.divide(ux, uy, out=np.zeros(W), where=uy != 0)
    dr = np.where(on_x, r * t_x, -r * t_y)
    wall = _wall_colours(a, b, px, py, psi, W, amb).astype(np.float32).reshape(-1)  # (3W,)
    ceil3 = np.tile(amb[1].astype(np.float32), W)
    floor3 = np.tile(amb[0].astype(np.float32), W)
    yrow = _rows(H)[4]
    bands = []
    for dz in (c - pz, -c - pz):  # ceiling boundary, floor boundary
        yb = H * (0.5 - np.arctan2(dz, r) / np.pi)  # row coordinate of the boundary per column
        slope = np.abs((2.0 * H / W) * dz * dr / (r * r + dz * dz))  # |d row / d column|
        A = np.maximum(slope, 1.0)
        half_w = 0.5 * (A + np.minimum(slope, 1.0))  # the footprint's half extent across the curve
        lo = _clip_row(math.floor(float((yb - half_w).min())) - 1, H)
        hi = _clip_row(math.ceil(float((yb + half_w).max())) + 1, H)
        k = np.maximum(np.minimum(slope, 1.0) / A, _KMIN).astype(np.float32)
        bands.append((yb.astype(np.float32), (1.0 / A).astype(np.float32), k, 0.5 + 0.5 * k,
                      (0.5 / k).astype(np.float32), lo, hi))
    c_lo, c_hi = bands[0][5:]
    f_lo, f_hi = bands[1][5:]

    def cover(band, i0, i1, sign):
        yb, ia, k, c1, ik = band[:5]
        u = (yb[None, :] - yrow[i0:i1, None]) if sign > 0 else (yrow[i0:i1, None] - yb[None, :])
        u *= ia
        return np.repeat(_cdf(u, k, c1, ik), 3, axis=1)

    # rows [0, c_lo) are all ceiling, [c_hi, f_lo) walls only, [f_hi, H) all floor
    top, bottom = min(c_lo, f_lo), max(c_hi, f_hi)
    out[:top] = ceil3
    out[bottom:] = floor3
    d_ceil, d_floor = ceil3 - wall, floor3 - wall
    if c_hi <= f_lo:
        if c_hi > top:
            np.multiply(cover(bands[0], top, c_hi, 1), d_ceil, out=out[top:c_hi])
            out[top:c_hi] += wall
        out[max(c_hi, top):min(f_lo, bottom)] = wall
        lo = max(f_lo, top)
        if bottom > lo:
            np.multiply(cover(bands[1], lo, bottom, -1), d_floor, out=out[lo:bottom])
            out[lo:bottom] += wall
    elif bottom > top:
        blk = out[top:bottom]
        np.multiply(cover(bands[0], top, bottom, 1), d_ceil, out=blk)
        blk += cover(bands[1], top, bottom, -1) * d_floor
        blk += wall


#: Walls of _WALLS_CCW: outward normal azimuth (local) and which half extent / point coordinate
#: give the distance from the point to the wall's plane.
_WALL_NORMAL_AZ = np.array([0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi])


def _ramp_integral(alpha, beta, xa, xb):
    """Integral over x in [xa, xb] of clip(alpha + beta x, 0, 1) (float64 arrays broadcasting):
    the area of a pixel row above a straight boundary over a range of the pixel's width."""
    flat = np.abs(beta) < 1e-9
    b = np.where(flat, 1.0, beta)
    z = np.stack([alpha + b * xb, alpha + b * xa])
    zc = np.clip(z, 0.0, 1.0)
    prim = 0.5 * zc * zc + np.maximum(z - 1.0, 0.0)  # an antiderivative of clip(z, 0, 1)
    slanted = (prim[0] - prim[1]) / b
    level = np.clip(alpha + beta * 0.5 * (xa + xb), 0.0, 1.0) * (xb - xa)
    return np.where(flat, level, slanted)


def _corner_columns(out, amb, p, half, rot, H, W) -> None:
    """Redraw the four pixel columns that hold a wall corner, exactly (out (H, 3W) float32):
    each column is split at the corner's azimuth into the two walls' parts; in each part the
    ceiling and floor boundaries are straight lines (value and slope at the part's middle) and
    a pixel takes ceiling x its area above the ceiling line + floor x its area below the floor
    line + that wall x the rest. `_draw_ambient` draws one boundary per column, which is wrong
    by up to the kink's area where the ceiling line bends at the corner."""
    a, b, c = (float(x) for x in half)
    px, py, pz = (float(x) for x in p)
    cx = np.array([a, a, -a, -a]) - px  # start corners of _WALLS_CCW, as in _wall_colours
    cy = np.array([-b, b, b, -b]) - py
    kap = np.arctan2(cy, cx)
    xpos = np.mod((0.5 - (kap - rot) / (2 * np.pi)) * W, W)
    cols = np.minimum(np.floor(xpos).astype(np.int64), W - 1)
    if len(set(cols.tolist())) < 4:  # two corners in one column: a wall narrower than a pixel
        return
    xc = xpos - cols
    dist = np.array([a - px, b - py, a + px, b + py])
    dpsi = 2 * np.pi / W
    # parts: corner k's column, left of the corner (larger azimuth: wall k) and right (wall k-1)
    wall = np.concatenate([np.arange(4), (np.arange(4) - 1) % 4])
    col = np.concatenate([cols, cols])
    xa = np.concatenate([np.zeros(4), xc])
    xb = np.concatenate([xc, np.ones(4)])
    xm = 0.5 * (xa + xb)
    psi_m = (0.5 - col / W) * 2 * np.pi + rot - xm * dpsi
    ang = psi_m - _WALL_NORMAL_AZ[wall]
    r = dist[wall] / np.cos(ang)
    dr = r * np.tan(ang)
    dzs = np.array([c - pz, -c - pz])[:, None]  # ceiling, floor
    yb = H * (0.5 - np.arctan2(dzs, r[None, :]) / np.pi)                    # (2, 8) boundary rows
    slope = -(2.0 * H / W) * dzs * dr[None, :] / (r[None, :] ** 2 + dzs * dzs)  # d row / d x
    lo = _clip_row(math.floor(float((yb - np.abs(slope)).min())) - 1, H)  # rows a boundary crosses
    hi = _clip_row(math.ceil(float((yb + np.abs(slope)).max())) + 2, H)
    rows = np.arange(lo, hi, dtype=np.float64)[None, :, None]
    # ceiling: clip(yb(x) - i); floor: clip(i + 1 - yb(x)); yb(x) = yb + slope (x - xm)
    sgn = np.array([1.0, -1.0])[:, None, None]
    alpha = sgn * ((yb - slope * xm)[:, None, :] - rows) + (sgn < 0)
    beta = np.broadcast_to(sgn * slope[:, None, :], alpha.shape)
    area = _ramp_integral(alpha, beta, xa, xb)
    ceil_area, floor_area = area[0], area[1]
    wall_rgb = amb[_WALL_IDX][wall]  # (8, 3)
    part = (ceil_area[..., None] * amb[1] + floor_area[..., None] * amb[0]
            + ((xb - xa)[None, :] - ceil_area - floor_area)[..., None] * wall_rgb)  # (H, 8, 3)
    val = part[:, :4] + part[:, 4:]
    for k in range(4):
        out[lo:hi, 3 * cols[k]:3 * cols[k] + 3] = val[:, k]


def _clip_row(i: int, H: int) -> int:
    return max(0, min(H, int(i)))


def _wall_colours(a, b, px, py, psi, W, amb) -> np.ndarray:
    """(W, 3) float64: each column's wall ambient, walls weighted by the overlap of the column's
    azimuth interval [psi - pi/W, psi + pi/W] with each wall's azimuth arc as seen from p."""
    two_pi = 2 * np.pi
    cx = np.array([a, a, -a, -a]) - px  # start corners of _WALLS_CCW: (a,-b), (a,b), (-a,b), (-a,-b)
    cy = np.array([-b, b, b, -b]) - py
    kap = np.arctan2(cy, cx)
    lengths = np.mod(np.roll(kap, -1) - kap, two_pi)
    delta = two_pi / W
    off = np.mod((psi - delta / 2)[:, None] - kap[None, :], two_pi)  # (W, 4)
    ov = np.minimum(off + delta, lengths) - off
    np.maximum(ov, 0.0, out=ov)
    wrap = np.minimum(off + (delta - two_pi), lengths)
    np.maximum(wrap, 0.0, out=wrap)
    ov += wrap
    ov *= 1.0 / delta
    rgb = amb[_WALL_IDX]  # (4, 3); a sum of 4 outer products, not a BLAS call (one thread)
    out = ov[:, 0:1] * rgb[0]
    for k in range(1, 4):
        out += ov[:, k:k + 1] * rgb[k]
    return out


_WALL_IDX = [cv.FACE_NAMES.index(f) for f in _WALLS_CCW]


def _box_overlap(e, fw, half_ext):
    """Coverage in [0, 1] of the interval [e - fw/2, e + fw/2] by [-half_ext, half_ext] / fw."""
    hi = np.minimum(e + 0.5 * fw, half_ext)
    lo = np.maximum(e - 0.5 * fw, -half_ext)
    hi -= lo
    hi /= fw
    return np.clip(hi, 0.0, 1.0, out=hi)


def _light_region(lt: Light, p, half, rot, H, W):
    """Pixel rows (i0, i1) and column slices [(j0, j1), ...] (one, or two across the seam)
    that can see the light, padded by two pixels. Plain float math: ten points."""
    n, sgn = FACE_NORMAL[lt.face]
    sa, ta = FACE_AXES[lt.face]
    cs, ct = lt.center
    hs, ht = lt.extent[0] / 2, lt.extent[1] / 2
    ps, pt_, pn = float(p[sa]), float(p[ta]), float(p[n])
    fs = min(max(ps, cs - hs), cs + hs)  # the rectangle's point nearest p's foot
    ft = min(max(pt_, ct - ht), ct + ht)
    dn = sgn * float(half[n]) - pn
    # extremes of latitude lie at corners or at points nearest the foot; of azimuth at corners
    s_pts = (cs - hs, cs + hs, cs - hs, cs + hs, fs, fs, fs, cs - hs, cs + hs, cs)
    t_pts = (ct - ht, ct - ht, ct + ht, ct + ht, ft, ct - ht, ct + ht, ft, ft, ct)
    ys, psis = [], []
    for s, t in zip(s_pts, t_pts):
        d = [0.0, 0.0, 0.0]
        d[n], d[sa], d[ta] = dn, s - ps, t - pt_
        ys.append((0.5 - math.atan2(d[2], math.hypot(d[0], d[1])) / math.pi) * H)
        psis.append(math.atan2(d[1], d[0]))
    ys = ys[:9]
    i0, i1 = _clip_row(math.floor(min(ys)) - 2, H), _clip_row(math.ceil(max(ys)) + 2, H)
    if n == 2 and abs(ps - cs) <= hs and abs(pt_ - ct) <= ht:
        # the rectangle surrounds the vertical through p: every column, up to the pole
        return ((0, i1) if sgn > 0 else (i0, H)), [(0, W)]
    psi_c = psis[9]  # towards the centre; the corners lie within half a turn of it
    x_c = (0.5 - (psi_c - rot) / (2 * math.pi)) * W
    xs = [x_c - ((q - psi_c + math.pi) % (2 * math.pi) - math.pi) * (W / (2 * math.pi)) for q in psis[:4]]
    j0, j1 = math.floor(min(xs)) - 2, math.ceil(max(xs)) + 2
    if j1 - j0 >= W:
        return (i0, i1), [(0, W)]
    s0 = j0 % W
    if s0 + (j1 - j0) <= W:
        return (i0, i1), [(s0, s0 + j1 - j0)]
    return (i0, i1), [(s0, W), (0, s0 + j1 - j0 - W)]


def _draw_light(out, lt: Light, p, half, rot, ux, uy, H, W, amb_face, exact: list) -> None:
    """Add one light rectangle to `out` (H, 3W) float32 in place: out += coverage x (strength -
    ambient of its face), where the coverage is the fraction of the pixel's rays that leave the
    box through the rectangle. Adding (not compositing "over") is exact for any set of
    rectangles that do not overlap (`_face_pieces` cuts overlapping ones apart): abutting
    lights sum to their union and a light reaching a face edge meets the neighbour face's
    coverage.

    For the pixels of its region: the hit point (s, t) of each pixel-centre ray on the face's
    plane and its derivatives along the pixel's x and y (analytic, from the separable equirect
    directions): the footprint is a parallelogram in face coordinates. Where it crosses edges of
    one axis only, the coverage is the exact 1-D box-filtered coverage of that axis (the other
    is 0 or 1); where it crosses both (near a corner, or a light smaller than a pixel) the exact
    area of parallelogram and rectangle (`_exact_cover`, for all lights at once: those pixels
    are appended to `exact` and corrected by `_apply_exact`). Zero for rays that leave away from
    the plane. Rows whose every footprint lies inside the rectangle along t skip the per-pixel
    work, and the polar cap wholly inside a ceiling / floor light is filled."""
    (i0, i1), slices = _light_region(lt, p, half, rot, H, W)
    if i1 <= i0:
        return
    n, sgn = FACE_NORMAL[lt.face]
    delta = sgn * float(half[n]) - float(p[n])  # signed distance from p to the face plane
    ad = abs(delta)
    _, sin_t, cos_t, tan_t, _ = _rows(H)
    dpsi, dth = 2 * np.pi / W, np.pi / H  # radians per pixel, across and down
    cs, ct = lt.center
    hs, ht = lt.extent[0] / 2, lt.extent[1] / 2
    rgb = np.asarray(lt.strength, dtype=np.float32)
    drgb = (np.asarray(lt.strength, dtype=np.float64) - amb_face).astype(np.float32)
    f32 = np.float32
    if n == 2:  # only rows on the face's side of the horizon
        i0, i1 = (i0, min(i1, H // 2)) if sgn > 0 else (max(i0, (H + 1) // 2), i1)
        if i1 <= i0:
            return
        st, ctt = sin_t[i0:i1], cos_t[i0:i1]
        cot = ctt / st
        rho = np.abs(delta * cot)                      # horizontal distance to the hit, per row
        ra = np.abs(cot) * (ad * dpsi)                 # |d hit / d column| per unit |u'|
        rb = ad * dth / (st * st)                      # |d hit / d row| per unit |u|
        full = 0  # rows (from the pole) whose whole ring lies inside the rectangle
        d_edge = min(hs - abs(float(p[0]) - cs), ht - abs(float(p[1]) - ct))
        if d_edge > 0:
            inside = rho + ra + rb <= d_edge
            run = inside if sgn > 0 else inside[::-1]
            full = int(np.argmin(run)) if not run.all() else run.size
        rc, ra32, rb32 = (delta * cot).astype(f32), ra.astype(f32), rb.astype(f32)
        e0, e1 = (full, i1 - i0) if sgn > 0 else (0, i1 - i0 - full)  # rows needing pixel work
        cap = (i0, i0 + full) if sgn > 0 else (i1 - full, i1)
        for j0, j1 in slices:
            if cap[1] > cap[0]:
                out[cap[0]:cap[1], 3 * j0:3 * j1] = np.tile(rgb, j1 - j0)
            if e1 <= e0:
                continue
            cx, cy = ux[j0:j1].astype(f32), uy[j0:j1].astype(f32)
            ax, ay = np.abs(cx), np.abs(cy)
            r_, a_, b_ = rc[e0:e1], ra32[e0:e1], rb32[e0:e1]
            es = np.multiply.outer(r_, cx)
            es += f32(p[0] - cs)
            et = np.multiply.outer(r_, cy)
            et += f32(p[1] - ct)
            gsx, gsy = np.multiply.outer(a_, ay), np.multiply.outer(b_, ax)  # s footprint sides
            gtx, gty = np.multiply.outer(a_, ax), np.multiply.outer(b_, ay)  # t footprint sides
            both = _both_axes(es, et, hs, ht, gsx + gsy, gtx + gty)
            if both is not None:  # footprints over a corner: keep what the exact area needs
                ri, cj = both
                ex_in = (es[ri, cj], et[ri, cj], ra[e0 + ri] * -uy[j0 + cj], ra[e0 + ri] * ux[j0 + cj],
                         rb[e0 + ri] * ux[j0 + cj], rb[e0 + ri] * uy[j0 + cj])
            cov = _interval_cov(es, f32(hs), gsx, gsy)
            cov *= _interval_cov(et, f32(ht), gtx, gty)
            if both is not None:
                exact.append((i0 + e0 + ri, j0 + cj, cov[ri, cj], drgb, hs, ht) + ex_in)
            _add_light(out[i0 + e0:i0 + e1, 3 * j0:3 * j1], drgb, cov)
        return
    ctt = cos_t[i0:i1]
    tt = tan_t[i0:i1]
    for j0, j1 in slices:
        un, um = (ux[j0:j1], uy[j0:j1]) if n == 0 else (uy[j0:j1], ux[j0:j1])
        ok = delta * un > 0
        all_ok = bool(ok.all())
        if not all_ok and not ok.any():
            continue
        inv = 1.0 / un if all_ok else np.where(ok, 1.0 / np.where(ok, un, 1.0), 0.0)
        es = float(p[1 - n]) + delta * um * inv - cs       # s offset, per column
        inv2 = inv * inv
        fws = inv2 * (ad * dpsi) if all_ok else np.where(ok, inv2 * (ad * dpsi), 1.0)  # s footprint (exact box)
        cov_s = _box_overlap(es, fws, hs)
        if not all_ok:
            cov_s[~ok] = 0.0
        cov_s = cov_s.astype(f32)
        gxc = np.abs(um) * inv2                              # t footprint factors per column
        gyc = np.abs(inv)
        a, b = 0, 0
        if (i1 - i0) * (j1 - j0) > 4096:
            # rows whose t footprint lies inside [-ht, ht] for every column: coverage = cov_s
            v = delta * tt
            lo, hi = float(inv[ok].min()), float(inv[ok].max())
            zmin = np.minimum(v * lo, v * hi) + (float(p[2]) - ct)
            zmax = np.maximum(v * lo, v * hi) + (float(p[2]) - ct)
            fwb = np.abs(tt) * (ad * dpsi * float(gxc[ok].max())) + (ad * dth * float(gyc.max())) / (ctt * ctt)
            inner = (zmin - fwb >= -ht) & (zmax + fwb <= ht)
        else:
            inner = np.zeros(1, bool)
        if inner.any():
            a = int(np.argmax(inner))
            b = a + (int(np.argmin(inner[a:])) if not inner[a:].all() else inner.size - a)
            if inner[b:].any():  # not one run: no shortcut
                a = b = 0
        if b > a:
            _add_light(out[i0 + a:i0 + b, 3 * j0:3 * j1], drgb, np.broadcast_to(cov_s, (b - a, j1 - j0)))
        part_s = (cov_s > _EDGE_EPS) & (cov_s < 1 - _EDGE_EPS)  # columns over an s edge
        for r0, r1 in ((0, a), (b, i1 - i0)) if b > a else ((0, i1 - i0),):
            if r1 <= r0:
                continue
            et = np.multiply.outer((delta * tt[r0:r1]).astype(f32), inv.astype(f32))
            et += f32(p[2] - ct)
            gx = np.multiply.outer((np.abs(tt[r0:r1]) * (ad * dpsi)).astype(f32), gxc.astype(f32))
            gy = np.multiply.outer((ad * dth / (ctt[r0:r1] * ctt[r0:r1])).astype(f32), gyc.astype(f32))
            both = None
            if part_s.any():
                near_t = np.abs(np.abs(et) - f32(ht)) < gx + gy  # footprints over a t edge
                near_t &= part_s[None, :]
                if near_t.any():
                    both = np.nonzero(near_t)
                    ri, cj = both
                    et_b = et[ri, cj].astype(np.float64)
            cov = _interval_cov(et, f32(ht), gx, gy)
            cov *= cov_s[None, :]
            if both is not None:
                # signed derivatives of (s, t) along the column and the row (module docstring
                # of _exact_cover); an overall sign per vector does not matter
                g1s = delta * inv2[cj] * dpsi
                g1t = g1s * tt[r0 + ri] * um[cj]
                g2t = delta * inv[cj] * dth / (ctt[r0 + ri] * ctt[r0 + ri])
                exact.append((i0 + r0 + ri, j0 + cj, cov[ri, cj], drgb, hs, ht,
                              es[cj], et_b, g1s, g1t, np.zeros_like(g1s), g2t))
            _add_light(out[i0 + r0:i0 + r1, 3 * j0:3 * j1], drgb, cov)


def _face_pieces(cmap: CuboidMap) -> tuple[Light, ...]:
    """The lights as rectangles that do not overlap, with what is seen: where lights on a face
    overlap, a later one covers an earlier one (the drawing order of `CuboidMap.lights`), so the
    face is cut along every edge into a grid of cells, each cell takes the last light over it,
    and equal neighbours are merged again (runs along s, then equal runs along t). Faces whose
    lights do not overlap keep them as they are. Cached on the (immutable) map."""
    got = cmap.__dict__.get("_pieces")
    if got is not None:
        return got
    by_face: dict[str, list[Light]] = {}
    for lt in cmap.lights:
        by_face.setdefault(lt.face, []).append(lt)
    out: list[Light] = []
    for face, lts in by_face.items():
        boxes = [(lt.center[0] - lt.extent[0] / 2, lt.center[0] + lt.extent[0] / 2,
                  lt.center[1] - lt.extent[1] / 2, lt.center[1] + lt.extent[1] / 2) for lt in lts]
        overlap = any(min(p[1], q[1]) > max(p[0], q[0]) and min(p[3], q[3]) > max(p[2], q[2])
                      for i, p in enumerate(boxes) for q in boxes[i + 1:])
        if not overlap:
            out.extend(lts)
            continue
        ss = sorted({x for b in boxes for x in b[:2]})
        ts = sorted({x for b in boxes for x in b[2:]})
        runs_prev: dict[tuple, list] = {}
        merged: list[list] = []  # [s0, s1, t0, t1, strength]
        for k in range(len(ts) - 1):
            tm = 0.5 * (ts[k] + ts[k + 1])
            row, cur = [], None
            for i in range(len(ss) - 1):
                sm = 0.5 * (ss[i] + ss[i + 1])
                val = None
                for lt, b in zip(lts, boxes):
                    if b[0] <= sm <= b[1] and b[2] <= tm <= b[3]:
                        val = lt.strength
                if cur is not None and cur[2] == val and cur[1] == ss[i]:
                    cur[1] = ss[i + 1]
                else:
                    cur = [ss[i], ss[i + 1], val]
                    row.append(cur)
            runs = {}
            for s0, s1, val in row:
                if val is None:
                    continue
                key = (s0, s1, val)
                prev = runs_prev.get(key)
                if prev is not None and prev[3] == ts[k]:
                    prev[3] = ts[k + 1]
                    runs[key] = prev
                else:
                    piece = [s0, s1, ts[k], ts[k + 1], val]
                    merged.append(piece)
                    runs[key] = piece
            runs_prev = runs
        out.extend(Light(face, ((s0 + s1) / 2, (t0 + t1) / 2), (s1 - s0, t1 - t0), val)
                   for s0, s1, t0, t1, val in merged)
    pieces = tuple(out)
    object.__setattr__(cmap, "_pieces", pieces)  # not a field: equality and JSON ignore it
    return pieces


#: A 1-D coverage within this of 0 or 1 counts as not crossing an edge of that axis.
_EDGE_EPS = 1e-6


def _both_axes(es, et, hs, ht, fw_s, fw_t):
    """Indices (rows, cols) of the pixels whose footprint (half extents fw_s / 2, fw_t / 2
    along s and t, or bounds of them) reaches an edge of both axes, or None: the pixels where a
    product of 1-D coverages is not the area."""
    near = np.abs(np.abs(es) - np.float32(hs)) < fw_s
    if not near.any():
        return None
    near &= np.abs(np.abs(et) - np.float32(ht)) < fw_t
    if not near.any():
        return None
    return np.nonzero(near)


#: n -> the index of each polygon vertex's successor, (n,) int (the clip's vertex counts).
_NEXT = {n: np.roll(np.arange(n), -1) for n in (4, 8, 16, 32, 64)}


def _exact_cover(es, et, g1s, g1t, g2s, g2t, hs, ht) -> np.ndarray:
    """Exact coverage in [0, 1] of the rectangle |s| <= hs, |t| <= ht by pixel footprints
    {(es, et) + X g1 + Y g2 : X, Y in [-1/2, 1/2]} (parallelograms; (M,) arrays, float64;
    hs, ht scalars or (M,)): the area of parallelogram and rectangle over the parallelogram's area.

    The parallelogram is clipped against the rectangle's sides with a fixed number of vertices
    (each edge emits its start projected onto the side and its crossing, or a duplicate where it
    has none: collinear detours add no area), then the shoelace formula. Only the two sides
    nearest the footprint's centre are clipped unless the footprint reaches a far side too
    (a light narrower than a pixel), where all four are. A degenerate footprint (area ~0)
    takes the point coverage of its centre."""
    es, et = np.asarray(es, np.float64), np.asarray(et, np.float64)
    g1s, g1t, g2s, g2t = (np.asarray(g, np.float64) for g in (g1s, g1t, g2s, g2t))
    hs = np.broadcast_to(np.asarray(hs, np.float64), es.shape)
    ht = np.broadcast_to(np.asarray(ht, np.float64), es.shape)
    vs = np.stack([es - 0.5 * (g1s + g2s), es + 0.5 * (g1s - g2s), es + 0.5 * (g1s + g2s), es - 0.5 * (g1s - g2s)], 1)
    vt = np.stack([et - 0.5 * (g1t + g2t), et + 0.5 * (g1t - g2t), et + 0.5 * (g1t + g2t), et - 0.5 * (g1t - g2t)], 1)
    sig_s = np.where(es >= 0, 1.0, -1.0)[:, None]
    sig_t = np.where(et >= 0, 1.0, -1.0)[:, None]
    far = bool(((-sig_s * vs).max(1) > hs).any() or ((-sig_t * vt).max(1) > ht).any())
    sides = [(0, hs[:, None], sig_s), (1, ht[:, None], sig_t)]
    if far:
        sides += [(0, hs[:, None], -sig_s), (1, ht[:, None], -sig_t)]
    for axis, lim, sign in sides:
        u, w = (vs, vt) if axis == 0 else (vt, vs)
        n = u.shape[1]
        nxt = _NEXT[n]
        d = sign * u - lim                       # > 0 outside the side
        u2, w2, d2 = u[:, nxt], w[:, nxt], d[:, nxt]
        out_p, out_q = d > 0, d2 > 0
        cross = out_p != out_q
        f = d / np.where(cross, d - d2, 1.0)
        edge = sign * lim
        nu = np.empty((u.shape[0], 2 * n))
        nw = np.empty((u.shape[0], 2 * n))
        nu[:, 0::2] = np.where(out_p, edge, u)   # the start, projected onto the side if outside
        nw[:, 0::2] = w
        nu[:, 1::2] = np.where(cross, u + f * (u2 - u), np.where(out_q, edge, u2))
        nw[:, 1::2] = np.where(cross, w + f * (w2 - w), w2)
        vs, vt = (nu, nw) if axis == 0 else (nw, nu)
    nxt = _NEXT[vs.shape[1]]
    area = 0.5 * np.abs((vs * vt[:, nxt] - vs[:, nxt] * vt).sum(1))
    foot = np.abs(g1s * g2t - g1t * g2s)
    ok = foot > 1e-300
    point = ((np.abs(es) <= hs) & (np.abs(et) <= ht)).astype(np.float64)
    return np.clip(np.where(ok, area / np.where(ok, foot, 1.0), point), 0.0, 1.0).astype(np.float32)


def _apply_exact(out, exact: list, W: int) -> None:
    """Replace the product coverage of the pixels `_draw_light` deferred by the exact one, for
    every light in one `_exact_cover` call: out += (exact - product) x (strength - ambient).
    exact: tuples (rows, cols, product coverage, drgb (3,), hs, ht, es, et, g1s, g1t, g2s, g2t)."""
    n = [len(e[0]) for e in exact]
    cat = [np.concatenate([np.broadcast_to(np.asarray(e[k], np.float64), (m,)) for e, m in zip(exact, n)])
           for k in (4, 5, 6, 7, 8, 9, 10, 11)]
    cov = _exact_cover(cat[2], cat[3], cat[4], cat[5], cat[6], cat[7], cat[0], cat[1])
    rows = np.concatenate([e[0] for e in exact])
    cols = np.concatenate([e[1] for e in exact])
    prod = np.concatenate([e[2] for e in exact])
    drgb = np.repeat(np.stack([e[3] for e in exact]), n, axis=0)
    flat = out.reshape(-1, 3)
    np.add.at(flat, rows * W + cols, (cov - prod)[:, None] * drgb)


def _add_light(view, drgb, cov) -> None:
    """view (rows, 3 cols) += cov * drgb in place; cov (rows, cols) in [0, 1], drgb (3,) the
    light's strength minus its face's ambient."""
    tmp = np.repeat(cov, 3, axis=1).reshape(view.shape[0], -1, 3)
    tmp *= drgb
    view += tmp.reshape(view.shape)


# ---------------------------------------------------------------- reference (slow) rendering
def render_envmap_reference(cmap: CuboidMap, point, height: int, width: int, *, yaw: float = 0.0,
                            supersample: int = 1, margin: float = DEFAULT_MARGIN_M,
                            region: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """The definition `render_envmap` approximates, by brute force: (H, W, 3) float32.

    Each pixel averages supersample x supersample rays on a regular sub-pixel grid (1 = the
    pixel centre only, as a point-sampling renderer sees it); each ray leaves the box through
    the face `geometry.ray_box` finds and takes its ambient, or the strength of the last light
    whose rectangle contains the exit point. Same point clamping as `render_envmap`. region:
    (i0, i1, j0, j1) renders only rows [i0, i1) and columns [j0, j1) of the map (returned as
    (i1 - i0, j1 - j0, 3)): a dense supersample of a few pixels. Slow
    (O(H W s^2) numpy work); a test oracle and a reference, not for production.
    """
    _check_size(height, width)
    if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or supersample < 1:
        raise CuboidmapsError(None, "supersample", f"must be a positive integer, got {_short(supersample)}")
    P = _check_point(point)
    half = cmap.half
    lim = half - _effective_margin(half, margin)
    p = np.clip(cmap.to_local(P), -lim, lim)
    H, W, s = int(height), int(width), int(supersample)
    amb = np.array([cmap.ambient[f] for f in cv.FACE_NAMES], dtype=np.float64)
    sub = (np.arange(s) + 0.5) / s
    if region is None:
        r0, r1, c0, c1 = 0, H, 0, W
    else:
        r0, r1, c0, c1 = (int(x) for x in region)
        if not (0 <= r0 < r1 <= H and 0 <= c0 < c1 <= W):
            raise CuboidmapsError(None, "region", f"expected 0 <= i0 < i1 <= {H}, 0 <= j0 < j1 <= {W}, got {region}")
    out = np.zeros((r1 - r0, c1 - c0, 3), dtype=np.float64)
    rot = float(yaw) - cmap.yaw
    cam_rot = np.array([[math.cos(rot), -math.sin(rot), 0.0], [math.sin(rot), math.cos(rot), 0.0], [0, 0, 1.0]])
    xs = np.arange(c0, c1)[None, :, None, None] + sub[None, None, None, :]
    chunk = max(1, 65536 // ((c1 - c0) * s * s))
    for i0 in range(r0, r1, chunk):
        i1 = min(r1, i0 + chunk)
        ys = np.arange(i0, i1)[:, None, None, None] + sub[None, None, :, None]
        X, Y = np.broadcast_arrays(xs, ys)
        d = cv.pixel_to_direction(X, Y, H, W) @ cam_rot.T  # panorama frame -> cuboid-local
        _, t_exit, _, axis = geometry.ray_box(p, d, -half, half)
        face = EXIT_AXIS_TO_FACE[axis]
        val = amb[face]
        hit = p + t_exit[..., None] * d
        for lt in cmap.lights:
            fi = cv.FACE_NAMES.index(lt.face)
            sa, ta = FACE_AXES[lt.face]
            inside = ((face == fi) & (np.abs(hit[..., sa] - lt.center[0]) <= lt.extent[0] / 2)
                      & (np.abs(hit[..., ta] - lt.center[1]) <= lt.extent[1] / 2))
            val[inside] = lt.strength
        out[i0 - r0:i1 - r0] = val.mean(axis=(2, 3))
    out = out.astype(np.float32)
    _check_finite_map(out, "envmap")
    return out


# ---------------------------------------------------------------- blending (thesis §3.4.2)
def blend_weights(distances) -> np.ndarray:
    """Inverse-distance weights w_i = (1 / d_i) / sum_j (1 / d_j): (N,) float64, sum 1.

    distances: (N,) metres, finite, >= 0, N >= 1. Exact at d = 0 (the limit): the maps at
    distance 0 share the weight equally (one such map gets weight 1) and the others get 0; never
    NaN. Computed as (d_min / d_i) normalised, so tiny distances do not overflow.
    """
    d = np.asarray(distances, dtype=np.float64).ravel()
    if d.size == 0:
        raise CuboidmapsError(None, "distances", "need at least one distance")
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise CuboidmapsError(None, "distances", f"must be finite and >= 0, got {d.tolist()}")
    dmin = d.min()
    if dmin == 0:
        w = (d == 0).astype(np.float64)
    else:
        w = dmin / d
    return w / w.sum()


def blend_envmaps(maps: Sequence[np.ndarray], distances) -> np.ndarray:
    """Blend environment maps by `blend_weights(distances)`: sum_i w_i maps[i].

    maps: N arrays (H, W, 3) of one shape (float, linear); distances: (N,) as in
    `blend_weights`. Returns (H, W, 3) float32.
    """
    maps = [np.asarray(m) for m in maps]
    w = blend_weights(distances)
    if len(maps) != w.size:
        raise CuboidmapsError(None, "maps", f"{len(maps)} maps for {w.size} distances")
    shape = maps[0].shape if maps else ()
    if len(shape) != 3 or shape[2] != 3 or any(m.shape != shape for m in maps):
        raise CuboidmapsError(None, "maps", f"expected maps of one shape (H, W, 3), got "
                                            f"{[m.shape for m in maps]}")
    for i, m in enumerate(maps):
        if not np.issubdtype(m.dtype, np.number) or np.issubdtype(m.dtype, np.complexfloating):
            raise CuboidmapsError(None, f"maps[{i}]", f"expected real numbers, got dtype {m.dtype}")
        if not np.isfinite(m).all():
            raise CuboidmapsError(None, f"maps[{i}]", "has non-finite values (NaN or inf); a blend would spread them")
    out = np.zeros(shape, dtype=np.float32)
    for wi, m in zip(w, maps):
        if wi:
            out += np.float32(wi) * m.astype(np.float32, copy=False)
    _check_finite_map(out, "blend")
    return out


def blend_at(point, positions, maps: Sequence[np.ndarray]) -> np.ndarray:
    """The thesis's interpolation at a world point: `blend_envmaps(maps, |point - positions_i|)`.

    positions: (N, 3) world metres, where each map holds (a panorama's camera centre, the
    point a cuboid map was rendered at); maps: N (H, W, 3) maps. Returns (H, W, 3) float32.
    """
    p = _check_point(point)
    try:
        pos = np.asarray(positions, dtype=np.float64)
    except (TypeError, ValueError):
        raise CuboidmapsError(None, "positions", f"expected (N, 3) world metres, got {_short(positions)}") from None
    if pos.ndim != 2 or pos.shape[1] != 3:  # never reshape: a (3, 2) array is not 2 positions
        raise CuboidmapsError(None, "positions", f"expected shape (N, 3) world metres, got shape {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise CuboidmapsError(None, "positions", f"must be finite, got {pos.tolist()}")
    if len(pos) != len(maps):
        raise CuboidmapsError(None, "positions", f"{len(pos)} positions for {len(maps)} maps")
    return blend_envmaps(maps, np.linalg.norm(pos - p, axis=1))


def _check_finite_map(m: np.ndarray, what: str) -> None:
    """Raise CuboidmapsError if a produced map holds NaN or inf: no caller ever gets (or writes)
    a non-finite map. Field validation keeps values within float32, so this is a last guard."""
    lo, hi = float(m.min()), float(m.max())  # two reductions; NaN propagates through both
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise CuboidmapsError(None, what, "the map would hold non-finite values (NaN or inf); refused")
