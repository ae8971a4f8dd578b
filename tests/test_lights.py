"""Light detection (labeling/lights.py, docs/labels.md): the thesis's semantics, fast == reference
pixel for pixel, several lights, seam and poles, stray pixels, black and saturated panoramas,
ambient, profiles and the `cuboidmaps lights` command."""
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from cuboidmaps import hdrio
from cuboidmaps.cli import main
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.labeling import lights as L
from cuboidmaps.schema import THESIS_THRESHOLDS, Thresholds, write_json

TH = Thresholds(name="test", light_min=10.0, grow_fraction=0.8, min_light_fraction=0.01, ambient_max=10.0)
VENV_CLI = Path(sys.executable).with_name("cuboidmaps")


def grey(values) -> np.ndarray:
    v = np.asarray(values, dtype=np.float32)
    return np.repeat(v[..., None], 3, axis=2)


def both(rgb, region=None, th=TH, growth="centred", **kw):
    ref = L.detect_lights(rgb, region, th, method="reference", growth=growth, **kw)
    fast = L.detect_lights(rgb, region, th, method="fast", growth=growth, **kw)
    assert L.same_candidates(ref, fast), "fast and reference differ"
    assert [lt.to_json() for lt in ref.lights] == [lt.to_json() for lt in fast.lights]
    assert ref.ambient == fast.ambient
    return fast


# ---------------------------------------------------------------- identical masks
values = st.sampled_from([0.0, 1.0, 3.0, 8.0, 9.0, 10.0, 11.0, 12.5, 14.0, 16.0, 20.0, 20.0, 25.0])


@st.composite
def panoramas(draw):
    h = draw(st.integers(1, 14))
    w = draw(st.integers(1, 28))
    img = draw(arrays(np.float32, (h, w), elements=values))
    if draw(st.booleans()):  # break ties in part of the image
        img = img + draw(arrays(np.float32, (h, w), elements=st.sampled_from([0.0, 0.0, 0.25, 0.5])))
    region = draw(st.one_of(st.none(), arrays(np.bool_, (h, w), elements=st.booleans())))
    th = Thresholds(name="h", light_min=draw(st.sampled_from([5.0, 9.5, 10.0, 15.0])),
                    grow_fraction=draw(st.sampled_from([0.3, 0.5, 0.8, 0.95])),
                    min_light_fraction=draw(st.sampled_from([0.01, 0.05, 0.2, 1.0])), ambient_max=12.0)
    return img, region, th


@settings(max_examples=250)
@given(panoramas(), st.sampled_from(L.GROWTHS))
def test_fast_equals_reference_property(case, growth):
    img, region, th = case
    both(grey(img), region, th, growth)


