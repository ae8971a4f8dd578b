"""Known answers for every registered image metric, and the `cuboidmaps metric` command."""
import json
import math

import cv2
import numpy as np
import pytest
from PIL import Image

from cuboidmaps import cli, conventions as cv, hdrio
from cuboidmaps.errors import CuboidmapsError, UsageError
from cuboidmaps.metrics import images


def px(*rows):
    """An (H, W, 3) float32 image from rows of RGB triples."""
    return np.asarray(rows, dtype=np.float32)


# ---------------------------------------------------------------- Table 4.2 MSEs
def test_object_mse_uses_only_the_mask_and_full_mse_everything():
    gt = px([[1, 2, 3], [0, 0, 0]], [[0, 0, 0], [10, 10, 10]])
    pred = np.zeros_like(gt)
    mask = np.array([[True, False], [False, False]])
    assert images.compute("object-mse", pred, gt, mask) == pytest.approx(14 / 3)
    assert images.compute("full-mse", pred, gt) == pytest.approx((14 + 300) / 12)
    with pytest.raises(UsageError, match="mask"):
        images.compute("object-mse", pred, gt)
    assert math.isnan(images.compute("object-mse", pred, gt, np.zeros((2, 2), bool)))


# ---------------------------------------------------------------- StyleLight
def test_stylelight_rmse_divides_by_mask_pixels_not_channels():
    gt = px([[1, 2, 2], [0, 0, 0]], [[5, 5, 5], [5, 5, 5]])
    pred = np.zeros_like(gt)
    mask = np.array([[True, True], [False, False]])
    assert images.compute("stylelight-rmse", pred, gt, mask) == pytest.approx(math.sqrt(9 / 2))


def test_stylelight_si_rmse_closed_form_and_scaled_copy():
    rng = np.random.default_rng(0)
    gt = rng.random((4, 5, 3)).astype(np.float32)
    mask = rng.random((4, 5)) > 0.3
    assert images.compute("stylelight-si-rmse", 2.5 * gt, gt, mask) == pytest.approx(0.0, abs=1e-7)
    # p = (1, 1, 0), g = (1, 0, 0): a = 2, b = -2, c = 1 -> sqrt((8 - 4) / 8 / 1)
    assert images.compute("stylelight-si-rmse", px([[1, 1, 0]]), px([[1, 0, 0]]), np.ones((1, 1), bool)) \
        == pytest.approx(math.sqrt(0.5))
    # equals the brute-force minimum over the scale
    pred = rng.random((4, 5, 3))
    s = np.linspace(0, 3, 30001)
    brute = min(np.sum((si * pred[mask] - gt[mask]) ** 2) for si in s)
    assert images.compute("stylelight-si-rmse", pred, gt, mask) == pytest.approx(math.sqrt(brute / mask.sum()), rel=1e-4)
    # a black prediction: every scale gives sum g^2
    assert images.compute("stylelight-si-rmse", np.zeros_like(gt), gt, mask) == pytest.approx(
        math.sqrt(float(np.sum(gt[mask].astype(np.float64) ** 2)) / mask.sum()))


def test_stylelight_angular_known_angles_and_black_pixels_count():
    one = np.ones((1, 1), bool)
    assert images.compute("stylelight-angular", px([[1, 0, 0]]), px([[1, 1, 0]]), one) == pytest.approx(45.0)
    assert images.compute("stylelight-angular", px([[1, 0, 0]]), px([[0, 1, 0]]), one) == pytest.approx(90.0)
    assert images.compute("stylelight-angular", px([[3, 1, 2]]), px([[6, 2, 4]]), one) == pytest.approx(0.0, abs=1e-5)
    # a black pixel contributes 0 degrees but stays in N (the code's nan_to_num)
    two = np.ones((1, 2), bool)
    assert images.compute("stylelight-angular", px([[1, 0, 0], [0, 0, 0]]), px([[1, 1, 0], [1, 1, 1]]), two) \
        == pytest.approx(22.5)


