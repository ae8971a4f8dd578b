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


# ---------------------------------------------------------------- re-expression at a point
def _one_light(position, radius, rgb):
    import torch
    from cuboidmaps.baselines.parametric import lights as lt
    return lt.Lights(torch.tensor([[list(position)]], dtype=torch.float64), torch.tensor([[radius]], dtype=torch.float64),
                     torch.tensor([[list(rgb)]], dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64))


@pytest.mark.parametrize("point", [(0.0, 0.0, 0.0), (1.0, -2.0, 0.5)])
def test_a_light_is_seen_in_its_direction_with_its_solid_angle(point):
    import torch
    from cuboidmaps.baselines.parametric import lights as lt
    pos, r = np.array([2.0, 1.0, 2.4]), 0.25
    seen = lt.seen_from(_one_light(pos, r, [1.0, 1.0, 1.0]), torch.tensor([point], dtype=torch.float64), 1e9)
    v = pos - np.asarray(point)
    dist = np.linalg.norm(v)
    np.testing.assert_allclose(seen.directions[0, 0].numpy(), v / dist, atol=1e-12)
    assert float(seen.distances[0, 0]) == pytest.approx(dist)
    omega = 2 * math.pi * (1 - math.sqrt(1 - (r / dist) ** 2))
    assert float(seen.solid_angles[0, 0]) == pytest.approx(omega, rel=1e-10)
    assert float(seen.sharpness[0, 0]) == pytest.approx(2 * math.pi / omega, rel=1e-10)


