"""Rendering a cuboid map to an equirect environment map (thesis §3.4): `render_envmap` (fast,
analytic box filtering) and `render_envmap_reference` (brute force, the definition it meets).
The representation is `cuboidmaps.cuboidmap` (which re-exports these names).

How a pixel is computed (docs/cuboidmaps.md has the long form): the ambient of the six faces
(face boundaries box-filtered as straight edges across the pixel; the four wall-corner columns
split per wall), then each light added as coverage x (strength - its face's ambient) over
rectangles cut so that none overlap (`_face_pieces`), with the exact area of footprint and
rectangle where a footprint crosses edges of both axes (`_exact_cover`).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from . import conventions as cv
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
            cov = _interval_cov(es, f32(hs), np.multiply.outer(a_, ay), np.multiply.outer(b_, ax))
            cov_t = _interval_cov(et, f32(ht), np.multiply.outer(a_, ax), np.multiply.outer(b_, ay))
            both = _both_fractional(cov, cov_t)
            cov *= cov_t
            if both is not None:  # footprints over edges of both axes: the exact area there
                ri, cj = both
                exact.append((i0 + e0 + ri, j0 + cj, cov[ri, cj], drgb, hs, ht, es[ri, cj], et[ri, cj],
                              ra[e0 + ri] * -uy[j0 + cj], ra[e0 + ri] * ux[j0 + cj],
                              rb[e0 + ri] * ux[j0 + cj], rb[e0 + ri] * uy[j0 + cj]))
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
        any_part_s = bool(part_s.any())
        part_s = part_s.astype(f32)
        for r0, r1 in ((0, a), (b, i1 - i0)) if b > a else ((0, i1 - i0),):
            if r1 <= r0:
                continue
            et = np.multiply.outer((delta * tt[r0:r1]).astype(f32), inv.astype(f32))
            et += f32(p[2] - ct)
            gx = np.multiply.outer((np.abs(tt[r0:r1]) * (ad * dpsi)).astype(f32), gxc.astype(f32))
            gy = np.multiply.outer((ad * dth / (ctt[r0:r1] * ctt[r0:r1])).astype(f32), gyc.astype(f32))
            cov = _interval_cov(et, f32(ht), gx, gy)
            both = _both_fractional(cov, part_s[None, :], b_is_mask=True) if any_part_s else None
            if both is not None:
                ri, cj = both
                et_b = et[ri, cj].astype(np.float64)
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


def _both_fractional(cov_a, cov_b, b_is_mask: bool = False):
    """Indices (rows, cols) of the pixels whose coverages along both axes lie strictly inside
    (0, 1) (cov_a, cov_b float32 broadcasting to the block; with b_is_mask, cov_b is already a
    0 / 1 mask of the columns over an edge), or None: where the footprint crosses edges of both
    axes, a product of the two 1-D coverages is not the area."""
    x = cov_a * cov_a
    np.subtract(cov_a, x, out=x)       # c (1 - c): 0 exactly at 0 and 1
    x *= cov_b if b_is_mask else cov_b - cov_b * cov_b
    nz = np.nonzero(x > np.float32(_EDGE_EPS * _EDGE_EPS))
    return nz if nz[0].size else None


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
    if len(exact) == 1:
        cat = [np.asarray(x, np.float64) for x in exact[0][6:]]
        rows, cols, prod = exact[0][:3]
    else:
        cat = [np.concatenate([e[k] for e in exact]) for k in range(6, 12)]
        rows = np.concatenate([e[0] for e in exact])
        cols = np.concatenate([e[1] for e in exact])
        prod = np.concatenate([e[2] for e in exact])
    hs = np.repeat(np.array([e[4] for e in exact]), n)
    ht = np.repeat(np.array([e[5] for e in exact]), n)
    cov = _exact_cover(*cat, hs, ht)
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