def test_stylelight_mask_comes_from_the_prediction_alpha():
    gt = px([[1, 1, 1], [4, 4, 4]])
    pred_rgba = np.concatenate([np.zeros_like(gt), np.array([[[1.0], [0.0]]], np.float32)], axis=2)
    assert images.compute("stylelight-rmse", pred_rgba, gt) == pytest.approx(math.sqrt(3))
    with pytest.raises(UsageError, match="RGBA"):
        images.compute("stylelight-rmse", gt, gt)


# ---------------------------------------------------------------- Weber 2022
def test_weber_metrics_known_answers():
    gt = np.full((2, 3, 3), 2.0, np.float32)
    pred = np.full((2, 3, 3), 1.0, np.float32)
    assert images.compute("weber-rmse", pred, gt) == pytest.approx(1.0)
    assert images.compute("weber-si-rmse", pred, gt) == pytest.approx(0.0, abs=1e-12)
    assert images.compute("weber-psnr", pred, gt) == pytest.approx(20 * math.log10(2.0))
    assert images.compute("weber-psnr", gt, gt) == 100.0
    assert images.compute("weber-angular", 3 * gt, gt) == pytest.approx(0.0, abs=1e-4)
    # chromaticities (1/2, 1/2, 0) and (1, 0, 0): 45 degrees; a black truth pixel is left out
    assert images.compute("weber-angular", px([[1, 0, 0], [1, 0, 0]]), px([[1, 1, 0], [0, 0, 0]])) \
        == pytest.approx(45.0, abs=1e-5)
    with pytest.raises(UsageError, match="no mask"):
        images.compute("weber-rmse", pred, gt, np.ones((2, 3), bool))


def test_weber_si_rmse_is_the_least_squares_scale():
    gt = px([[1, 0, 0], [0, 1, 0]])
    pred = px([[1, 1, 0], [0, 1, 0]])
    s = 2 / 3  # <g, p> / <p, p> = 2 / 3
    expected = math.sqrt(np.mean((s * pred - gt) ** 2))
    assert images.compute("weber-si-rmse", pred, gt) == pytest.approx(expected)


def test_summaries_mean_for_stylelight_median_for_weber():
    assert images.summarise("weber-rmse", [1.0, 5.0, 2.0, float("nan")]) == 2.0
    assert images.summarise("weber-psnr", [3.0, 1.0]) == 2.0
    assert images.summarise("stylelight-rmse", [1.0, 2.0, 6.0]) == 3.0
    assert math.isnan(images.summarise("stylelight-rmse", [float("nan")]))


# ---------------------------------------------------------------- StyleLight's tone map
def test_stylelight_tonemap_alpha_on_a_known_array():
    i = np.array([0.0, 1.0, 2.0, 4.0]) ** 2.4  # I^(1/2.4) = 0, 1, 2, 4; median of non-zero = 2
    out, alpha = images.stylelight_tonemap(i.reshape(1, 4, 1).repeat(3, axis=2))
    assert alpha == pytest.approx(0.5 / (2 + 1e-10))
    np.testing.assert_allclose(out[0, :, 0], [0, 0.25, 0.5, 1.0], rtol=1e-6)
    bright, _ = images.stylelight_tonemap(7.0 * i.reshape(1, 4, 1).repeat(3, axis=2))
    np.testing.assert_allclose(bright, out, rtol=1e-5)  # exposure is normalised away


# ---------------------------------------------------------------- environment maps
def test_envmap_log_rmse_solid_angle_weighting():
    h, w = 8, 16
    g = np.zeros((h, w, 3), np.float32)
    assert images.compute("envmap-log-rmse", np.full_like(g, math.e - 1), g) == pytest.approx(1.0)
    p = g.copy()
    p[0] = math.e - 1  # log(1 + p) - log(1 + g) = 1 on the top row only
    omega = cv.solid_angles(h, w)[0]
    assert images.compute("envmap-log-rmse", p, g) == pytest.approx(math.sqrt(omega * w / (4 * math.pi)))


def _hot_pixel_map(h, w, row, col, rgb=(50.0, 50.0, 50.0)):
    m = np.zeros((h, w, 3), np.float32)
    m[row, col] = rgb
    return m


