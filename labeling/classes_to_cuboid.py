"""Predicted classes -> a cuboid map (thesis §3.4.1): each class's value from the labelling
stage's bins (`labeling.bins`: the one Table 3.1 and the one bins.json parser) and the cuboid
they describe (`CuboidMap.from_labels`, the kernel's constructor from continuous values).

`Bins` is the class -> value table in the kernel's units (metres, HDR units, area fractions of
a face); `cuboid_from_classes(classes, view_dir=..., anchor=... | centre=..., bins=THESIS_BINS)`
builds the map.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps.cuboidmap import THESIS_LIGHT_ASPECT, CuboidMap, _Checker
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.labeling import bins as lbins

SIZE_CLASSES = ("small", "medium", "large")
AMBIENT_CLASSES = ("dark", "intermediate", "bright")
STRENGTH_CLASSES = ("dark", "intermediate", "bright")
LIGHT_SIZE_CLASSES = ("small", "medium", "large")
_CLASS_ALIASES = {"intermed": "intermediate"}  # the thesis's own spelling
#: Faces that can hold a light in the thesis's classes (the floor never does).
LIGHT_FACES_VIEWER = ("ceiling", "front", "back", "left", "right")
#: bins.json parameter -> (Bins field, divisor into the kernel's unit).
_FIELDS = {"cuboid_dimension": ("dimension", 1.0), "ambient": ("ambient", 1.0), "light_strength": ("strength", 1.0),
           "wall_light_size": ("wall_light_size", 100.0), "ceiling_light_size": ("ceiling_light_size", 100.0)}


@dataclass(frozen=True)
class Bins:
    """Class -> value tables for `cuboid_from_classes`, read from a `labeling.bins.BinSet`.

    dimension: per size class the cuboid's (width, depth, height) metres (a bins.json pair is
        (horizontal side, height): a square footprint); ambient and strength: per class, HDR
        units; wall_light_size / ceiling_light_size: per light size class, the light's area as a
        fraction of its face (bins.json holds percent); light_aspect: horizontal / vertical
        extent of a light (1.14, §3.4.1; not a binned parameter). A parameter a searched bin set
        lacks (e.g. no lit ceilings in training) keeps Table 3.1's values.
    """

    dimension: tuple[tuple[float, float, float], ...]
    ambient: tuple[float, ...]
    strength: tuple[float, ...]
    wall_light_size: tuple[float, ...]
    ceiling_light_size: tuple[float, ...]
    light_aspect: float = THESIS_LIGHT_ASPECT

    @classmethod
    def from_binset(cls, binset: lbins.BinSet) -> "Bins":
        kw = {}
        for name, (fld, per) in _FIELDS.items():
            pb = binset.parameters.get(name, lbins.THESIS_BINS.parameters[name])
            if name == "cuboid_dimension":
                kw[fld] = tuple((float(s), float(s), float(h)) for s, h in pb.values)
            else:
                kw[fld] = tuple(float(x) / per for x in pb.values)
        return cls(**kw)

    @classmethod
    def from_json(cls, v: Any, path: str = "") -> "Bins":
        """Bins from a bins.json value, checked by `labeling.bins.parse_bins` (raises
        CuboidmapsError with every problem, field named)."""
        binset, probs = lbins.parse_bins(v, str(path))
        if probs:
            raise CuboidmapsError.from_problems(probs)
        return cls.from_binset(binset)


THESIS_BINS = Bins.from_binset(lbins.THESIS_BINS)


def _cls(c: _Checker, v, fld: str, names: tuple[str, ...], n: int) -> int | None:
    """A class given by name or index -> index in [0, n), or None with a problem recorded."""
    if isinstance(v, str):
        key = _CLASS_ALIASES.get(v.lower(), v.lower())
        if key in names and names.index(key) < n:
            return names.index(key)
        c.bad(fld, f"unknown class {v!r}; expected one of {', '.join(names[:n])} or 0..{n - 1}")
        return None
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool) and 0 <= int(v) < n:
        return int(v)
    c.bad(fld, f"expected a class name ({', '.join(names[:n])}) or index 0..{n - 1}, got {v!r}"[:160])
    return None


def cuboid_from_classes(classes: Mapping, *, view_dir, anchor=None, centre=None, bins: Bins = THESIS_BINS) -> CuboidMap:
    """A cuboid from predicted classes (the thesis model's heads) and bin values.

    classes: {"size": class, "ambient": {face: class} (all six), "light_presence":
    {face: bool}, "light_size": {face: class}, "light_strength": {face: class}}; faces are
    viewer-relative (floor, ceiling, front, back, left, right) or FACE_NAMES; a class is its
    name (size small / medium / large, ambient and strength dark / intermediate / bright,
    light size small / medium / large) or its index 0..2. A present light sits at its face's
    centre with area fraction = the size bin (ceiling or wall bins) and aspect
    bins.light_aspect (clamped to fit the face, area kept; `cuboidmap.light_rectangle`).
    Placement: `anchor` (world (3,), the base of the passageway on the front wall's floor line,
    thesis §3.4.1) or `centre` (world (3,), the box centre); view_dir (world, horizontal) the
    direction looked along. Raises CuboidmapsError naming the field.
    """
    c = _Checker("classes")
    if not isinstance(classes, Mapping):
        raise CuboidmapsError("classes", "", f"expected an object, got {type(classes).__name__}")
    k = _cls(c, classes.get("size"), "size", SIZE_CLASSES, len(bins.dimension))
    dims = bins.dimension[k] if k is not None else (1.0, 1.0, 1.0)
    amb_cls = classes.get("ambient")
    ambient = {}
    if not isinstance(amb_cls, Mapping):
        c.bad("ambient", "expected an object {face: class} for all six faces")
        amb_cls = {}
    for name, val in amb_cls.items():
        a = _cls(c, val, f"ambient.{name}", AMBIENT_CLASSES, len(bins.ambient))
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
        si = _cls(c, sizes.get(name), f"light_size.{name}", LIGHT_SIZE_CLASSES, len(table))
        ti = _cls(c, strengths.get(name), f"light_strength.{name}", STRENGTH_CLASSES, len(bins.strength))
        if si is not None and ti is not None:
            lights.append({"face": name, "size": table[si], "strength": bins.strength[ti],
                           "aspect": bins.light_aspect})
    c.raise_if_any()
    labels = {"width": dims[0], "depth": dims[1], "height": dims[2], "ambient": ambient, "lights": lights}
    return CuboidMap.from_labels(labels, view_dir=view_dir, anchor=anchor, centre=centre)
