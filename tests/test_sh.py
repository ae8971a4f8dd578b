"""Spherical harmonics (baselines/sh/harmonics.py) and the local-sh baseline's own parts; its
training, prediction and determinism are tested with parametric-lights' in test_parametric.py."""
import math

import numpy as np
import pytest

from cuboidmaps import conventions as cv
from cuboidmaps.baselines.sh import harmonics as sh

Y00 = 0.5 / math.sqrt(math.pi)
Y1 = math.sqrt(3.0 / (4.0 * math.pi))


def test_basis_is_the_graphics_table():
    d = np.array([0.36, -0.48, 0.8])  # unit
    x, y, z = d
    a, b = 0.5 * math.sqrt(15 / math.pi), 0.25 * math.sqrt(5 / math.pi)  # 1.092548, 0.315392
    expect = [Y00, Y1 * y, Y1 * z, Y1 * x, a * x * y, a * y * z, b * (3 * z * z - 1), a * x * z, a / 2 * (x * x - y * y)]
    np.testing.assert_allclose(sh.basis(d, 2), expect, rtol=1e-12)


def test_basis_is_orthonormal_over_the_sphere():
    w = sh.projection_weights(128, 256, 4)
    gram = w.T @ sh.world_basis(128, 256, 4)
    np.testing.assert_allclose(gram, np.eye(25), atol=2e-3)


def test_projection_of_a_constant_map_and_its_irradiance():
    c = sh.project(np.full((64, 128, 3), 2.5), 4)
    np.testing.assert_allclose(c[0], 2.5 * math.sqrt(4 * math.pi), rtol=1e-6)
    assert np.abs(c[1:]).max() < 2e-3 * c[0, 0]
    normals = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -0.6, -0.8]])
    np.testing.assert_allclose(sh.irradiance(c, normals), math.pi * 2.5, rtol=2e-3)


def test_projection_of_a_single_direction_lobe():
    h, w = 32, 64
    m = np.zeros((h, w, 3))
    m[5, 17] = [1.0, 2.0, 0.0]
    d0 = cv.pixel_to_direction(17.5, 5.5, h, w)
    dw = cv.solid_angles(h, w)[5]
    np.testing.assert_allclose(sh.project(m, 3), np.outer(sh.basis(d0, 3), [1.0, 2.0, 0.0]) * dw, atol=1e-15)
    # its irradiance towards the lobe, truncated at order 2: sum_l A_l (2l + 1) / 4 pi = 1.0625 of its power
    e = sh.irradiance(sh.project(m, 2), d0)
    np.testing.assert_allclose(e, np.array([1.0, 2.0, 0.0]) * dw * 1.0625, rtol=1e-12)


def test_a_narrow_spherical_gaussian_projects_to_its_power_times_the_basis():
    from cuboidmaps.baselines.sg import render_sg_map, sg_integral
    axis = np.array([0.48, 0.6, 0.64])
    m = render_sg_map([axis], [400.0], [[1.0, 1.0, 1.0]], 256, 512)
    c = sh.project(m, 2)[:, 0]
    np.testing.assert_allclose(c, sh.basis(axis, 2) * sg_integral([400.0])[0], rtol=0.02, atol=1e-4)


def test_irradiance_factors_are_ramamoorthi_hanrahan():
    a = sh.irradiance_factors(4)
    np.testing.assert_allclose(a[[0, 1, 4, 9, 16]], [math.pi, 2 * math.pi / 3, math.pi / 4, 0.0, -math.pi / 24])


def test_turning_coefficients_about_z_equals_evaluating_in_the_turned_frame():
    rng = np.random.default_rng(1)
    m = rng.random((16, 32, 3))
    yaw = 2.1
    frame = cv.pose_from_position_yaw((0, 0, 0), yaw)[:3, :3]  # columns: the frame's axes in the world
    in_frame = sh.project(m, 3, to_frame=frame.T)
    np.testing.assert_allclose(sh.frame_to_world_z(in_frame, yaw), sh.project(m, 3), atol=1e-12)
    np.testing.assert_allclose(sh.frame_to_world_z(sh.project(m, 3), -yaw), in_frame, atol=1e-12)
    np.testing.assert_allclose(sh.reconstruct(in_frame, 8, 16, from_frame=frame.T),
                               sh.reconstruct(sh.project(m, 3), 8, 16), atol=1e-12)


def test_diffuse_sphere_under_a_constant_map_shows_the_map():
    mat, mask = sh.sphere_render_matrix(16, 2, albedo=0.5)
    c = sh.project(np.full((64, 128, 3), 3.0), 2)
    img = mat @ c
    assert mask.sum() == len(img) and mask[8, 8] and not mask[0, 0]
    np.testing.assert_allclose(img, 0.5 * 3.0, rtol=2e-3)


def test_diffuse_sphere_is_lit_from_the_light_side():
    # light from world +x: seen along +y with z up, +x is the image's right half
    m = np.zeros((32, 64, 3))
    x, y = cv.direction_to_pixel(np.array([1.0, 0.0, 0.0]), 32, 64)
    m[int(y), int(x)] = 100.0
    mat, mask = sh.sphere_render_matrix(16, 2)
    img = np.zeros((16, 16))
    img[mask] = (mat @ sh.project(m, 2))[:, 0]
    assert img[8, 13] > 10 * abs(img[8, 2])


def test_order_below_two_is_a_usage_error(tiny_pairs, tmp_path):
    from cuboidmaps.baselines.sh.method import LocalSH
    from cuboidmaps.errors import UsageError
    with pytest.raises(UsageError, match="order"):
        LocalSH.train(*tiny_pairs, tmp_path / "r", {"epochs": 1, "order": 1})


def test_mirror_signs_are_the_coefficients_of_the_mirrored_function():
    rng = np.random.default_rng(2)
    c = rng.normal(size=(16, 3))
    frame = cv.pose_from_position_yaw((0, 0, 0), 0.7)[:3, :3]
    # f in the frame; its mirror about the frame's y-z plane: f(-x, y, z)
    d = cv.equirect_directions(32, 64, dtype=np.float64)
    mirrored = sh.basis(d * np.array([-1.0, 1.0, 1.0]), 3) @ c
    np.testing.assert_allclose(sh.project(mirrored, 3), sh.mirror_x_signs(3)[:, None] * c, atol=5e-3)


def test_mirror_map_and_sh_signs_agree():
    from cuboidmaps.baselines.encoders import mirror_map
    from cuboidmaps.baselines.sh.method import frame_yaw
    axes = cv.pose_from_position_yaw((0, 0, 0), 0.7)[:3, :3]
    rng = np.random.default_rng(3)
    world = sh.frame_to_world_z(rng.normal(size=(9, 3)), frame_yaw(axes))
    m = sh.reconstruct(world, 64, 128)
    in_frame = sh.frame_to_world_z(sh.project(mirror_map(m, axes), 2), -frame_yaw(axes))
    expect = sh.mirror_x_signs(2)[:, None] * sh.frame_to_world_z(sh.project(m, 2), -frame_yaw(axes))
    np.testing.assert_allclose(in_frame, expect, atol=2e-2 * np.abs(expect).max())
