"""Compiled loops of `cuboidmaps.cuboid_render` (numba, cached on disk, no threads, no fast-math):
the per-pixel passes whose numpy form cost mostly per-call overhead at 128 x 256 (about 1.5 us a
call, a few hundred calls a map). Each follows the numpy formula it replaced operation for
operation in the same precision (float32 where the map is float32; they agreed to 3e-5 of the
range over random boxes, points and lights, commits 2e7e577..c9077d4); tests/test_cuboidmap_exact.py
checks them against the supersampled reference.

- `ambient`: the six faces' ambient into a map (`cuboid_render._draw_ambient`'s kernel).
- `exact_cover`: the exact area of pixel footprints and light rectangles, for the pixels whose
  footprint crosses edges of both axes (a product of two 1-D coverages is not the area there).
- `wall_lights`, `horizontal_light`: the lights' passes (`cuboid_render._draw_wall_lights`,
  `_draw_light`).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

_F0_5 = np.float32(0.5)
_F1 = np.float32(1.0)
_F0 = np.float32(0.0)


@njit(cache=True)
def _cdf(u, k, c1, inv2k):
    """P(X + k Y < u) for X, Y uniform on [-1/2, 1/2] (float32 scalars): the box filter of a
    straight edge whose footprint is a parallelogram of sides 1 and k (0 < k <= 1; c1 = (1 + k)
    / 2, inv2k = 1 / (2 k)), u the distance to the edge in units of the long side. Piecewise
    quadratic, exact."""
    q = c1 - abs(u)
    if q < _F0:
        q = _F0
    m = min(q, k)
    q -= m
    m *= m
    m *= inv2k
    q += m
    q = _F0_5 - q
    if u < _F0:
        q = -q
    return q + _F0_5


@njit(cache=True)
def ambient(out, amb, px, py, pz, a, b, c, psi, width, H, W, corner_cols, xc, wall_given, kmin,
            face_xmin, face_xmax, face_ymin, face_ymax):
    """The six faces' ambient into out (H, 3W) float32 (the flat map layout).

    amb (6, 3) float64 in FACE_NAMES order (floor 0, ceiling 1); (px, py, pz) the point and
    (a, b, c) the half extents, cuboid-local metres; psi (n,) float64 the local azimuth of each
    part column and width (n,) its width in pixels: the W map columns, then (when corner_cols
    (4,) int64 is not empty) one extra part per wall corner, the right part of column
    corner_cols[k] (1 - xc[k] wide), the column itself standing for the left part (xc[k] wide);
    wall_given (W, 3) float32: each column's wall colour when there are no corner parts (two
    corners in one column), else unused (each part takes the wall its middle sees).

    Per part: the horizontal distance r to the walls and |dr/dpsi|, each boundary's row yb and
    |d row / d column| x width (the footprint along the curve), the 1-D box-filter coverage
    `_cdf` on the rows within its reach (+ 1), exactly 1 or 0 beyond. A corner column is
    right + (left - right) x xc."""
    n = psi.shape[0]
    f32 = np.float32
    lo = np.empty((2, n), np.int64)
    hi = np.empty((2, n), np.int64)
    yb = np.empty((2, n), np.float32)
    ia = np.empty((2, n), np.float32)
    kk = np.empty((2, n), np.float32)
    c1 = np.empty((2, n), np.float32)
    ik = np.empty((2, n), np.float32)
    wall = np.empty((n, 3), np.float32)
    dcol = np.empty((2, n, 3), np.float32)
    ceil = np.empty(3, np.float32)
    floor = np.empty(3, np.float32)
    for ch in range(3):
        ceil[ch] = f32(amb[1, ch])
        floor[ch] = f32(amb[0, ch])
    two_h_w = 2.0 * H / W
    use_given = corner_cols.shape[0] == 0
    for j in range(n):
        ux = math.cos(psi[j])
        uy = math.sin(psi[j])
        aux = abs(ux)
        auy = abs(uy)
        rx = abs(math.copysign(a, ux) - px) / max(aux, 1e-300)
        ry = abs(math.copysign(b, uy) - py) / max(auy, 1e-300)
        if rx <= ry:
            r = rx
            dr = auy / aux * r
            face = face_xmax if ux >= 0 else face_xmin
        else:
            r = ry
            dr = aux / auy * r
            face = face_ymax if uy >= 0 else face_ymin
        for s in range(2):
            dz = c - pz if s == 0 else -c - pz
            ybs = H * (0.5 - math.atan2(dz, r) / np.pi)
            slope = abs(two_h_w * dz * dr / (r * r + dz * dz)) * width[j]
            A = max(slope, 1.0)
            mn = min(slope, 1.0)
            k32 = f32(max(mn / A, kmin))
            yb[s, j] = f32(ybs)
            ia[s, j] = f32(1.0 / A)
            kk[s, j] = k32
            c1[s, j] = _F0_5 + _F0_5 * k32
            ik[s, j] = _F0_5 / k32
            reach = 0.5 * (A + max(mn, kmin * A)) + 1.0  # c1 A (the formula's extent) + a row
            lo[s, j] = min(max(int(math.floor(ybs - reach - 0.5)), 0), H)
            hi[s, j] = min(max(int(math.floor(ybs + reach - 0.5)) + 1, 0), H)
        for ch in range(3):
            w = wall_given[j, ch] if use_given else f32(amb[face, ch])
            wall[j, ch] = w
            dcol[0, j, ch] = ceil[ch] - w
            dcol[1, j, ch] = floor[ch] - w
    corner_of = np.full(W, -1, np.int64)
    xc32 = np.empty(corner_cols.shape[0], np.float32)
    for q in range(corner_cols.shape[0]):
        corner_of[corner_cols[q]] = q
        xc32[q] = f32(xc[q])
    # rows above every ceiling band, between the bands and below every floor band are one
    # row template each (a row-major copy; walking a column strides 3W floats and costs far
    # more); the bands' rows pixel by pixel
    c_top, c_bot, f_top, f_bot = H, 0, H, 0
    for j in range(n):
        c_top = min(c_top, lo[0, j])
        c_bot = max(c_bot, hi[0, j])
        f_top = min(f_top, lo[1, j])
        f_bot = max(f_bot, hi[1, j])
    ceil_row = np.empty(3 * W, np.float32)
    floor_row = np.empty(3 * W, np.float32)
    wall_row = np.empty(3 * W, np.float32)
    for j in range(W):
        q = corner_of[j]
        for ch in range(3):
            ceil_row[3 * j + ch] = ceil[ch]
            floor_row[3 * j + ch] = floor[ch]
            w = wall[j, ch]
            if q >= 0:
                right = wall[W + q, ch]
                w = right + (w - right) * xc32[q]
            wall_row[3 * j + ch] = w
    for i in range(H):
        if i < c_top and i < f_top:
            out[i, :] = ceil_row
            continue
        if i >= f_bot and i >= c_bot:
            out[i, :] = floor_row
            continue
        if c_bot <= i < f_top:
            out[i, :] = wall_row
            continue
        y = f32(i) + _F0_5
        orow = out[i]
        for j in range(W):
            q = corner_of[j]
            # the left (or only) part, then for a corner column the right part: coverages
            # (1 or 0 beyond a band's rows), the pixel's value, folded by the parts' widths
            for part in range(2 if q >= 0 else 1):
                jj = j if part == 0 else W + q
                if i < lo[0, jj]:
                    cc = _F1
                elif i >= hi[0, jj]:
                    cc = _F0
                else:
                    cc = _cdf((yb[0, jj] - y) * ia[0, jj], kk[0, jj], c1[0, jj], ik[0, jj])
                if i < lo[1, jj]:
                    cf = _F0
                elif i >= hi[1, jj]:
                    cf = _F1
                else:
                    cf = _cdf((y - yb[1, jj]) * ia[1, jj], kk[1, jj], c1[1, jj], ik[1, jj])
                if cf == _F0 and cc == _F1:
                    v0, v1, v2 = ceil[0], ceil[1], ceil[2]
                elif cf == _F0 and cc == _F0:
                    v0, v1, v2 = wall[jj, 0], wall[jj, 1], wall[jj, 2]
                elif cf == _F1 and cc == _F0:
                    v0, v1, v2 = floor[0], floor[1], floor[2]
                elif cf == _F0:
                    v0 = cc * dcol[0, jj, 0] + wall[jj, 0]
                    v1 = cc * dcol[0, jj, 1] + wall[jj, 1]
                    v2 = cc * dcol[0, jj, 2] + wall[jj, 2]
                else:
                    v0 = (cc * dcol[0, jj, 0] + cf * dcol[1, jj, 0]) + wall[jj, 0]
                    v1 = (cc * dcol[0, jj, 1] + cf * dcol[1, jj, 1]) + wall[jj, 1]
                    v2 = (cc * dcol[0, jj, 2] + cf * dcol[1, jj, 2]) + wall[jj, 2]
                if part == 1:
                    x = xc32[q]
                    v0 = v0 + (orow[3 * j] - v0) * x
                    v1 = v1 + (orow[3 * j + 1] - v1) * x
                    v2 = v2 + (orow[3 * j + 2] - v2) * x
                orow[3 * j] = v0
                orow[3 * j + 1] = v1
                orow[3 * j + 2] = v2


@njit(cache=True)
def exact_cover(es, et, g1s, g1t, g2s, g2t, hs, ht):
    """Exact coverage, (M,) float32 in [0, 1], of the rectangles |s| <= hs, |t| <= ht by the
    pixel footprints {(es, et) + X g1 + Y g2 : X, Y in [-1/2, 1/2]} (parallelograms; all (M,)
    float64): the area of parallelogram and rectangle over the parallelogram's area
    (`_exact1` per pixel)."""
    M = es.shape[0]
    out = np.empty(M, np.float32)
    a = np.empty(4)
    b = np.empty(4)
    x = np.empty(14)
    for m in range(M):
        out[m] = _exact1(es[m], et[m], g1s[m], g1t[m], g2s[m], g2t[m], hs[m], ht[m], a, b, x)
    return out


@njit(cache=True)
def _exact1(es, et, g1s, g1t, g2s, g2t, hs, ht, a, b, x):
    """`exact_cover` of one pixel (float64 scalars; a, b (4,), x (14,) float64 scratch), float32.

    In footprint coordinates the coverage is the area of the unit square where both
    |es + X g1s + Y g2s| <= hs and |et + X g1t + Y g2t| <= ht: for each X the Y interval
    [max(-1/2, Ls, Lt), min(1/2, Us, Ut)] between four lines in X (L, U of each axis). Its length
    is piecewise linear in X with kinks only where two of those lines or a line and +-1/2 meet,
    so the trapezoid rule over all those points (clipped to [-1/2, 1/2], sorted) is exact. A
    coefficient of Y below 1e-7 of the footprint's size is taken as that (a shear of 1e-7: a
    wall's row derivative has no s part), so every axis gives two lines; a degenerate footprint
    then takes the point coverage of its centre."""
    tiny = max(1e-7 * (abs(g1s) + abs(g1t) + abs(g2s) + abs(g2t)), 1e-200)
    for axis in range(2):
        if axis == 0:
            e, h, c1, c2 = es, hs, g1s, g2s
        else:
            e, h, c1, c2 = et, ht, g1t, g2t
        if abs(c2) < tiny:
            c2 = math.copysign(tiny, c2)
        inv = 1.0 / c2
        q = -e * inv            # the axis's centre line in Y, at X = 0
        w = h * abs(inv)        # half its width in Y
        a[2 * axis] = q - w     # lines Y = a + b X: L_s, U_s, L_t, U_t
        a[2 * axis + 1] = q + w
        b[2 * axis] = -c1 * inv
        b[2 * axis + 1] = -c1 * inv
    # kinks: each line meets +-1/2, the lines meet each other (L_s = L_t, U_s = U_t,
    # L_s = U_t, L_t = U_s), and the ends; a pair that never meets adds the point 0
    n = 0
    for r in range(4):
        for y in (0.5, -0.5):
            x[n] = (y - a[r]) / b[r] if b[r] != 0.0 else 0.0
            n += 1
    for r, s in ((0, 2), (1, 3), (0, 3), (2, 1)):
        d = b[r] - b[s]
        x[n] = (a[s] - a[r]) / d if d != 0.0 else 0.0
        n += 1
    x[n] = -0.5
    x[n + 1] = 0.5
    for r in range(14):
        x[r] = min(max(x[r], -0.5), 0.5)
    x.sort()
    area = 0.0
    prev = 0.0
    for r in range(14):
        lo = max(max(a[0] + b[0] * x[r], a[2] + b[2] * x[r]), -0.5)
        up = min(min(a[1] + b[1] * x[r], a[3] + b[3] * x[r]), 0.5)
        length = max(up - lo, 0.0)  # the Y interval's length at this point
        if r > 0:
            area += (length + prev) * (x[r] - x[r - 1])
        prev = length
    return np.float32(min(max(0.5 * area, 0.0), 1.0))


@njit(cache=True)
def _interval_cov1(e, hw, gx, gy, kmin):
    """Coverage in [0, 1] of |e| <= hw by a pixel whose footprint has sides gx, gy along the axis
    (e: the pixel centre's offset from the interval's centre; float32 scalars): F((hw - e) / A) +
    F((hw + e) / A) - 1 with A the long side and k = short / long floored at kmin, one term when
    the footprint is narrower than hw."""
    A = max(gx, gy)
    k = min(gx, gy)
    A = max(A, np.float32(1e-30))
    k /= A
    k = max(k, np.float32(kmin))
    inv_a = _F1 / A
    c1 = k * _F0_5 + _F0_5
    inv2k = _F0_5 / k
    a = abs(e)
    if A <= hw:  # then the far edge's term is 1: one edge
        return _cdf((hw - a) * inv_a, k, c1, inv2k)
    h = hw * inv_a
    a *= inv_a
    c = _cdf(h - a, k, c1, inv2k) + _cdf(h + a, k, c1, inv2k) - _F1
    return max(c, _F0)


@njit(cache=True)
def wall_lights(out, spans, rows, par, rgb, ux, uy, tan_t, cos_t, px, py, pz, H, W, kmin, edge_eps, grow):
    """Add wall lights (rectangles that do not overlap) to out (H, 3W) float32 in place, as
    `cuboid_render._draw_wall_lights` defines the coverage: per column run k, columns
    spans[k] = (j0, j1) and rows rows[k] = (i0, i1) of one light, par[k] = (normal axis, signed
    distance to the wall's plane, centre s, centre t, half extents s, t) float64, rgb[k] (3,)
    float32 its strength - the wall's ambient; ux, uy (W,) float64 the columns' local direction,
    tan_t, cos_t (H,) float64 the rows' latitude trig; (px, py, pz) the point.

    Per column: s at the pixel centre and the column's width there (s is constant down a
    column) give the box-filtered coverage along s. Per pixel: t and its footprint; wholly
    inside along t 1, outside 0, near the top or bottom edge `_interval_cov1`, and over an s
    edge too (a light's corner) the exact area `_exact1`. Rays leaving away from the plane see 0."""
    f32 = np.float32
    dpsi = 2 * np.pi / W
    dth = np.pi / H
    a = np.empty(4)
    b = np.empty(4)
    x = np.empty(14)
    for k in range(spans.shape[0]):
        n = par[k, 0]
        delta = par[k, 1]
        cs, ct, hs, ht = par[k, 2], par[k, 3], par[k, 4], par[k, 5]
        ht32 = f32(ht)
        ad = abs(delta)
        off_t = f32(pz - ct)
        for j in range(spans[k, 0], spans[k, 1]):
            un = ux[j] if n == 0 else uy[j]  # along the wall's normal axis
            um = uy[j] if n == 0 else ux[j]  # along its s axis
            if not delta * un > 0:
                continue
            inv = 1.0 / un
            es = (py if n == 0 else px) + delta * um * inv - cs
            inv2 = inv * inv
            fw = inv2 * (ad * dpsi)  # the column's width along s
            hi = min(es + 0.5 * fw, hs)
            lo = max(es - 0.5 * fw, -hs)
            cov_s = f32(min(max((hi - lo) / fw, 0.0), 1.0))
            if cov_s == _F0:
                continue
            part_s = edge_eps < cov_s < 1 - edge_eps
            gxc = f32(ad * abs(um) * inv2)
            gyc = f32(ad * abs(inv))
            gxg = gxc * f32(grow)
            gyg = gyc * f32(grow)
            dinv = f32(delta * inv)
            g1s = delta * inv2 * dpsi
            for i in range(rows[k, 0], rows[k, 1]):
                tt = tan_t[i]
                row_x = f32(abs(tt) * dpsi)
                row_y = f32(dth / (cos_t[i] * cos_t[i]))
                et = f32(tt) * dinv
                et += off_t
                hf = row_x * gxg + row_y * gyg
                aet = abs(et)
                if aet <= ht32 - hf:
                    cov = cov_s  # wholly inside along t
                elif aet < ht32 + hf:
                    c_t = _interval_cov1(et, ht32, row_x * gxc, row_y * gyc, kmin)
                    if part_s and (c_t - c_t * c_t) > f32(edge_eps * edge_eps):
                        # over edges of both axes: the exact area, from the derivatives of
                        # (s, t) along the column and the row (a row has no s part)
                        g1t = g1s * tt * um
                        g2t = delta * inv * dth / (cos_t[i] * cos_t[i])
                        cov = _exact1(es, np.float64(et), g1s, g1t, 0.0, g2t, hs, ht, a, b, x)
                    else:
                        cov = c_t * cov_s
                else:
                    continue
                for ch in range(3):
                    out[i, 3 * j + ch] += cov * rgb[k, ch]


@njit(cache=True)
def horizontal_light(out, i0, i1, slices, ux, uy, sin_t, cos_t, H, W, delta, sgn, ds, dt, hs, ht, rgb, drgb,
                     kmin, edge_eps, grow):
    """Add one ceiling (sgn 1) or floor (sgn -1) light to out (H, 3W) float32 in place, as
    `cuboid_render._draw_light` defines the coverage, over rows [i0, i1) (already on the face's
    side of the horizon) and the column runs slices (S, 2) int64. delta: signed distance from
    the point to the face's plane; (ds, dt) = the point's (x, y) - the light's centre; hs, ht its
    half extents (metres); rgb (3,) float32 its strength, drgb its strength - the face's
    ambient. Returns (e0, e1): rows [i0 + e0, i0 + e1) got per-pixel work (the rows between
    them and the pole, the polar cap wholly inside the light, were set to rgb).

    Per pixel: the hit point (s, t) of the centre ray and its footprint (a parallelogram from the
    analytic derivatives along the column and the row); wholly inside along both axes 1, surely
    outside 0; else the 1-D coverage per axis (`_interval_cov1`), their product, or where both
    are fractional (a corner, or a light smaller than a pixel) the exact area `_exact1`."""
    f32 = np.float32
    dpsi = 2 * np.pi / W
    dth = np.pi / H
    ad = abs(delta)
    m = i1 - i0
    # rows (from the pole) whose whole ring of footprints lies inside the rectangle
    full = 0
    d_edge = min(hs - abs(ds), ht - abs(dt))
    if d_edge > 0:
        for r in range(m):
            i = i0 + r if sgn > 0 else i1 - 1 - r
            st = sin_t[i]
            cot = cos_t[i] / st
            if abs(delta * cot) + abs(cot) * (ad * dpsi) + ad * dth / (st * st) <= d_edge:
                full += 1
            else:
                break
    e0, e1 = (full, m) if sgn > 0 else (0, m - full)
    c0, c1 = (i0, i0 + full) if sgn > 0 else (i1 - full, i1)
    hs32, ht32 = f32(hs), f32(ht)
    off_s, off_t = f32(ds), f32(dt)
    a = np.empty(4)
    b = np.empty(4)
    x = np.empty(14)
    for q in range(slices.shape[0]):
        for i in range(c0, c1):
            for j in range(slices[q, 0], slices[q, 1]):
                for ch in range(3):
                    out[i, 3 * j + ch] = rgb[ch]
        for i in range(i0 + e0, i0 + e1):
            st = sin_t[i]
            cot = cos_t[i] / st
            ra = abs(cot) * (ad * dpsi)   # |d hit / d column| per unit |u'|
            rb = ad * dth / (st * st)     # |d hit / d row| per unit |u|
            rc = f32(delta * cot)
            # the footprint's sides along s and t are at most hypot(ra, rb): one bound per row
            hf = f32(math.hypot(ra, rb) * grow)
            ra32, rb32 = f32(ra), f32(rb)
            for j in range(slices[q, 0], slices[q, 1]):
                cx, cy = f32(ux[j]), f32(uy[j])
                es = rc * cx + off_s
                et = rc * cy + off_t
                aes, aet = abs(es), abs(et)
                if aes <= hs32 - hf and aet <= ht32 - hf:
                    cov = _F1
                elif aes < hs32 + hf and aet < ht32 + hf:
                    ax, ay = abs(cx), abs(cy)
                    c_s = _interval_cov1(es, hs32, ra32 * ay, rb32 * ax, kmin)
                    c_t = _interval_cov1(et, ht32, ra32 * ax, rb32 * ay, kmin)
                    if (c_s - c_s * c_s) * (c_t - c_t * c_t) > f32(edge_eps * edge_eps):
                        cov = _exact1(np.float64(es), np.float64(et), ra * -uy[j], ra * ux[j], rb * ux[j], rb * uy[j],
                                      hs, ht, a, b, x)
                    else:
                        cov = c_s * c_t
                else:
                    continue
                for ch in range(3):
                    out[i, 3 * j + ch] += cov * drgb[ch]
    return e0, e1
