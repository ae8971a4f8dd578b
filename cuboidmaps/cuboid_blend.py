"""Blending environment maps by inverse distance (thesis §3.4.2): `blend_weights`,
`blend_envmaps`, `blend_at`. Re-exported by `cuboidmaps.cuboidmap`."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .cuboidmap import _check_finite_map, _check_point, _short
from .errors import CuboidmapsError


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
