"""Geometry: rays, depth lifting, perspective crops (fast vs exact vs direct lookup), ray-box."""
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cuboidmaps import conventions as cv
from cuboidmaps import geometry as g
from cuboidmaps.io_bench import smooth_panorama

PANO = smooth_panorama(128, 256)
RNG_PANO = np.random.default_rng(0).random((64, 128, 3)).astype(np.float32) * 1000


def _direct(img, yaw, pitch, fov, h, w):
    """Reference: each crop pixel's ray, bilinear lookup at its float64 pixel coordinates."""
    return g.sample_directions(img, g.perspective_directions(yaw, pitch, fov, h, w))


@given(st.floats(-4, 4), st.floats(-1.5, 1.5), st.floats(0.2, 2.5), st.integers(4, 40), st.integers(4, 40))
def test_crop_matches_direct_ray_lookup(yaw, pitch, fov, h, w):
    exact = g.perspective_crop(RNG_PANO, yaw, pitch, fov, h, w, exact=True)
    ref = _direct(RNG_PANO, yaw, pitch, fov, h, w)
    assert np.allclose(exact, ref, atol=0.05, rtol=1e-4)
    fast = g.perspective_crop(RNG_PANO, yaw, pitch, fov, h, w)
    # OpenCV quantises bilinear weights to 1/32 pixel: error <= 1/64 of the neighbour spread
    # per axis, so at most 1/32 of the image's full range, plus float slack
    assert np.abs(fast - ref).max() <= RNG_PANO.max() / 32 + 0.05


@given(st.floats(-4, 4), st.floats(-1.55, 1.55))
def test_crop_smooth_image_tight(yaw, pitch):
    fast = g.perspective_crop(PANO, yaw, pitch, math.pi / 2, 32)
    ref = _direct(PANO, yaw, pitch, math.pi / 2, 32, 32)
    assert np.abs(fast - ref).max() < 2e-3


def test_crop_across_the_seam_is_seamless():
    # a view centred on the seam (yaw = pi) of a smooth image equals the same view of the image
    # rolled by half a turn centred at yaw 0
    rolled = np.roll(PANO, PANO.shape[1] // 2, axis=1)
    a = g.perspective_crop(PANO, math.pi, 0.1, 1.2, 48, exact=True)
    b = g.perspective_crop(rolled, 0.0, 0.1, 1.2, 48, exact=True)
    assert np.abs(a - b).max() < 1e-5


def test_crop_over_the_pole_uses_the_row_across():
    img = np.zeros((32, 64), np.float32)
    img[0, :32] = 1.0  # top row, one half of the turn
    # sample just above the first row's centre on the *other* half: its neighbour across the
    # pole is the lit half, so it gets a share of it
    v = g.sample_equirect(img, np.array([40.5]), np.array([0.25]))
    assert 0.2 < v[0] < 0.3
    fast = g.perspective_crop(img[..., None].repeat(3, 2), 0.0, math.pi / 2, 0.5, 16)
    exact = g.perspective_crop(img[..., None].repeat(3, 2), 0.0, math.pi / 2, 0.5, 16, exact=True)
    assert np.abs(fast - exact).max() < 1 / 32 + 1e-6


def test_crop_centre_is_the_view_direction():
    img = np.zeros((64, 128, 3), np.float32)
    x, y = cv.direction_to_pixel([0.0, 1.0, 0.0], 64, 128)  # +y: yaw = pi/2
    img[int(y) - 1:int(y) + 1, int(x) - 1:int(x) + 1] = 1.0
    c = g.perspective_crop(img, math.pi / 2, 0.0, 0.3, 16)
    assert c[7:9, 7:9].min() > 0.9 and c[0, 0].max() == 0


def test_crop_bad_arguments():
    with pytest.raises(ValueError, match="fov"):
        g.perspective_crop(PANO, 0, 0, 0.0, 8)
    with pytest.raises(ValueError, match="size"):
        g.perspective_crop(PANO, 0, 0, 1.0, 0)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        g.perspective_crop(np.zeros(5), 0, 0, 1.0, 8)


def test_lift_depth_lands_on_box_walls():
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([4.0, 3.0, 2.5])
    pose = cv.pose_from_position_yaw((1.0, 2.0, 1.4), 0.8)
    o, d = g.equirect_rays(32, 64, pose, dtype=np.float64)
    _, t, hit, _ = g.ray_box(o, d, lo, hi)
    assert hit.all()
    pts = g.lift_depth(t.astype(np.float32), pose)
    on_face = np.isclose(pts, lo, atol=1e-4) | np.isclose(pts, hi, atol=1e-4)
    assert on_face.any(axis=-1).all()
    depth = t.astype(np.float32)
    depth[0, 0] = np.inf
    assert np.isnan(g.lift_depth(depth, pose)[0, 0]).all()


def test_ray_box_exit_faces_and_parallel_rays():
    lo, hi = np.zeros(3), np.ones(3)
    o = np.full((6, 3), 0.5)
    d = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], float)
    t0, t1, hit, face = g.ray_box(o, d, lo, hi)
    assert hit.all() and np.allclose(t1, 0.5) and list(face) == [0, 1, 2, 3, 4, 5]
    # from outside, parallel to a slab and outside it: miss; inside it: hit
    _, _, hit, _ = g.ray_box([[-1, 2, 0.5]], [[1, 0, 0]], lo, hi)
    assert not hit[0]
    t0, t1, hit, _ = g.ray_box([[-1, 0.5, 0.5]], [[1, 0, 0]], lo, hi)
    assert hit[0] and np.isclose(t0[0], 1) and np.isclose(t1[0], 2)
    with pytest.raises(ValueError, match="box_max"):
        g.ray_box(o, d, hi, lo)