def _pixel_angle(h, w, a, b) -> float:
    da = cv.pixel_to_direction(a[1] + 0.5, a[0] + 0.5, h, w)
    db = cv.pixel_to_direction(b[1] + 0.5, b[0] + 0.5, h, w)
    return math.degrees(math.acos(float(np.clip(np.dot(da, db), -1, 1))))


def test_dominant_light_error_of_a_moved_hot_pixel():
    h, w = 64, 128
    gt = _hot_pixel_map(h, w, 20, 30)
    pred = _hot_pixel_map(h, w, 26, 41)
    assert images.compute("dominant-light-angular", pred, gt) == pytest.approx(_pixel_angle(h, w, (20, 30), (26, 41)),
                                                                            abs=1e-6)
    assert images.compute("dominant-light-angular", gt, gt) == pytest.approx(0.0, abs=1e-6)


def test_dominant_light_uses_luminance_not_blue_and_joins_the_seam():
    h, w = 64, 128
    red = _hot_pixel_map(h, w, 10, 5, rgb=(80.0, 0.0, 0.0))  # no blue at all: EnvMapNet's bug missed it
    lights = images.find_lights(red)
    assert len(lights) == 1
    seam = np.zeros((h, w, 3), np.float32)
    seam[30:32, 0] = seam[30:32, -1] = 40.0  # one light across the left/right edge
    assert len(images.find_lights(seam)) == 1


def test_dominant_light_without_lights_is_nan_with_a_reason():
    h, w = 32, 64
    value, reason = images.dominant_light_error(np.ones((h, w, 3)), _hot_pixel_map(h, w, 5, 5))
    assert math.isnan(value) and "prediction" in reason
    value, reason = images.dominant_light_error(np.zeros((h, w, 3)), np.zeros((h, w, 3)))
    assert math.isnan(value) and "prediction and the ground truth" in reason


def test_registry_entries_and_near_names():
    for name in ("object-mse", "full-mse", "stylelight-rmse", "stylelight-si-rmse", "stylelight-angular",
                 "weber-rmse", "weber-si-rmse", "weber-angular", "envmap-log-rmse", "dominant-light-angular"):
        m = images.get_metric(name)
        assert m.kind in images.KINDS and m.version >= 1 and m.mask in images.MASK_USES
    assert images.get_metric("weber-psnr").higher_is_better
    with pytest.raises(UsageError, match="weber-rmse"):
        images.get_metric("weber-rmsee")
    with pytest.raises(CuboidmapsError, match="prediction is"):
        images.compute("full-mse", np.zeros((2, 2, 3)), np.zeros((2, 3, 3)))


