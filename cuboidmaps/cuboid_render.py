"""Rendering a cuboid map to an equirect environment map (thesis §3.4): `render_envmap` (fast,
analytic box filtering) and `render_envmap_reference` (brute force, the definition it meets).
The representation is `cuboidmaps.cuboidmap` (which re-exports these names).

How a pixel is computed (docs/cuboidmaps.md has the long form): the ambient of the six faces
(face boundaries box-filtered as straight edges across the pixel; the four wall-corner columns
split per wall), then each light added as coverage x (strength - its face's ambient) over
rectangles cut so that none overlap (`_face_pieces`), with the exact area of footprint and
rectangle where a footprint crosses edges of both axes (`cuboid_render_jit.exact_cover`). The
per-pixel ambient pass and that exact area are compiled loops (`cuboid_render_jit`, numba).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from . import conventions as cv
from . import cuboid_render_jit as _jit
from . import geometry
from .cuboidmap import (DEFAULT_MARGIN_M, EXIT_AXIS_TO_FACE, FACE_AXES, FACE_NORMAL, _WALLS_CCW, CuboidMap, Light,
                        _check_finite_map, _check_point, _check_size, _effective_margin, _short)
from .errors import CuboidmapsError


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
    # the drawing code reads the point and the half extents as Python floats: lists index faster
    p = np.minimum(np.maximum(cmap.to_local(P), -lim), lim).tolist()  # (np.clip's Python layers cost more here)
    half = half.tolist()
    H, W = int(height), int(width)
    rot = float(yaw) - cmap.yaw  # local azimuth = panorama azimuth + rot
    psi = _columns(W) + rot
    ux, uy = np.cos(psi), np.sin(psi)
    amb, horizontal, walls = _map_tables(cmap)
    out = np.empty((H, 3 * W), dtype=np.float32)  # flat (H, W*3): contiguous loops, no 3-wide inner loops
    corners = _corner_positions(p, half, rot, W)
    _draw_ambient(out, amb, p, half, psi, H, W, corners)
    touched: list = []  # (i0, i1, j0, j1): the pixel blocks lights were added to
    for lt, rgb, drgb in horizontal:
        _draw_light(out, lt, p, half, rot, ux, uy, H, W, rgb, drgb, touched)
    if walls:
        _draw_wall_lights(out, walls, p, half, rot, ux, uy, H, W, touched)
    # A box filter of the map's values stays within them. The linearised light footprints can
    # step outside by a little where a face boundary crosses a light's edge inside one pixel and
    # the point is within a pixel's footprint of that face (a full-face light of strength 0, 1 cm
    # away: -0.076 where the reference gives +0.08, found by tests/test_hard_numbers.py); the
    # projection onto the inputs' range only ever moves such a pixel towards its true value.
    # Only the lights' blocks can step outside (the ambient is a convex mix of the faces'
    # values), so only they are projected: a full-map pass costs more than all of them.
    lo, hi = _value_bounds(cmap, W)
    for i0, i1, j0, j1 in touched:
        blk = out[i0:i1, 3 * j0:3 * j1]  # on the flat (H, 3W) rows: a 3-wide broadcast costs 9x more
        np.maximum(blk, lo[3 * j0:3 * j1], out=blk)
        np.minimum(blk, hi[3 * j0:3 * j1], out=blk)
    _check_finite_map(out, "envmap")
    return out.reshape(H, W, 3)


#: Smallest ratio of the footprint's short to long side used in the coverage formula (below it
#: the trapezoid is a box to within KMIN / 8 of coverage).
_KMIN = 1e-3


def _draw_ambient(out, amb, p, half, psi, H, W, corners) -> None:
    """The six faces' ambient into out (H, 3W) float32: per column a wall colour between the
    ceiling and floor boundary curves, each boundary box-filtered as a straight edge across the
    pixel given its slope (`cuboid_render_jit._cdf` on the few rows within its footprint's reach,
    1 or 0 beyond).
    p, half: the point and half extents (Python floats, local metres); psi (W,) the columns'
    local azimuths; corners: `_corner_positions`, or None when two wall corners share a column
    (the walls are then mixed by azimuth overlap, `_wall_colours`).

    A column holding a wall corner is split at the corner into two parts, each on one wall: the
    part left of the corner (width xc pixels, wall k) takes the column's place and the part
    right of it (1 - xc, wall k - 1) is an extra part column; each part's boundary is a
    straight line through its middle (a footprint xc or 1 - xc wide), so a corner pixel is
    exactly the width-weighted sum of its two parts (the boundary's kink at the corner never
    lies inside a part). The pixel loop is compiled (`cuboid_render_jit.ambient`): in numpy it
    was some sixty calls whose fixed cost was most of the map's time."""
    a, b, c = half
    px, py, pz = p
    if corners is None:
        wall_given = _wall_colours(a, b, px, py, psi, W, amb).astype(np.float32)  # (W, 3)
        psi_parts, width = psi, _ONES(W)
        cols, xc = _NO_CORNERS, _NO_FRACTIONS
    else:
        wall_given = _NO_WALLS
        cols = np.array(corners[0], np.int64)
        xc = np.array(corners[1])
        # the two parts' middle azimuths (psi decreases by dpsi per pixel to the right)
        dpsi = 2 * np.pi / W
        psi_c = psi[cols]
        psi_parts = np.concatenate([psi, psi_c - 0.5 * xc * dpsi])
        psi_parts[cols] = psi_c + (0.5 - 0.5 * xc) * dpsi
        width = np.ones(W + 4)
        width[cols] = xc
        width[W:] = 1.0 - xc
    _jit.ambient(out, amb, px, py, pz, a, b, c, psi_parts, width, H, W, cols, xc, wall_given, _KMIN,
                 _FACE_XMIN, _FACE_XMAX, _FACE_YMIN, _FACE_YMAX)


