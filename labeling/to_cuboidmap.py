"""From a labels.parquet row to a `CuboidMap`: the room as its labels describe it, seen from the
row's viewpoint — the "cuboid from ground-truth labels" that methods are compared with, and the
bridge from labelling to environment maps.

The labels table keeps the cuboid in its own frame (width along local x, depth along local y,
light positions in face coordinates as docs/labels.md defines them) and names faces from the
viewpoint; `CuboidMap.from_labels` takes width across and depth along the view and ceiling light
centres in the viewer's frame (h to the viewer's right, v along the view). This module converts
between the two; wall light centres mean the same in both (h from the wall's left end as seen
from inside, v up). A face with no ambient label (no panorama saw it) takes the mean of the
room's labelled faces, and a room with none is refused.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from cuboidmaps.cuboidmap import CuboidMap
from cuboidmaps.errors import CuboidmapsError

from .label import VIEW_FACES

LIGHT_FACES = ("ceiling", "front", "back", "left", "right")


def _get(row, key):
    v = row[key] if isinstance(row, Mapping) else getattr(row, key)
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return None
    return v


def cuboidmap_from_row(row) -> CuboidMap:
    """row: a labels.parquet row (pandas Series, namedtuple or dict). Returns the CuboidMap."""
    f = np.array([float(_get(row, "forward_x")), float(_get(row, "forward_y"))])
    f /= np.linalg.norm(f)
    yaw = float(_get(row, "yaw"))
    ex, ey = np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])
    along_x = abs(f @ ex) >= abs(f @ ey)
    width, depth, height = float(_get(row, "width")), float(_get(row, "depth")), float(_get(row, "height"))
    width_v, depth_v = (depth, width) if along_x else (width, depth)
    right = np.array([f[1], -f[0]])
    centre = (float(_get(row, "centre_x")), float(_get(row, "centre_y")), float(_get(row, "floor_z")) + height / 2)
    known = {}
    for name in VIEW_FACES:
        rgb = [_get(row, f"{name}_ambient_{c}") for c in "rgb"]
        if all(v is not None for v in rgb):
            known[name] = [float(v) for v in rgb]
    if not known:
        raise CuboidmapsError(None, f"{_get(row, 'home')}/{_get(row, 'room')}", "no face of this room has an "
                                                                             "ambient label: no cuboid map")
    mean = list(np.mean(list(known.values()), axis=0))
    ambient = {name: known.get(name, mean) for name in VIEW_FACES}
    lights = []
    for name in LIGHT_FACES:
        if not _get(row, f"{name}_light"):
            continue
        size = _get(row, f"{name}_light_size_pct")
        strength = [_get(row, f"{name}_light_strength_{c}") for c in "rgb"]
        if size is None or size <= 0 or any(v is None for v in strength):
            continue
        u, v = _get(row, f"{name}_light_u"), _get(row, f"{name}_light_v")
        aspect = _get(row, f"{name}_light_aspect")
        if name == "ceiling" and u is not None and v is not None:
            off = (u - 0.5) * width * ex + (v - 0.5) * depth * ey
            u, v = 0.5 + float(off @ right) / width_v, 0.5 + float(off @ f) / depth_v
            if aspect is not None and along_x:
                aspect = 1.0 / aspect  # ours is local x over local y; the viewer's is right over along
        light = {"face": name, "strength": [float(s) for s in strength], "size": min(1.0, float(size) / 100.0)}
        if aspect is not None and aspect > 0:
            light["aspect"] = float(aspect)
        if u is not None and v is not None:
            light["center"] = [float(np.clip(u, 0, 1)), float(np.clip(v, 0, 1))]
        lights.append(light)
    labels = {"width": width_v, "depth": depth_v, "height": height, "ambient": ambient, "lights": lights}
    return CuboidMap.from_labels(labels, view_dir=f, centre=centre)
