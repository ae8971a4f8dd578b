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


def _corner_pixels(m: CuboidMap):
    """Pixels holding the projections of the box's 8 corners and their neighbours."""
    p = m.to_local(POINT)
    out = set()
    for c in np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * m.half:
        d = (c - p) @ m.rotation.T  # local -> world direction (map yaw 0)
        x, y = cv.direction_to_pixel(d / np.linalg.norm(d), H, W)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                out.add((int(np.clip(math.floor(y) + di, 0, H - 1)), int((math.floor(x) + dj) % W)))
    return out


@pytest.mark.parametrize("name", sorted(CASES))
def test_exact_against_dense_reference(name):
    m = CASES[name]
    ours = render_envmap(m, POINT, H, W)[..., 0]
    coarse = render_envmap_reference(m, POINT, H, W, supersample=8)[..., 0]
    contrast = maximum_filter(coarse, 3, mode="wrap") - minimum_filter(coarse, 3, mode="wrap")
    # pixels flat in a 3 x 3 neighbourhood are exact trivially (checked below); of the rest, the
    # worst by the coarse reference and every box corner get a dense 96 x 96 supersample
    edge = contrast > 0
    assert np.allclose(ours[~edge], coarse[~edge], rtol=1e-5)
    score = np.where(edge, np.abs(ours - coarse) / np.maximum(contrast, 1e-12), -1.0)
    worst = {tuple(int(v) for v in np.unravel_index(k, score.shape)) for k in np.argsort(score.ravel())[-40:]}
    errs = []
    for i, j in sorted(worst | _corner_pixels(m)):
        ref = render_envmap_reference(m, POINT, H, W, supersample=96, region=(i, i + 1, j, j + 1))[0, 0, 0]
        local = max(float(contrast[i, j]), 1e-5 * abs(ref))
        errs.append(abs(float(ours[i, j]) - ref) / local)
    assert max(errs) <= 0.01, (name, max(errs))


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