_NO_CORNERS = np.empty(0, np.int64)
_NO_FRACTIONS = np.empty(0)
_NO_WALLS = np.empty((0, 3), np.float32)


@functools.lru_cache(maxsize=8)
def _ONES(n: int) -> np.ndarray:
    """(n,) float64 ones, read-only (every column a whole pixel wide)."""
    t = np.ones(n)
    t.flags.writeable = False
    return t


def _corner_positions(p, half, rot, W):
    """Where the four vertical wall corners fall in the map: (columns, fractions), lists of 4
    (corner k of _WALLS_CCW, the start of wall k, sits in column cols[k] at xc[k] of its width
    from the column's left edge), or None when two corners share a column (a wall narrower than
    a pixel: `_wall_colours` then mixes by overlap). Plain float math."""
    a, b = float(half[0]), float(half[1])
    px, py = float(p[0]), float(p[1])
    cols, xcs = [], []
    for cx, cy in ((a - px, -b - py), (a - px, b - py), (-a - px, b - py), (-a - px, -b - py)):
        xpos = ((0.5 - (math.atan2(cy, cx) - rot) / (2 * math.pi)) * W) % W
        col = min(int(math.floor(xpos)), W - 1)
        cols.append(col)
        xcs.append(xpos - col)
    if len(set(cols)) < 4:
        return None
    return cols, xcs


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
_FACE_XMIN, _FACE_XMAX, _FACE_YMIN, _FACE_YMAX = (cv.FACE_NAMES.index(f) for f in
                                                  ("wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax"))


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
    if n != 2:
        return _wall_region(dn, n, cs - hs - ps, cs + hs - ps, fs - ps, cs - ps, ct - ht - pt_, ct + ht - pt_,
                            ft - pt_, rot, H, W)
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
    return (i0, i1), _column_slices(math.floor(min(xs)) - 2, math.ceil(max(xs)) + 2, W)


