"""Exact box filtering of lights and corners (issue 15, item 1): abutting, nested, full-face and
corner cases against the brute-force reference, supersampled densely at the pixels that matter:
max error <= 1 % of the local contrast at 128 x 256."""
import math

import numpy as np
import pytest
from scipy.ndimage import maximum_filter, minimum_filter

from cuboidmaps import conventions as cv
from cuboidmaps.cuboidmap import CuboidMap, Light, _face_pieces, render_envmap, render_envmap_reference

H, W = 128, 256
POINT = (0.3, -0.4, 1.2)


def box(lights=()):
    """4 x 3 x 3 m, a different ambient per face (1..6), lights of 30 / 60."""
    return CuboidMap(centre=(0, 0, 1.5), yaw=0.2, size=(4, 3, 3),
                     ambient={f: (float(i + 1),) * 3 for i, f in enumerate(cv.FACE_NAMES)}, lights=tuple(lights))


CASES = {
    "corners_ambient_only": box(),
    "abutting_wall_lights": box([Light("wall_xmax", (-0.5, 0.2), (1.0, 1.2), (30,) * 3),
                                 Light("wall_xmax", (0.5, 0.2), (1.0, 1.2), (30,) * 3)]),
    "abutting_ceiling_lights": box([Light("ceiling", (-0.5, 0.2), (1.0, 1.2), (30,) * 3),
                                    Light("ceiling", (0.5, 0.2), (1.0, 1.2), (30,) * 3)]),
    "nested_sharing_an_edge": box([Light("ceiling", (0, 0), (2, 2), (30,) * 3),
                                   Light("ceiling", (0.5, 0), (1, 1), (60,) * 3)]),
    "full_height_wall_light": box([Light("wall_ymax", (0, 0), (4, 3), (30,) * 3)]),
    "whole_ceiling_light": box([Light("ceiling", (0, 0), (4, 3), (30,) * 3)]),
}


def _corner_pixels(m: CuboidMap, point=POINT):
    """Pixels holding the projections of the box's 8 corners and their neighbours."""
    p = m.to_local(m.clamp_point(point))
    out = set()
    for c in np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * m.half:
        d = (c - p) @ m.rotation.T  # local -> world direction (map yaw 0)
        x, y = cv.direction_to_pixel(d / np.linalg.norm(d), H, W)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                out.add((int(np.clip(math.floor(y) + di, 0, H - 1)), int((math.floor(x) + dj) % W)))
    return out


def _worst_error(m: CuboidMap, point=POINT) -> float:
    """The largest |render_envmap - dense reference| / local contrast over the pixels that
    matter (channel 0, H x W): the 40 worst by an 8 x 8 supersample and every box corner's
    neighbourhood, each against a 96 x 96 supersample; pixels flat in their 3 x 3 neighbourhood
    are checked to equal the reference outright."""
    ours = render_envmap(m, point, H, W)[..., 0]
    coarse = render_envmap_reference(m, point, H, W, supersample=8)[..., 0]
    contrast = maximum_filter(coarse, 3, mode="wrap") - minimum_filter(coarse, 3, mode="wrap")
    # pixels flat in a 3 x 3 neighbourhood are exact trivially (checked below); of the rest, the
    # worst by the coarse reference and every box corner get a dense 96 x 96 supersample
    edge = contrast > 0
    assert np.allclose(ours[~edge], coarse[~edge], rtol=1e-5)
    score = np.where(edge, np.abs(ours - coarse) / np.maximum(contrast, 1e-12), -1.0)
    worst = {tuple(int(v) for v in np.unravel_index(k, score.shape)) for k in np.argsort(score.ravel())[-40:]}
    errs = []
    for i, j in sorted(worst | _corner_pixels(m, point)):
        ref = render_envmap_reference(m, point, H, W, supersample=96, region=(i, i + 1, j, j + 1))[0, 0, 0]
        local = max(float(contrast[i, j]), 1e-5 * abs(ref))
        errs.append(abs(float(ours[i, j]) - ref) / local)
    return max(errs)


@pytest.mark.parametrize("name", sorted(CASES))
def test_exact_against_dense_reference(name):
    err = _worst_error(CASES[name])
    assert err <= 0.01, (name, err)


def test_abutting_equal_lights_leave_no_seam():
    one = box([Light("wall_xmax", (0.0, 0.2), (2.0, 1.2), (30,) * 3)])
    two = CASES["abutting_wall_lights"]
    for pt in (POINT, (1.2, 0.4, 1.9)):
        assert np.allclose(render_envmap(two, pt, H, W), render_envmap(one, pt, H, W), rtol=1e-5, atol=1e-4)


