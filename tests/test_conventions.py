"""The conventions module: pixel <-> direction, poses, converters; pinned by a Cycles render."""
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cuboidmaps import blender
from cuboidmaps import conventions as cv

H, W = 64, 128


@given(st.floats(0, W, exclude_max=True), st.floats(0.01, H - 0.01))
def test_pixel_direction_round_trip(x, y):
    d = cv.pixel_to_direction(x, y, H, W)
    assert abs(np.linalg.norm(d) - 1) < 1e-12
    x2, y2 = cv.direction_to_pixel(d, H, W)
    dx = abs(x2 - x)
    assert min(dx, W - dx) < 1e-7 and abs(y2 - y) < 1e-7


@given(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 1e-3))
def test_direction_pixel_round_trip(v):
    d = np.asarray(v) / np.linalg.norm(v)
    x, y = cv.direction_to_pixel(d, H, W)
    assert 0 <= x < W and 0 <= y <= H
    assert np.allclose(cv.pixel_to_direction(x, y, H, W), d, atol=1e-9)


def test_named_directions():
    # centre = +x, u = 0.25 = +y, top row = +z, u = 0.75 = -y
    assert np.allclose(cv.pixel_to_direction(W / 2, H / 2, H, W), [1, 0, 0])
    assert np.allclose(cv.pixel_to_direction(W / 4, H / 2, H, W), [0, 1, 0])
    assert np.allclose(cv.pixel_to_direction(3 * W / 4, H / 2, H, W), [0, -1, 0])
    assert np.allclose(cv.pixel_to_direction(0.3, 0, H, W), [0, 0, 1])
    assert cv.direction_to_pixel([-1, 0, 0], H, W)[0] in (0.0, W - 0.0)


def test_solid_angles_sum_to_sphere():
    assert math.isclose(cv.solid_angles(H, W).sum() * W, 4 * math.pi, rel_tol=1e-12)


def test_pose_helpers_and_rigidity():
    p = cv.pose_from_position_yaw((1, 2, 3), 0.4)
    assert cv.check_rigid(p) is None
    assert np.allclose(cv.pose_from_blender_camera_matrix(cv.blender_camera_matrix_from_pose(p)), p)
    bad = p.copy()
    bad[0, 0] *= 2
    assert "orthonormal" in cv.check_rigid(bad)
    refl = np.diag([1.0, 1, -1, 1])
    assert "reflection" in cv.check_rigid(refl)
    # Blender camera looks down its local -z: that must be the panorama's centre (+x)
    m = cv.blender_camera_matrix_from_pose(np.eye(4))
    assert np.allclose(m[:3, :3] @ [0, 0, -1], [1, 0, 0])
    assert np.allclose(m[:3, :3] @ [0, 1, 0], [0, 0, 1])  # camera up = world up


def test_converters_match_py360convert():
    from py360convert import utils as pu

    rng = np.random.default_rng(0)
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # py360convert's own xyz -> equirect pixel must land where ours does for the same ray
    u, v = pu.xyz2uv(cv.to_py360convert(d))
    px, py = pu.uv2coor(u, v, H, W)
    x, y = cv.direction_to_pixel(d, H, W)
    dx = np.abs(px[:, 0] + 0.5 - x)
    assert np.all(np.minimum(dx, W - dx) < 1e-6) and np.allclose(py[:, 0] + 0.5, y, atol=1e-6)
    assert np.allclose(cv.from_py360convert(cv.to_py360convert(d)), d)
    assert np.allclose(cv.from_structured3d(cv.to_structured3d(d)), d)
    # Structured3D / HorizonNet: z up, image centre = +y
    assert np.allclose(cv.to_structured3d([1, 0, 0]), [0, 1, 0])
    assert np.allclose(cv.to_structured3d([0, 0, 1]), [0, 0, 1])


def test_bad_sizes_rejected():
    with pytest.raises(ValueError, match="positive integers"):
        cv.pixel_to_direction(0, 0, 0, 10)
    with pytest.raises(ValueError, match="shape"):
        cv.direction_to_pixel(np.zeros((4, 2)), 10, 20)


@pytest.mark.slow
def test_cycles_renders_markers_where_conventions_say(tmp_path):
    """Coloured spheres in known world directions, an equirect camera with a yawed, moved pose:
    each sphere's centroid lands at direction_to_pixel(R^T d) within half a pixel."""
    from cuboidmaps import hdrio

    pose = cv.pose_from_position_yaw((0.5, -1.0, 1.5), 0.6)
    markers = [
        {"direction": [1, 0, 0], "color": [1, 0, 0]},
        {"direction": [0, 1, 0], "color": [0, 1, 0]},
        {"direction": [0, 0, 1], "color": [0, 0, 1]},
        {"direction": [-1, -1, 0.4], "color": [1, 1, 0]},
        {"direction": [0.2, -1, -0.5], "color": [0, 1, 1]},
    ]
    out = tmp_path / "markers.exr"
    blender.run_job("cuboidmaps.blender_checks:render_markers",
                    dict(out=str(out), width=256, height=128, camera_to_world=pose.tolist(), markers=markers),
                    timeout=300)
    img = hdrio.read_rgb(out)
    for mk in markers:
        c = np.asarray(mk["color"], dtype=float)
        # weight = how much of this marker's colour (and nothing else) a pixel shows
        on, off = img[..., c > 0].min(axis=-1), img[..., c == 0].max(axis=-1)
        w = np.clip(on - off, 0, None)
        assert w.sum() > 1.0, f"marker {mk} not visible"
        d_world = np.asarray(mk["direction"], dtype=float)
        d_world /= np.linalg.norm(d_world)
        # the marker's mean direction on the sphere (weights x solid angle), taken to the world
        # through the pose: handles the seam and the poles alike
        dirs = cv.equirect_directions(128, 256, dtype=np.float64)
        m = (dirs * (w * cv.solid_angles(128, 256)[:, None])[..., None]).sum(axis=(0, 1))
        seen = pose[:3, :3] @ (m / np.linalg.norm(m))
        err_px = math.degrees(math.acos(min(1.0, float(seen @ d_world)))) / (360 / 256)
        assert err_px < 0.25, (mk, err_px)
        # and the pixel the conventions predict is inside the marker
        ex, ey = cv.direction_to_pixel(pose[:3, :3].T @ d_world, 128, 256)
        assert w[min(int(ey), 127), int(ex) % 256] > 0.5, mk


@pytest.mark.slow
def test_panorama_is_usable_unchanged_as_blender_world_map(tmp_path):
    from cuboidmaps import hdrio

    src = tmp_path / "src.exr"
    xs, ys = cv.pixel_centres(64, 128)
    d = cv.pixel_to_direction(xs, ys, 64, 128)
    # a direction code: each pixel's colour says which way it looks
    hdrio.write_rgb(src, (0.5 + 0.5 * d).astype(np.float32))
    out = tmp_path / "world.exr"
    blender.run_job("cuboidmaps.blender_checks:render_world_map",
                    dict(out=str(out), world_exr=str(src), width=128, height=64), timeout=300)
    seen = hdrio.read_rgb(out)
    err = np.abs(seen - hdrio.read_rgb(src))
    assert np.median(err) < 1e-3 and np.percentile(err, 99) < 0.05