@pytest.mark.parametrize("radius", [0.4, 0.05])  # 0.05: sharper than the map draws (clamped)
def test_a_rendered_light_keeps_its_power_and_points_at_the_light(radius):
    import torch
    from cuboidmaps.baselines.parametric import lights as lt
    # frame turned 90 degrees: frame x = world +y, frame y = world -x
    axes = torch.tensor([[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    rgb = np.array([3.0, 2.0, 1.0])
    lights = _one_light([0.0, 2.0, 0.0], radius, rgb)  # 2 m along the frame's y: world -x
    h, w = 64, 128
    m = lt.render(lights, torch.zeros(1, 3, dtype=torch.float64), axes, h, w)[0].numpy().reshape(h, w, 3)
    i, j = np.unravel_index(int(m[..., 0].argmax()), (h, w))
    d = cv.pixel_to_direction(j + 0.5, i + 0.5, h, w)
    assert d @ np.array([-1.0, 0.0, 0.0]) > math.cos(2 * math.pi / w * 1.5)
    omega = 2 * math.pi * (1 - math.sqrt(1 - (radius / 2.0) ** 2))
    power = (m * cv.solid_angles(h, w)[:, None, None]).sum(axis=(0, 1))
    np.testing.assert_allclose(power, rgb * omega, rtol=1e-2)


def test_a_light_closer_than_its_radius_stays_finite():
    import torch
    from cuboidmaps.baselines.parametric import lights as lt
    seen = lt.seen_from(_one_light([0.0, 0.0, 0.1], 0.3, [1.0, 1.0, 1.0]), torch.zeros(1, 3, dtype=torch.float64),
                        lt.max_sharpness(64))
    assert torch.isfinite(seen.amplitude).all() and 0 < float(seen.solid_angles[0, 0]) < 2 * math.pi


# ---------------------------------------------------------------- the passageway frame
def test_passageway_frame_points_away_from_the_source_and_is_right_handed():
    from cuboidmaps.baselines.encoders import passageway_frame
    f = passageway_frame(((2.0, 0.0), (2.0, 1.0)), (2.0, 0.5, 0.0), (0.5, 0.2, 1.4))
    np.testing.assert_allclose(f.axes[:, 1], [1.0, 0.0, 0.0], atol=1e-12)  # into x > 2
    np.testing.assert_allclose(np.cross(f.axes[:, 0], f.axes[:, 1]), f.axes[:, 2], atol=1e-12)
    np.testing.assert_allclose(f.axes.T @ f.axes, np.eye(3), atol=1e-12)
    p = np.array([[3.0, 1.5, 2.0]])
    np.testing.assert_allclose(f.to_local(p), [[-1.0, 1.0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(f.to_world(f.to_local(p)), p, atol=1e-12)
    g = passageway_frame(((2.0, 0.0), (2.0, 1.0)), (2.0, 0.5, 0.0), (3.5, 0.2, 1.4))  # seen from the other side
    np.testing.assert_allclose(g.axes[:, 1], [-1.0, 0.0, 0.0], atol=1e-12)


def test_irradiance_matrix_known_answers():
    import torch
    from cuboidmaps.baselines.encoders import AXIS_NORMALS, irradiance_matrix, log_irradiance_loss
    k = irradiance_matrix(64, 128)
    e = torch.matmul(k, torch.full((64 * 128, 3), 2.0)).numpy()
    np.testing.assert_allclose(e, math.pi * 2.0, rtol=2e-3)  # a constant map L gives pi L on every surface
    m = np.zeros((64, 128, 3), dtype=np.float32)
    m[10, 40] = 1.0
    d = cv.pixel_to_direction(40.5, 10.5, 64, 128)
    e1 = torch.matmul(k, torch.from_numpy(m.reshape(-1, 3))).numpy()[:, 0]
    np.testing.assert_allclose(e1, np.clip(AXIS_NORMALS @ d, 0, None) * cv.solid_angles(64, 128)[10], rtol=1e-5)
    t = torch.from_numpy(m.reshape(1, -1, 3))
    assert float(log_irradiance_loss(t, t, k, 1.0)) == 0.0 and float(log_irradiance_loss(2 * t, t, k, 1e-6)) > 0


# ---------------------------------------------------------------- both trainable crop baselines
TRAINABLE = ["parametric-lights", "local-sh"]


def _train(name, tiny_pairs, run_dir, **opts):
    from cuboidmaps.baselines import method as mt
    ds, pairs = tiny_pairs
    cls = mt.get(name)
    summary = cls.train(ds, pairs, run_dir, {"epochs": 1, "seed": 3, **opts})
    return cls, summary


@pytest.mark.parametrize("name", TRAINABLE)
def test_train_one_epoch_predict_and_determinism(name, tiny_pairs, tmp_path):
    import json

    import torch
    from cuboidmaps.baselines import method as mt
    from cuboidmaps.baselines.queries import training_queries
    cls, s1 = _train(name, tiny_pairs, tmp_path / "a")
    _, s2 = _train(name, tiny_pairs, tmp_path / "b")
    assert s1["epochs"] == 1 and s1["training_pairs"] == 10 and math.isfinite(s1["final_loss"])
    assert s1["final_loss"] == s2["final_loss"]
    wa = torch.load(tmp_path / "a/checkpoints/epoch_0001.pt", weights_only=True)["model"]
    wb = torch.load(tmp_path / "b/checkpoints/epoch_0001.pt", weights_only=True)["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    m = cls.load(tmp_path / "a")
    q = training_queries(*tiny_pairs, split="test")[0]
    out = mt.check_map(m.predict(q), cls.info, name, q.query_id)
    assert out.shape == (128, 256, 3) and out.max() > 0
    np.testing.assert_array_equal(out, cls.load(tmp_path / "b").predict(q))
    rep = m.representation(q)
    assert json.loads(json.dumps(rep))["kind"] == name
    np.testing.assert_allclose(rep["frame"]["anchor"], q.anchor)


@pytest.mark.parametrize("name", TRAINABLE)
def test_unknown_or_mistyped_option_is_a_usage_error(name, tiny_pairs, tmp_path):
    from cuboidmaps.errors import UsageError
    with pytest.raises(UsageError, match="unknown option"):
        _train(name, tiny_pairs, tmp_path / "r", n_lite=3)
    with pytest.raises(UsageError, match="crop_size"):
        _train(name, tiny_pairs, tmp_path / "r", crop_size="big")
    assert not (tmp_path / "r").exists()


def test_a_run_of_another_method_is_refused(tiny_pairs, tmp_path):
    from cuboidmaps.baselines import method as mt
    from cuboidmaps.errors import CuboidmapsError
    _train("local-sh", tiny_pairs, tmp_path / "sh")
    with pytest.raises(CuboidmapsError, match="not a parametric-lights run"):
        mt.get("parametric-lights").load(tmp_path / "sh")


def test_heldout_scores_of_the_truth_are_zero(tiny_pairs):
    from cuboidmaps.baselines.encoders import heldout_scores
    from cuboidmaps.baselines.queries import dest_pano_envmap
    s = heldout_scores(lambda q: dest_pano_envmap(q, 32, 64), *tiny_pairs, split="test", scale=1000.0)
    assert s["queries"] == 2 and s["log_l1"] == 0.0 and s["floor_irradiance_rel_err"] == 0.0
    assert s["constant_log_l1"] > 0.0


def test_resumed_run_ends_with_the_weights_of_a_straight_run(tiny_pairs, tmp_path):
    import torch
    _train("parametric-lights", tiny_pairs, tmp_path / "resumed")
    _, resumed = _train("parametric-lights", tiny_pairs, tmp_path / "resumed", epochs=2)
    _, straight = _train("parametric-lights", tiny_pairs, tmp_path / "straight", epochs=2)
    assert resumed["final_loss"] == straight["final_loss"] and resumed["epochs"] == 2
    wa = torch.load(tmp_path / "resumed/checkpoints/epoch_0002.pt", weights_only=True)["model"]
    wb = torch.load(tmp_path / "straight/checkpoints/epoch_0002.pt", weights_only=True)["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_mirror_map_moves_a_lobe_to_its_mirror_direction():
    from cuboidmaps.baselines.encoders import mirror_map, passageway_frame
    f = passageway_frame(((0.0, 0.0), (1.0, 1.0)), (0.5, 0.5, 0.0), (1.0, 0.0, 1.0))
    axis = np.array([0.6, 0.0, 0.8])
    m = sg.render_sg_map([axis], [60.0], [[1.0, 1.0, 1.0]], 64, 128)
    mm = mirror_map(m, f.axes)
    x = f.axes[:, 0]
    want = axis - 2 * (axis @ x) * x
    i, j = np.unravel_index(int(mm[..., 0].argmax()), (64, 128))
    assert cv.pixel_to_direction(j + 0.5, i + 0.5, 64, 128) @ want > math.cos(math.radians(4.0))


def test_flip_mirrors_crop_extras_and_targets(tiny_pairs, tmp_path):
    import torch
    from cuboidmaps.baselines import method as mt
    cls, _ = _train("parametric-lights", tiny_pairs, tmp_path / "r", flip=True)
    batch = {"crop": torch.rand(2, 3, 4, 4), "extra": torch.rand(2, 3), "point": torch.rand(2, 3),
             "target": torch.zeros(2, 5, 3), "target_mirrored": torch.ones(2, 5, 3)}
    out = cls.flip(dict(batch), torch.tensor([True, False]))
    assert torch.equal(out["crop"][0], batch["crop"][0].flip(2)) and torch.equal(out["crop"][1], batch["crop"][1])
    assert out["extra"][0, 0] == -batch["extra"][0, 0] and torch.equal(out["extra"][1], batch["extra"][1])
    assert out["point"][0, 0] == -batch["point"][0, 0] and out["point"][0, 1] == batch["point"][0, 1]
    assert out["target"][0].max() == 1 and out["target"][1].max() == 0
    assert mt.get("local-sh").train(*tiny_pairs, tmp_path / "sh", {"epochs": 1, "flip": True})["epochs"] == 1