def test_overlapping_lights_are_cut_apart_later_on_top():
    nested = CASES["nested_sharing_an_edge"]
    pieces = _face_pieces(nested)
    area = sum(lt.extent[0] * lt.extent[1] for lt in pieces)
    assert area == pytest.approx(4.0)  # the outer light's area, nothing counted twice
    for a in pieces:
        for b in pieces:
            if a is not b:
                ox = min(a.center[0] + a.extent[0] / 2, b.center[0] + b.extent[0] / 2) - max(
                    a.center[0] - a.extent[0] / 2, b.center[0] - b.extent[0] / 2)
                oy = min(a.center[1] + a.extent[1] / 2, b.center[1] + b.extent[1] / 2) - max(
                    a.center[1] - a.extent[1] / 2, b.center[1] - b.extent[1] / 2)
                assert ox <= 1e-12 or oy <= 1e-12
    inner = [lt for lt in pieces if lt.strength == (60.0,) * 3]
    assert len(inner) == 1 and inner[0].extent == (1.0, 1.0)


def test_full_face_lights_hide_the_face_ambient():
    """A light over a whole face reads as that face with the light's value as its ambient, to 1 %
    of the contrast (the two differ only in how a pixel's boundary is linearised): the face's own
    ambient does not leak in at its edges."""
    for name, face in (("full_height_wall_light", "wall_ymax"), ("whole_ceiling_light", "ceiling")):
        m = CASES[name]
        lit = render_envmap(m, POINT, H, W)
        same = render_envmap(m.with_lights(()).__class__(
            centre=m.centre, yaw=m.yaw, size=m.size, lights=(),
            ambient={**m.ambient, face: (30.0,) * 3}), POINT, H, W)
        contrast = 30.0 - 1.0  # the light against the darkest neighbouring ambient
        assert np.abs(lit - same).max() <= 0.01 * contrast, name


def test_wall_corner_columns_against_a_dense_reference():
    """A column holding a vertical wall corner is drawn as its two parts, each on its own wall
    with its own ceiling and floor line; every pixel of the four corner columns matches a
    64 x 64 supersample to 2.5 % of the faces' range (the earlier separate corner redraw was off
    by 15 % here; what is left, 2 %, is the lines' curvature within a pixel near the poles, which
    a per-part straight line does not follow)."""
    amb = {"floor": 3.3, "ceiling": 2.0, "wall_xmin": 2.3, "wall_xmax": 0.7, "wall_ymin": 4.6, "wall_ymax": 0.7}
    m = CuboidMap(centre=(0, 0, 0), yaw=0.0, size=(2.46, 4.49, 4.8), ambient={f: (v,) * 3 for f, v in amb.items()})
    point, h, w = (1.14, -2.07, -0.41), 64, 128
    ours = render_envmap(m, point, h, w)[..., 0]
    cols = set()
    for cx, cy in ((1.23, 2.245), (1.23, -2.245), (-1.23, 2.245), (-1.23, -2.245)):  # the vertical edges
        d = np.array([cx - point[0], cy - point[1], 0.0])
        cols.add(int(math.floor(cv.direction_to_pixel(d / np.linalg.norm(d), h, w)[0])) % w)
    assert len(cols) == 4
    for j in sorted(cols):
        ref = render_envmap_reference(m, point, h, w, supersample=64, region=(0, h, j, j + 1))[:, 0, 0]
        assert np.abs(ours[:, j] - ref).max() <= 0.025 * (4.6 - 0.7), j


def test_exact_cover_known_areas_and_a_dense_count():
    """cuboid_render_jit.exact_cover: the area of footprint (a parallelogram) and rectangle over
    the footprint's area. Known answers: a unit square centred on the rectangle's corner (1/4),
    half over an edge (1/2), wholly inside (1), a footprint wider than the light (the light's
    share), a degenerate footprint (a segment: the part of it inside); then random sheared
    footprints, wider and narrower than the rectangle, against a 1000 x 1000 count."""
    from cuboidmaps.cuboid_render_jit import exact_cover

    def cover(*cols):
        return exact_cover(*(np.asarray(c, np.float64) for c in cols))

    # es, et, g1s, g1t, g2s, g2t, hs, ht
    got = cover([1.0, 1.0, 0.0, 0.0, 0.0, 0.2], [1.0, 0.0, 0.0, 0.0, 0.0, 0.0], [1, 1, 1, 4, 1, 1],
                [0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0], [1, 1, 1, 1, 0, 0], [1, 1, 2, 1, 0.3, 1], [1, 1, 2, 1, 1, 1])
    assert np.allclose(got, [0.25, 0.5, 1.0, 0.5, 0.6, 1.0], atol=1e-6)
    rng = np.random.default_rng(7)
    n = 40
    es, et = rng.normal(0, 1, n), rng.normal(0, 1, n)
    g = rng.normal(0, 0.6, (4, n))
    g[2, :10] = 0.0  # a wall's row derivative: no s part
    hs, ht = rng.uniform(0.1, 1.5, n), rng.uniform(0.1, 1.5, n)
    got = cover(es, et, *g, hs, ht)
    u = (np.arange(1000) + 0.5) / 1000 - 0.5
    X, Y = np.meshgrid(u, u)
    for k in range(n):
        s = es[k] + X * g[0, k] + Y * g[2, k]
        t = et[k] + X * g[1, k] + Y * g[3, k]
        assert got[k] == pytest.approx(((np.abs(s) <= hs[k]) & (np.abs(t) <= ht[k])).mean(), abs=4e-3), k
