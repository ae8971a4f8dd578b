"""The sphere protocols: settings, map preparation, the render cache, scoring renders, and one
Cycles run of each protocol at a tiny scale (slow)."""
import math

import numpy as np
import pytest

from cuboidmaps import conventions as cv, hdrio
from cuboidmaps.errors import CuboidmapsError, UsageError
from cuboidmaps.metrics import images, spheres


def sun_map(h=32, w=64, tint=(1.0, 1.0, 1.0), gain=1.0):
    """A grey ambient world with one warm sun: (h, w, 3) float32."""
    d = cv.equirect_directions(h, w)
    sun_dir = np.array([0.3, -0.6, 0.7]) / np.linalg.norm([0.3, -0.6, 0.7])
    sun = np.clip(cv.dot3(d, sun_dir), 0, 1) ** 60
    return (gain * (0.3 + 30.0 * sun[..., None] * np.array([1.0, 0.9, 0.7])) * np.asarray(tint)).astype(np.float32)


def test_settings_scale_and_refusals():
    s = spheres.protocol_settings("stylelight")
    assert (s["width"], s["height"], s["cycles"]["samples"], s["envmap_size"]) == (960, 540, 5, [128, 256])
    assert s["cycles"]["denoise"] and s["film_transparent"] and s["cycles"]["why"]
    assert s["materials"]["mirror"] == {"base_color": [0.8, 0.8, 0.8], "metallic": 1.0, "specular": 0.2,
                                        "roughness": 0.0, "ior": 1.5}
    q = spheres.protocol_settings("stylelight", 0.25)
    assert (q["width"], q["height"], q["scale"]) == (240, 135, 0.25)
    w = spheres.protocol_settings("weber")
    assert (w["width"], w["height"], w["cycles"]["glossy_bounces"]) == (256, 256, 0)
    with pytest.raises(UsageError, match="stylelight"):
        spheres.protocol_settings("gardner")
    with pytest.raises(UsageError, match="scale"):
        spheres.protocol_settings("weber", 0)


def test_prepared_stylelight_map_is_128x256_and_exposure_free():
    env = sun_map(64, 128)
    toned, alpha = spheres.prepare_stylelight_map(env)
    assert toned.shape == (128, 256, 3) and toned.dtype == np.float32
    toned4, alpha4 = spheres.prepare_stylelight_map(4.0 * env)
    np.testing.assert_allclose(toned4, toned, rtol=1e-5)
    assert alpha4 == pytest.approx(alpha * 4.0 ** (-1 / 2.4), rel=1e-6)
    p = np.power(toned / alpha, 2.4)  # undoing the tone map gives the resized map back
    assert float(np.median((toned / alpha)[toned > 0])) == pytest.approx(0.5 / alpha, rel=1e-4)
    assert p.max() > 1


def test_cached_renders_are_reused_and_a_bad_map_is_named(tmp_path, monkeypatch):
    hdrio.write_rgb(tmp_path / "a.exr", sun_map())
    settings = spheres.protocol_settings("weber", 0.1)
    entry = spheres._cache_entry("weber", settings, tmp_path / "a.exr", tmp_path / "cache")
    rgba = np.ones((26, 26, 4), np.float32)
    hdrio.write_exr(entry["renders"]["spheres"], {"RGBA": rgba})

    def no_render(*a, **k):
        raise AssertionError("a cached render was made again")

    monkeypatch.setattr(spheres, "run_jobs", no_render)
    out = spheres.render_protocol("weber", [tmp_path / "a.exr"], tmp_path / "cache", scale=0.1, progress=False)
    assert out[str(tmp_path / "a.exr")]["spheres"] == entry["renders"]["spheres"]
    # another scale is another protocol setting: another cache folder
    other = spheres._cache_entry("weber", spheres.protocol_settings("weber", 0.2), tmp_path / "a.exr", tmp_path / "c")
    assert other["folder"].name != entry["folder"].name
    hdrio.write_rgb(tmp_path / "wide.exr", np.ones((4, 4, 3), np.float32))
    with pytest.raises(CuboidmapsError, match="wide.exr"):
        spheres.render_protocol("weber", [tmp_path / "wide.exr"], tmp_path / "cache", progress=False)


