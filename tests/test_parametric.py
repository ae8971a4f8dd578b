"""Spherical Gaussians (baselines/sg.py) and the parametric-lights baseline (baselines/parametric)."""
import math

import numpy as np
import pytest

from cuboidmaps import conventions as cv
from cuboidmaps.baselines import sg


def test_sg_lobe_at_plus_x_peaks_at_the_plus_x_pixel():
    m = sg.render_sg_map([[1.0, 0.0, 0.0]], [50.0], [[1.0, 2.0, 3.0]], 64, 128)
    i, j = np.unravel_index(int(m[..., 0].argmax()), m.shape[:2])
    x, y = cv.direction_to_pixel(np.array([1.0, 0.0, 0.0]), 64, 128)
    assert abs(j + 0.5 - x) <= 0.5 + 1e-9 and abs(i + 0.5 - y) <= 0.5 + 1e-9
    # the value there is the formula at that pixel centre's direction
    d = cv.pixel_to_direction(j + 0.5, i + 0.5, 64, 128)
    np.testing.assert_allclose(m[i, j], np.array([1.0, 2.0, 3.0]) * math.exp(50.0 * (d[0] - 1.0)), rtol=1e-6)
    # the opposite direction gets rgb * exp(-2 s): nothing
    xo, yo = cv.direction_to_pixel(np.array([-1.0, 0.0, 0.0]), 64, 128)
    assert m[min(int(yo), 63), int(xo) % 128].max() < 1e-30


@pytest.mark.parametrize("s", [0.5, 4.0, 40.0])
def test_sg_integral_matches_the_closed_form_and_the_map_sum(s):
    expect = 2 * math.pi / s * (1 - math.exp(-2 * s))
    assert sg.sg_integral([s])[0] == pytest.approx(expect, rel=1e-12)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    m = sg.render_sg_map([axis], [s], [[2.0, 1.0, 0.5]], 256, 512)
    total = (m * cv.solid_angles(256, 512)[:, None, None]).sum(axis=(0, 1))
    np.testing.assert_allclose(total, np.array([2.0, 1.0, 0.5]) * expect, rtol=2e-3)


def test_sg_torch_matches_numpy_and_sums_lobes():
    import torch
    d = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    axes = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    rgb = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    out = sg.sg_eval_torch(torch.tensor(d), torch.tensor(axes), torch.tensor([2.0, 3.0], dtype=torch.float64),
                           torch.tensor(rgb)).numpy()
    np.testing.assert_allclose(out[0], [1.0, math.exp(-3.0), 0.0])
    np.testing.assert_allclose(out[1], [math.exp(-2.0), math.exp(-3.0), 0.0])
    np.testing.assert_allclose(out, sg.sg_eval(d, axes, [2.0, 3.0], rgb), rtol=1e-12)
    s = torch.tensor([0.5, 40.0], dtype=torch.float64)
    np.testing.assert_allclose(sg.sg_integral_torch(s).numpy(), sg.sg_integral([0.5, 40.0]), rtol=1e-12)