def _structured(rng, h, w):
    """Background with noise plus rectangles and blobs, some across the seam or at the poles,
    some tied plateaus, some with gradients."""
    img = rng.random((h, w)).astype(np.float32) * 6
    for _ in range(int(rng.integers(1, 7))):
        rh, rw = int(rng.integers(1, max(2, h // 2))), int(rng.integers(1, max(2, w // 2)))
        y = int(rng.choice([0, h - rh, int(rng.integers(0, max(1, h - rh)))]))
        x = int(rng.integers(0, w))
        level = float(rng.choice([11, 14, 20, 30, 45]))
        ys, xs = np.arange(y, y + rh), np.mod(np.arange(x, x + rw), w)
        kind = rng.integers(0, 3)
        if kind == 0:
            patch = np.full((rh, rw), level, np.float32)             # saturated plateau: ties
        elif kind == 1:
            patch = level * (1 + 0.05 * rng.standard_normal((rh, rw))).astype(np.float32)
        else:
            gy, gx = np.meshgrid(np.linspace(0.6, 1, rh), np.linspace(0.6, 1, rw), indexing="ij")
            patch = (level * gy * gx).astype(np.float32)             # gradient: a cascade of candidates
        img[np.ix_(ys, xs)] = np.maximum(img[np.ix_(ys, xs)], patch)
    return img


@pytest.mark.parametrize("growth", L.GROWTHS)
def test_fast_equals_reference_structured(growth):
    rng = np.random.default_rng(7)
    for i in range(60):
        h, w = int(rng.integers(4, 40)), int(rng.integers(4, 80))
        img = _structured(rng, h, w)
        region = None if i % 3 else rng.random((h, w)) < 0.9
        th = Thresholds(name="s", light_min=float(rng.choice([10.0, 15.0])),
                        grow_fraction=float(rng.choice([0.5, 0.8])),
                        min_light_fraction=float(rng.choice([0.005, 0.02])), ambient_max=12.0)
        both(grey(img), region, th, growth)


def test_fast_equals_reference_on_the_bench_panorama():
    from cuboidmaps.labeling.label_bench import synthetic_panorama

    rgb = synthetic_panorama(256, 512, seed=3)
    det = both(rgb, None, THESIS_THRESHOLDS)
    assert len(det.lights) >= 2 and det.rejected


# ---------------------------------------------------------------- the thesis's semantics
def test_single_light_strength_size_and_fraction():
    img = np.zeros((20, 40), np.float32) + 2
    img[5:9, 10:16] = 20.0
    img[6, 12] = 25.0
    det = both(grey(img))
    (lt,) = det.lights
    assert lt.pixels == 24 and lt.bbox == (10, 5, 16, 9)
    assert lt.seed == (6, 12) and lt.peak == 25.0 and lt.threshold == pytest.approx(20.0)
    assert lt.strength_scalar == pytest.approx((23 * 20 + 25) / 24)
    assert lt.size_pct == pytest.approx(100 * 24 / 800)
    assert lt.fraction == pytest.approx(24 / 800) and lt.aspect == pytest.approx(6 / 4)
    assert lt.centroid[1] == pytest.approx(7.0)
    assert not lt.mask((20, 40))[0].any() and lt.mask((20, 40)).sum() == 24
    assert det.label_image().max() == 1


def test_pixels_below_the_threshold_are_not_light_but_are_zeroed():
    # A dimmer light inside the grown patch of a brighter one is lost: the patch is zeroed whole.
    img = np.zeros((20, 20), np.float32)
    img[8:12, 8:12] = 40.0
    img[6, 10] = 30.0               # ring 2 of the seed (8, 8), below 0.8 * 40 = 32
    img[10, 13] = 30.0              # ring 5: outside the final patch (ring 4 is empty)
    det = both(grey(img), th=replace(TH, min_light_fraction=0.001))
    assert [lt.pixels for lt in det.lights] == [16, 1]
    assert det.lights[1].seed == (10, 13) and det.rejected == []


def test_growth_stops_at_the_first_empty_ring():
    img = np.zeros((21, 21), np.float32)
    img[10, 10] = 50.0
    img[10, 13] = 45.0              # ring 3: rings 2 is empty, so it is not reached
    det = both(grey(img), th=replace(TH, min_light_fraction=1e-9))
    assert [lt.pixels for lt in det.lights] == [1, 1]
    img[10, 12] = 45.0              # now ring 2 holds a value: the growth reaches ring 3
    det = both(grey(img), th=replace(TH, min_light_fraction=1e-9))
    assert [lt.pixels for lt in det.lights] == [3]


def test_fraction_is_of_the_region_not_the_panorama():
    img = np.zeros((40, 80), np.float32) + 1
    img[0:10, 0:20] = 5.0           # another face, dark
    img[2:5, 2:6] = 30.0            # 12 px: 0.375 % of the panorama, 6 % of the 200-px face
    face = np.zeros((40, 80), bool)
    face[0:10, 0:20] = True
    th = replace(TH, min_light_fraction=0.015)
    assert both(grey(img), None, th).lights == []
    det = both(grey(img), face, th)
    (lt,) = det.lights
    assert lt.fraction == pytest.approx(12 / 200) and lt.size_pct == pytest.approx(6.0)
    assert det.region_pixels == 200 and det.region_bbox == (0, 0, 20, 10)
    assert lt.position == pytest.approx(((4 + 0.0) / 20, 3.5 / 10))


def test_several_lights_each_with_its_own_threshold():
    img = np.zeros((30, 60), np.float32) + 1
    img[2:6, 2:8] = 45.0
    img[10:14, 30:40] = 20.0
    img[20:28, 45:50] = 12.0
    det = both(grey(img))
    assert [lt.peak for lt in det.lights] == [45.0, 20.0, 12.0]
    assert [lt.threshold for lt in det.lights] == pytest.approx([36.0, 16.0, 9.6])
    assert [lt.pixels for lt in det.lights] == [24, 40, 40]
    s = det.summary()
    assert s["present"] and s["count"] == 3 and s["pixels"] == 104 and s["dominant"] == 1
    assert s["strength_scalar"] == pytest.approx((24 * 45 + 40 * 20 + 40 * 12) / 104)
    assert s["size_pct"] == pytest.approx(100 * 104 / 1800)


def test_ties_seed_at_the_first_maximum_and_literal_growth_chops_plateaus():
    img = np.zeros((20, 20), np.float32)
    img[4:14, 4:14] = 20.0          # a saturated plateau: every pixel ties
    th = replace(TH, min_light_fraction=0.2)
    cen = both(grey(img), th=th, growth="centred")
    assert [lt.pixels for lt in cen.lights] == [100] and cen.lights[0].seed == (4, 4)
    lit = both(grey(img), th=th, growth="literal")
    # 3x3 then 4x4 reaches down-right, 5x5 finds nothing up-left of the corner seed: 9-px pieces
    assert lit.lights == [] and lit.rejected[0].pixels == 9 and lit.rejected[0].seed == (4, 4)
    assert sum(lt.pixels for lt in lit.rejected) == 100


def test_light_across_the_seam_is_one_light():
    img = np.zeros((16, 32), np.float32) + 1
    img[6:9, 29:32] = 30.0
    img[6:9, 0:4] = 30.0
    img[7, 1] = 31.0
    det = both(grey(img))
    (lt,) = det.lights
    assert lt.pixels == 21 and lt.bbox == (29, 6, 36, 9)   # x1 > W: wraps
    assert lt.centroid[0] == pytest.approx(((29 + 30 + 31 + 32 + 33 + 34 + 35) / 7 + 0.5) % 32)
    assert lt.aspect == pytest.approx(7 / 3)


def test_light_at_the_pole_spanning_all_columns():
    img = np.zeros((16, 32), np.float32) + 1
    img[0:2, :] = 30.0
    img[0, 17] = 32.0
    det = both(grey(img))
    (lt,) = det.lights
    assert lt.pixels == 64 and lt.bbox == (0, 0, 32, 2)
    for growth in L.GROWTHS:
        both(grey(img), growth=growth)


# ---------------------------------------------------------------- stray, black, saturated
def test_stray_pixels_are_reported_never_nan():
    img = np.zeros((10, 20), np.float32) + 2
    img[3:6, 3:6] = 30.0
    rgb = grey(img)
    rgb[0, 5, 1] = np.nan
    rgb[2, 7, 0] = np.inf
    rgb[4, 4, 2] = -np.inf          # inside the light: that pixel is left out
    rgb[9, 1, 0] = -5.0
    det = both(rgb)
    k = det.stray.kinds
    assert k["nan"].count == 1 and k["nan"].first == (0, 5)
    assert k["posinf"].first == (2, 7) and k["neginf"].first == (4, 4) and k["negative"].first == (9, 1)
    assert det.stray.excluded.count == 3 and det.region_pixels == 197
    assert [lt.pixels for lt in det.lights] == [8]
    assert len(det.warnings) == 4 and "row 0, col 5" in det.warnings[0]
    json.dumps(det.to_json(), allow_nan=False)
    a = det.ambient
    assert a.pixels == 197 - 8 and all(np.isfinite(a.rgb))
    # the clamped negative pixel counts as (0, 2, 2)
    assert a.rgb[0] == pytest.approx((2 * 188 + 0) / 189)


def test_all_black_and_all_nan():
    det = both(np.zeros((8, 16, 3), np.float32))
    assert det.lights == [] and "all black" in det.warnings[0]
    assert det.ambient.scalar == 0.0 and det.ambient.pixels == 128
    det = both(np.full((4, 8, 3), np.nan, np.float32))
    assert det.region_pixels == 0 and det.ambient is None
    assert any("no pixels" in w for w in det.warnings)
    json.dumps(det.to_json(), allow_nan=False)


def test_saturated_panoramas():
    det = both(np.full((8, 16, 3), 65504.0, np.float32), th=THESIS_THRESHOLDS)
    assert det.lights == [] and det.rejected == [] and "same value" in det.warnings[0]
    assert det.ambient is None and any("ambient undefined" in w for w in det.warnings)
    img = np.zeros((10, 20), np.float32) + 100
    img[:, :5] = 65504.0            # 25 % clipped
    det = both(grey(img), th=THESIS_THRESHOLDS)
    assert any("saturated" in w and "25.0 %" in w for w in det.warnings)
    assert [lt.pixels for lt in det.lights] == [50]
    json.dumps(det.to_json(), allow_nan=False)


def test_empty_face_has_undefined_ambient():
    img = grey(np.ones((6, 12)))
    det = L.detect_lights(img, np.zeros((6, 12), bool), TH)
    assert det.ambient is None and det.region_pixels == 0 and det.lights == []
    with pytest.raises(CuboidmapsError, match="region"):
        L.detect_lights(img, np.zeros((6, 11), bool), TH)
    with pytest.raises(CuboidmapsError, match="rgb"):
        L.detect_lights(np.ones((6, 12)), None, TH)


# ---------------------------------------------------------------- ambient, colour, scalar
def test_ambient_drops_bright_and_light_pixels():
    rng = np.random.default_rng(1)
    rgb = (rng.random((20, 40, 3)) * 8).astype(np.float32)
    rgb[5:10, 5:12] = [30.0, 28.0, 20.0]
    rgb[15, 30] = [11.0, 11.0, 11.0]            # above ambient_max, no light (too small)
    th = replace(TH, ambient_max=10.0, min_light_fraction=0.02)
    det = both(rgb, th=th)
    lum = rgb @ np.array(L.LUMINANCE_WEIGHTS, np.float32)
    keep = lum <= 10.0
    keep[det.lights[0].mask((20, 40))] = False
    assert det.ambient.pixels == keep.sum()
    assert det.ambient.rgb == pytest.approx(tuple(rgb[keep].astype(np.float64).mean(axis=0)), rel=1e-9)
    lt = det.lights[0]
    assert lt.strength == pytest.approx((30.0, 28.0, 20.0))
    assert lt.colour == pytest.approx(tuple(np.array([30, 28, 20]) / lt.strength_scalar))
    # ambient_max above the light threshold: light pixels between t and ambient_max are removed too
    th2 = Thresholds(name="t2", light_min=10.0, grow_fraction=0.5, min_light_fraction=0.02, ambient_max=50.0)
    det2 = both(rgb, th=th2)
    keep2 = lum <= 50.0
    for lt in det2.lights:
        keep2[lt.mask((20, 40))] = False
    assert det2.ambient.pixels == keep2.sum()


def test_max_channel_scalar():
    rgb = np.zeros((10, 20, 3), np.float32) + 1
    rgb[2:6, 2:6] = [30.0, 1.0, 1.0]            # luminance 7.2: no light; max channel 30: a light
    assert both(rgb, scalar="luminance").lights == []
    det = both(rgb, scalar="max")
    assert [lt.pixels for lt in det.lights] == [16] and det.scalar_mode == "max"


# ---------------------------------------------------------------- profiles
def test_profiles_registry_and_relative_scale():
    assert L.get_profile("thesis") is THESIS_THRESHOLDS
    rel = L.get_profile("relative")
    assert rel.relative and set(L.PROFILES) == {"thesis", "relative"}
    with pytest.raises(CuboidmapsError, match="expected one of relative, thesis"):
        L.get_profile("nope")
    img = np.zeros((40, 80), np.float32) + 1000
    img[5:15, 5:25] = 40000.0
    a = both(grey(img), th=rel)
    b = both(grey(img / 1000), th=rel)          # unknown scale: same lights
    assert [lt.pixels for lt in a.lights] == [lt.pixels for lt in b.lights] == [200]
    assert a.reference_level == pytest.approx(1000) and a.thresholds.light_min == pytest.approx(12000)
    assert both(grey(img / 1000), th=THESIS_THRESHOLDS).lights == []
    assert "relative" in both(grey(img / 1000), th=THESIS_THRESHOLDS).notes[0]
    dark = both(np.zeros((4, 8, 3), np.float32), th=rel)
    assert dark.thresholds is None and dark.lights == [] and any("reference level" in w for w in dark.warnings)
    with pytest.raises(CuboidmapsError, match="grow_fraction"):
        L.detect_lights(grey(img), None, replace(TH, grow_fraction=1.5))


def test_detect_faces_resolves_relative_once():
    img = np.zeros((20, 40), np.float32) + 100
    img[:10] = 1.0                               # a dark ceiling with a light
    img[2:5, 10:20] = 2000.0
    faces = {"ceiling": np.zeros((20, 40), bool), "walls": np.zeros((20, 40), bool)}
    faces["ceiling"][:10] = True
    faces["walls"][10:] = True
    det = L.detect_faces(grey(img), faces, L.get_profile("relative"))
    assert det["ceiling"].reference_level == det["walls"].reference_level
    assert len(det["ceiling"].lights) == 1 and det["walls"].lights == []


def test_detect_faces_fast_equals_reference_with_a_face_across_the_seam():
    rng = np.random.default_rng(11)
    img = _structured(rng, 24, 48)
    rgb = grey(img)
    rgb[3, 7, 1] = np.nan
    rows = np.arange(24)[:, None]
    cols = np.arange(48)[None, :]
    faces = {"ceiling": np.broadcast_to(rows < 6, (24, 48)).copy(),
             "floor": np.broadcast_to(rows >= 18, (24, 48)).copy()}
    band = (rows >= 6) & (rows < 18)
    for k in range(4):                     # wall 0 straddles the seam
        faces[f"wall{k}"] = band & (((cols + 6) % 48) // 12 == k)
    th = Thresholds(name="f", light_min=10.0, grow_fraction=0.8, min_light_fraction=0.02, ambient_max=12.0)
    fast = L.detect_faces(rgb, faces, th)
    ref = L.detect_faces(rgb, faces, th, method="reference")
    assert sum(d.region_pixels for d in fast.values()) == 24 * 48 - 1
    assert fast["wall0"].region_bbox == (42, 6, 54, 18)
    for name in faces:
        assert L.same_candidates(fast[name], ref[name]), name
        assert fast[name].ambient == ref[name].ambient


# ---------------------------------------------------------------- the command
@pytest.fixture
def pano(tmp_path):
    img = np.zeros((32, 64), np.float32) + 500
    img[4:10, 60:64] = 30000.0
    img[4:10, 0:4] = 30000.0
    rgb = grey(img)
    rgb[20, 3, 0] = np.nan
    p = tmp_path / "pano.exr"
    hdrio.write_rgb(p, rgb)
    return p


def test_cli_json(pano, capsys):
    assert main(["lights", str(pano), "--json"]) == 0
    out = capsys.readouterr()
    d = json.loads(out.out)
    (lt,) = d["lights"]
    assert lt["bbox"] == [60, 4, 68, 10] and lt["pixels"] == 48 and lt["strength"] == [30000.0] * 3
    assert d["stray_pixels"]["nan"] == {"count": 1, "first": [20, 3]}
    assert "NaN" in out.err and d["warnings"]
    assert d["ambient"]["scalar"] == pytest.approx(500.0)
    assert main(["lights", str(pano), "--profile", "relative", "--json", "--method", "reference"]) == 0
    assert json.loads(capsys.readouterr().out)["lights"][0]["pixels"] == 48


def test_cli_text_dataset_profile_and_min_fraction(pano, tmp_path, capsys):
    assert main(["lights", str(pano)]) == 0
    assert "[60, 4, 68, 10]" in capsys.readouterr().out
    assert main(["lights", str(pano), "--min-fraction", "0.5", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["lights"] == []
    ds = tmp_path / "ds"
    write_json(ds / "dataset.json", {"format_version": 1, "name": "d", "source": "capture", "units": "metres",
                                     "hdr_scale": 1.0, "thresholds": {"name": "cap", "light_min": 40000.0,
                                                                       "grow_fraction": 0.8,
                                                                       "min_light_fraction": 0.015,
                                                                       "ambient_max": 40000.0}})
    assert main(["lights", str(pano), "--dataset", str(ds), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["lights"] == [] and d["profile"]["name"] == "cap"


def test_cli_exit_codes(pano, tmp_path):
    def run(*args):
        return subprocess.run([str(VENV_CLI), "lights", *args], capture_output=True, text=True, timeout=120)

    ok = run(str(pano), "--json")
    assert ok.returncode == 0 and json.loads(ok.stdout)["lights"]
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an exr at all")
    r = run(str(bad))
    assert r.returncode == 1 and "not an OpenEXR file" in r.stderr and "Traceback" not in r.stderr
    r = run(str(pano), "--profile", "nope")
    assert r.returncode == 2 and "expected one of relative, thesis" in r.stderr


def test_cli_errors_in_process(pano, tmp_path, capsys):
    assert main(["lights", str(tmp_path / "missing.exr")]) == 1
    assert "file not found" in capsys.readouterr().err
    assert main(["lights", str(pano), "--min-fraction", "2"]) == 2
    assert "--min-fraction" in capsys.readouterr().err
    assert main(["lights", str(pano), "--growth", "sideways"]) == 2
    assert main(["lights", str(pano), "--dataset", str(tmp_path / "nowhere")]) == 1
    assert "dataset.json: file not found" in capsys.readouterr().err


def test_label_bench_quick():
    from types import SimpleNamespace

    from cuboidmaps.labeling.label_bench import run

    out = run(SimpleNamespace(quick=True))
    assert out["identical_masks"] is True and out["lights"] == 3
    assert out["light_speedup_vs_reference"] > 1 and 0 < out["peak_rss_gb"] < 3
    assert out["emitter_detection_cpu_s"] > 0
    assert all(r["same_count"] and r["max_energy_rel_diff"] < 0.05 for r in out["emitter_resolution"])