def test_scores_from_renders_use_the_prediction_alpha(tmp_path):
    gt = np.zeros((3, 4, 4), np.float32)
    gt[..., :3] = 1.0
    gt[..., 3] = 1.0
    pred = np.zeros_like(gt)
    pred[0, 0] = [2.0, 2.0, 2.0, 1.0]  # only this pixel is in the prediction's mask
    paths = {}
    for who, img in (("pred", pred), ("gt", gt)):
        paths[who] = {}
        for s in spheres.SPHERES["stylelight"]:
            paths[who][s] = hdrio.write_exr(tmp_path / f"{who}_{s}.exr", {"RGBA": img})
    sc = spheres.scores_from_renders("stylelight", paths["pred"], paths["gt"])
    assert set(sc) == {f"{m}/{s}" for m in spheres.PROTOCOL_METRICS["stylelight"] for s in spheres.SPHERES["stylelight"]}
    assert sc["stylelight-rmse/mirror"] == pytest.approx(math.sqrt(3))
    assert sc["stylelight-si-rmse/diffuse"] == pytest.approx(0.0, abs=1e-7)
    assert sc["stylelight-angular/matte_silver"] == pytest.approx(0.0, abs=1e-4)
    assert spheres.split_key("stylelight-rmse/mirror") == ("stylelight-rmse", "mirror")


@pytest.mark.slow
def test_stylelight_protocol_in_cycles(tmp_path):
    """Identical maps score 0; a brighter map scores ~0 on every metric too, because the
    protocol's tone map normalises exposure before rendering; a tinted map does not."""
    for name, env in (("base", sun_map()), ("bright", sun_map(gain=4.0)), ("tint", sun_map(tint=(1.0, 0.6, 0.3)))):
        hdrio.write_rgb(tmp_path / f"{name}.exr", env)
    base = str(tmp_path / "base.exr")
    same, bright, tint = spheres.protocol_scores_many(
        [(base, base), (tmp_path / "bright.exr", base), (tmp_path / "tint.exr", base)], tmp_path / "cache",
        protocol="stylelight", executor="serial", workers=2, scale=0.1, progress=False)
    assert all(v == pytest.approx(0.0, abs=1e-5) for v in same.values())
    for s in spheres.SPHERES["stylelight"]:
        assert tint[f"stylelight-rmse/{s}"] > 0.01 and tint[f"stylelight-angular/{s}"] > 1.0
        assert bright[f"stylelight-rmse/{s}"] < 0.05 * tint[f"stylelight-rmse/{s}"]
    render = spheres.render_protocol("stylelight", [base], tmp_path / "cache", scale=0.1, progress=False)[base]
    rgb, alpha = spheres.read_render(render["mirror"])
    assert rgb.shape == (54, 96, 3) and 0.05 < float((alpha > 0).mean()) < 0.5  # the sphere, not the frame
    assert (render["mirror"].parent / "settings.json").exists()


@pytest.mark.slow
def test_weber_protocol_in_cycles(tmp_path):
    """Identical maps score 0; a brighter map: si-RMSE ~0 but RMSE > 0 (no tone mapping)."""
    hdrio.write_rgb(tmp_path / "base.exr", sun_map())
    hdrio.write_rgb(tmp_path / "bright.exr", sun_map(gain=3.0))
    base = str(tmp_path / "base.exr")
    same, bright = spheres.protocol_scores_many([(base, base), (tmp_path / "bright.exr", base)], tmp_path / "cache",
                                                protocol="weber", executor="serial", workers=2, scale=0.125,
                                                progress=False)
    assert same["weber-rmse"] == 0.0 and same["weber-psnr"] == 100.0
    assert bright["weber-rmse"] > 0.05
    assert bright["weber-si-rmse"] < 0.05 * bright["weber-rmse"]
    assert bright["weber-angular"] < 1.0
    assert images.get_metric("weber-rmse").aggregate == "median"


@pytest.mark.slow
def test_fresh_protocol_renders_repeat_bit_for_bit(tmp_path):
    """Two fresh renders of the same map (two caches, two Blender children) give the same pixels:
    the spheres' normals are set, not left to Blender's lazy recomputation (docs/rendering.md)."""
    hdrio.write_rgb(tmp_path / "base.exr", sun_map())
    base = str(tmp_path / "base.exr")
    first, second = (spheres.render_protocol("weber", [base], tmp_path / f"cache{i}", scale=0.125,
                                             progress=False)[base] for i in (1, 2))
    assert first.keys() == second.keys() and first
    for key in first:
        a_rgb, a_alpha = spheres.read_render(first[key])
        b_rgb, b_alpha = spheres.read_render(second[key])
        assert np.array_equal(a_rgb, b_rgb) and np.array_equal(a_alpha, b_alpha), key