# ---------------------------------------------------------------- cuboidmaps metric
def run_cli(capsys, *argv):
    code = cli.main(["metric", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_exr_hdr_png_and_list(tmp_path, capsys):
    gt = np.full((4, 6, 3), [0.5, 0.25, 1.0], np.float32)
    pred = np.zeros_like(gt)
    hdrio.write_rgb(tmp_path / "gt.exr", gt)
    hdrio.write_rgb(tmp_path / "pred.exr", pred)
    expected = float(np.mean((gt - pred) ** 2))
    code, out, _ = run_cli(capsys, "full-mse", tmp_path / "pred.exr", tmp_path / "gt.exr", "--json")
    assert code == 0 and json.loads(out) == {"metric": "full-mse", "value": pytest.approx(expected)}
    cv2.imwrite(str(tmp_path / "gt.hdr"), gt[..., ::-1].copy())  # powers of two: exact in RGBE
    code, out, _ = run_cli(capsys, "full-mse", tmp_path / "pred.exr", tmp_path / "gt.hdr", "--json")
    assert code == 0 and json.loads(out)["value"] == pytest.approx(expected)
    cv2.imwrite(str(tmp_path / "gt.png"), np.full((4, 6, 3), 51, np.uint8))  # 51 / 255 = 0.2
    code, out, _ = run_cli(capsys, "full-mse", tmp_path / "pred.exr", tmp_path / "gt.png")
    name, value = out.strip().split(": ")
    assert code == 0 and name == "full-mse" and float(value) == pytest.approx(0.2 ** 2, rel=1e-6)
    code, out, _ = run_cli(capsys, "--list", "--json")
    listed = {r["metric"] for r in json.loads(out)}
    assert code == 0 and set(images.METRICS) == listed


def test_cli_mask_from_alpha_and_mask_file(tmp_path, capsys):
    gt = np.zeros((2, 2, 3), np.float32)
    gt[0, 0] = 1.0
    gt[1, 1] = 3.0
    rgba = np.zeros((2, 2, 4), np.float32)
    rgba[0, 0, 3] = 1.0  # the protocol's mask: alpha > 0 at (0, 0) only
    hdrio.write_exr(tmp_path / "pred.exr", {"RGBA": rgba})
    hdrio.write_rgb(tmp_path / "gt.exr", gt)
    code, out, _ = run_cli(capsys, "stylelight-rmse", tmp_path / "pred.exr", tmp_path / "gt.exr", "--json")
    assert code == 0 and json.loads(out)["value"] == pytest.approx(math.sqrt(3))
    png = np.zeros((2, 2, 4), np.uint8)
    png[0, 0, 3] = 255
    cv2.imwrite(str(tmp_path / "pred.png"), png)
    code, out, _ = run_cli(capsys, "stylelight-rmse", tmp_path / "pred.png", tmp_path / "gt.exr", "--json")
    assert code == 0 and json.loads(out)["value"] == pytest.approx(math.sqrt(3))
    mask = np.zeros((2, 2), np.uint8)
    mask[1, 1] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    hdrio.write_rgb(tmp_path / "pred_rgb.exr", np.zeros((2, 2, 3), np.float32))
    code, out, _ = run_cli(capsys, "object-mse", tmp_path / "pred_rgb.exr", tmp_path / "gt.exr",
                           "--mask", tmp_path / "mask.png", "--json")
    assert code == 0 and json.loads(out)["value"] == pytest.approx(9.0)


def test_cli_errors(tmp_path, capsys):
    hdrio.write_rgb(tmp_path / "gt.exr", np.zeros((2, 4, 3), np.float32))
    (tmp_path / "bad.exr").write_bytes(b"not an exr")
    code, _, err = run_cli(capsys, "full-mse", tmp_path / "bad.exr", tmp_path / "gt.exr")
    assert code == 1 and "bad.exr" in err and "Traceback" not in err
    code, _, err = run_cli(capsys, "full-mse", tmp_path / "missing.png", tmp_path / "gt.exr")
    assert code == 1 and "missing.png" in err
    code, _, err = run_cli(capsys, "stylelight-rmsd", tmp_path / "gt.exr", tmp_path / "gt.exr")
    assert code == 2 and "stylelight-rmse" in err
    code, _, err = run_cli(capsys, "object-mse", tmp_path / "gt.exr", tmp_path / "gt.exr")
    assert code == 2 and "--mask" in err
    code, out, _ = run_cli(capsys, "dominant-light-angular", tmp_path / "gt.exr", tmp_path / "gt.exr", "--json")
    assert code == 0 and json.loads(out)["value"] is None and "no lights" in json.loads(out)["reason"]


def test_read_image_picks_the_colour_part_and_grey_alpha_png(tmp_path):
    hdrio.write_exr(tmp_path / "multi.exr", None, parts={
        "ViewLayer.Normal": {"Normal": np.ones((2, 2, 3), np.float32)},
        "ViewLayer.Combined": {"RGBA": np.full((2, 2, 4), 0.5, np.float32)}})
    rgb, alpha = images.read_image(tmp_path / "multi.exr")
    assert np.all(rgb == 0.5) and np.all(alpha == 0.5)
    ga = np.zeros((2, 2, 2), np.uint8)
    ga[..., 0], ga[0, 0, 1] = 255, 255
    Image.fromarray(ga, "LA").save(tmp_path / "ga.png")  # OpenCV reads grey + alpha as BGRA
    rgb, alpha = images.read_image(tmp_path / "ga.png")
    assert rgb.shape == (2, 2, 3) and alpha is not None and (alpha > 0).sum() == 1
    with pytest.raises(CuboidmapsError, match="unsupported"):
        images.read_image(tmp_path / "x.jpg")