def _wall_region(dn, n, s0, s1, sf, sc, t0, t1, tf, rot, H, W):
    """`_light_region` of a wall light, the same ten points in fewer operations: on a wall the
    horizontal distance and the azimuth depend on s only. dn: signed distance to the wall's
    plane; s0, s1, sf, sc: the rectangle's sides, the point nearest p's foot and the centre
    along s, t0, t1, tf along t, all relative to p (metres); n: the normal's axis (0 or 1)."""
    atan2, hypot = math.atan2, math.hypot
    r0, r1, rf = hypot(dn, s0), hypot(dn, s1), hypot(dn, sf)
    lat = (atan2(t0, r0), atan2(t0, r1), atan2(t1, r0), atan2(t1, r1), atan2(tf, rf), atan2(t0, rf),
           atan2(t1, rf), atan2(tf, r0), atan2(tf, r1))
    i0 = _clip_row(math.floor((0.5 - max(lat) / math.pi) * H) - 2, H)
    i1 = _clip_row(math.ceil((0.5 - min(lat) / math.pi) * H) + 2, H)
    if n == 0:
        az0, az1, psi_c = atan2(s0, dn), atan2(s1, dn), atan2(sc, dn)
    else:
        az0, az1, psi_c = atan2(dn, s0), atan2(dn, s1), atan2(dn, sc)
    two_pi = 2 * math.pi
    x_c = (0.5 - (psi_c - rot) / two_pi) * W
    x0 = x_c - ((az0 - psi_c + math.pi) % two_pi - math.pi) * (W / two_pi)
    x1 = x_c - ((az1 - psi_c + math.pi) % two_pi - math.pi) * (W / two_pi)
    return (i0, i1), _column_slices(math.floor(min(x0, x1)) - 2, math.ceil(max(x0, x1)) + 2, W)


def _column_slices(j0: int, j1: int, W: int) -> list:
    """Columns [j0, j1) of a panorama W wide (integers, j1 > j0) as slices within [0, W): one,
    or two across the seam; all columns when the span is W or more."""
    if j1 - j0 >= W:
        return [(0, W)]
    s0 = j0 % W
    if s0 + (j1 - j0) <= W:
        return [(s0, s0 + j1 - j0)]
    return [(s0, W), (0, s0 + j1 - j0 - W)]


def _draw_light(out, lt: Light, p, half, rot, ux, uy, H, W, rgb, drgb, touched: list) -> None:
    """Add one ceiling or floor light rectangle (wall lights: `_draw_wall_lights`, all at once)
    to `out` (H, 3W) float32 in place: out += coverage x (strength -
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
    area of parallelogram and rectangle (`cuboid_render_jit.exact_cover`, for those pixels
    only). Zero for rays that leave away from
    the plane. Why it is fast: a pixel whose footprint (bounded by a disc or box of its half
    extent) lies wholly inside the rectangle along an axis has coverage 1 there, wholly outside
    0, so the block gets only those cheap tests and the coverage formulas run on the few pixels
    near an edge (gathered flat); the polar cap wholly inside a ceiling / floor light is filled."""
    (i0, i1), slices = _light_region(lt, p, half, rot, H, W)
    n, sgn = FACE_NORMAL[lt.face]
    if n != 2:
        raise AssertionError(f"{lt.face}: wall lights are drawn by _draw_wall_lights")
    # only rows on the face's side of the horizon
    i0, i1 = (i0, min(i1, H // 2)) if sgn > 0 else (max(i0, (H + 1) // 2), i1)
    if i1 <= i0:
        return
    delta = sgn * float(half[n]) - float(p[n])  # signed distance from p to the face plane
    _, sin_t, cos_t, _, _ = _rows(H)
    grow = 0.5 * (1.0 + _KMIN) * (1.0 + 1e-4)  # a bound on a footprint's c1 A per unit (gx + gy)
    e0, e1 = _jit.horizontal_light(out, i0, i1, np.array(slices, np.int64), ux, uy, sin_t, cos_t, H, W, delta,
                                   sgn, float(p[0]) - lt.center[0], float(p[1]) - lt.center[1], lt.extent[0] / 2,
                                   lt.extent[1] / 2, rgb, drgb, _KMIN, _EDGE_EPS, grow)
    if e1 > e0:
        touched.extend((i0 + e0, i0 + e1, j0, j1) for j0, j1 in slices)


def _draw_wall_lights(out, lights, p, half, rot, ux, uy, H, W, touched: list) -> None:
    """Add every wall light (rectangles that do not overlap, `_face_pieces`) to `out` (H, 3W)
    float32: out += coverage x (strength - the wall's ambient), as `_draw_light` defines it,
    over each light's region (`_light_region`, appended to touched), by the compiled loop
    `cuboid_render_jit.wall_lights`.

    Per column (a wall's s is constant down a column, since the box and the map are upright):
    s at the pixel centre and the column's width there give the exact box-filtered coverage
    along s. Per pixel: t at the centre and its footprint (sides from the column and the row
    derivative); wholly inside along t is 1, wholly outside 0, the pixels between (near the top
    or bottom edge) get the 1-D coverage; where they also sit over an s edge (a light's corner)
    the exact area replaces it. Rays leaving away from a wall's plane see 0."""
    spans, rows, params, colours = [], [], [], []  # per column run: (j0, j1); (i0, i1); geometry; drgb
    for lt, n, sgn, drgb in lights:
        (i0, i1), slices = _light_region(lt, p, half, rot, H, W)
        if i1 <= i0:
            continue
        for j0, j1 in slices:
            spans.append((j0, j1))
            rows.append((i0, i1))
            touched.append((i0, i1, j0, j1))
            params.append((n, sgn * float(half[n]) - float(p[n]), lt.center[0], lt.center[1],
                           lt.extent[0] / 2, lt.extent[1] / 2))
            colours.append(drgb)
    if not spans:
        return
    _, _, cos_t, tan_t, _ = _rows(H)
    grow = 0.5 * (1.0 + _KMIN) * (1.0 + 1e-4)  # as in _draw_light: a bound on c1 A per unit (gx + gy)
    _jit.wall_lights(out, np.array(spans, np.int64), np.array(rows, np.int64), np.array(params, np.float64),
                     np.array(colours, np.float32), ux, uy, tan_t, cos_t, float(p[0]), float(p[1]), float(p[2]),
                     H, W, _KMIN, _EDGE_EPS, grow)


def _map_tables(cmap: CuboidMap):
    """What rendering needs of a map that no point changes, cached on the (immutable) map:
    (ambient (6, 3) float64 in FACE_NAMES order, the ceiling / floor pieces as (light, strength
    (3,) float32, strength - ambient (3,) float32), the wall pieces as (light, normal axis, normal
    sign, strength - ambient (3,) float64)), the pieces from `_face_pieces`."""
    got = cmap.__dict__.get("_tables")
    if got is not None:
        return got
    amb = np.array([cmap.ambient[f] for f in cv.FACE_NAMES], dtype=np.float64)
    amb.flags.writeable = False
    horizontal, walls = [], []
    for lt in _face_pieces(cmap):
        n, sgn = FACE_NORMAL[lt.face]
        drgb = np.asarray(lt.strength, dtype=np.float64) - amb[cv.FACE_NAMES.index(lt.face)]
        if n == 2:
            horizontal.append((lt, np.asarray(lt.strength, dtype=np.float32), drgb.astype(np.float32)))
        else:
            walls.append((lt, n, sgn, drgb))
    tables = (amb, tuple(horizontal), tuple(walls))
    object.__setattr__(cmap, "_tables", tables)  # not a field: equality and JSON ignore it
    return tables


def _value_bounds(cmap: CuboidMap, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi), each (3 * width,) float32: the least and greatest radiance per channel of the
    map's faces' ambients and lights' strengths (what any pixel, a box-filtered mean, lies
    between), tiled along a flat row of a map `width` pixels wide; cached on the map per width
    as `_map_tables` is."""
    cache = cmap.__dict__.get("_bounds")
    if cache is None:
        cache = {}
        object.__setattr__(cmap, "_bounds", cache)  # not a field: equality and JSON ignore it
    got = cache.get(width)
    if got is None:
        amb = _map_tables(cmap)[0]  # (6, 3), FACE_NAMES order
        vals = np.concatenate([amb, np.asarray([lt.strength for lt in cmap.lights], np.float64).reshape(-1, 3)])
        got = (np.tile(vals.min(axis=0).astype(np.float32), width),
               np.tile(vals.max(axis=0).astype(np.float32), width))
        cache[width] = got
    return got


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
