"""Emitter detection (lights.detect_emitters, docs/labels.md "Emitter detection"): every light as
one region whatever its size, energy shares over the sphere, the same lights at several
resolutions, robustness (noise, negatives, NaN, clipping plateaus, halos, fragments, the seam),
the `cuboidmaps lights` inputs (.exr, .hdr, LDR)."""
import json

import cv2
import numpy as np
import pytest

from cuboidmaps import conventions as cv
from cuboidmaps import hdrio
from cuboidmaps.cli import main
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.labeling import label_bench as B
from cuboidmaps.labeling import lights as L


def scene(h: int, w: int, spots=(), rects=(), ambient: float = 1000.0) -> np.ndarray:
    """A grey panorama of `ambient` with bright rectangles drawn by angle, so that the same scene
    can be drawn at any resolution: rects [((lon0, lon1, lat0, lat1) degrees, value)]; spots are
    rects too (kept apart for readability). Antialiased: a pixel takes the value in proportion
    to the solid angle of it that the rectangle covers, so each one's energy is the same at
    every resolution."""
    lon_e = np.linspace(-180.0, 180.0, w + 1)
    lat_e = np.linspace(90.0, -90.0, h + 1)
    img = np.full((h, w), ambient, np.float64)
    for (lo0, lo1, la0, la1), v in tuple(spots) + tuple(rects):
        fx = np.clip(np.minimum(lon_e[1:], lo1) - np.maximum(lon_e[:-1], lo0), 0, None) / (360.0 / w)
        s_hi = np.sin(np.radians(np.minimum(lat_e[:-1], la1)))
        s_lo = np.sin(np.radians(np.maximum(lat_e[1:], la0)))
        full = np.sin(np.radians(lat_e[:-1])) - np.sin(np.radians(lat_e[1:]))
        fy = np.clip(s_hi - s_lo, 0, None) / full
        img += (v - ambient) * fy[:, None] * fx[None, :]
    return np.repeat(img.astype(np.float32)[..., None], 3, axis=2)


def test_a_small_spot_holding_energy_is_found_beside_a_window():
    # a ceiling spot of 4 pixels at 1024 x 512 that holds ~15 % of the energy: the thesis's
    # 1.5 % area rule refuses it, emitter detection keeps it
    img = scene(512, 1024, spots=[((10.0, 10.7, 60.0, 60.7), 5e7)],
                rects=[((-70.0, -30.0, 0.0, 30.0), 30000.0)])
    d = L.detect_emitters(img)
    assert len(d.emitters) == 2
    spot = min(d.emitters, key=lambda e: e.pixels)
    assert spot.pixels <= 9 and spot.energy_share > 0.05
    lon, lat = np.degrees(np.arctan2(spot.direction[1], spot.direction[0])), np.degrees(np.arcsin(spot.direction[2]))
    assert lat == pytest.approx(60.35, abs=0.5)
    th = L.detect_lights(img, None, L.THESIS_THRESHOLDS)
    assert len(th.lights) == 1  # the window only
    assert sum(e.energy_share for e in d.emitters) < 1.0


def test_energy_share_is_luminance_times_solid_angle():
    img = scene(256, 512, rects=[((0.0, 90.0, 0.0, 90.0), 9000.0)], ambient=1000.0)
    d = L.detect_emitters(img)
    (e,) = d.emitters
    # the octant holds 1/8 of the sphere: 9000 / (9000 / 8 + 1000 * 7 / 8)
    assert e.energy_share == pytest.approx(9000 / 8 / (9000 / 8 + 1000 * 7 / 8), rel=0.02)
    assert e.solid_angle_sr == pytest.approx(4 * np.pi / 8, rel=0.02)
    assert e.rgb == pytest.approx((9000.0, 9000.0, 9000.0))


ANGULAR_SCENE = dict(spots=[((40.0, 41.0, 55.0, 56.0), 3e6), ((-100.0, -99.0, 70.0, 71.5), 2e6)],
                     rects=[((-70.0, -30.0, 0.0, 30.0), 25000.0), ((100.0, 160.0, 80.0, 86.0), 40000.0),
                            ((10.0, 12.0, -5.0, 25.0), 30000.0)])


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b), -1.0, 1.0))))


def test_same_lights_at_every_resolution():
    # one scene drawn by angle at several widths: the same lights in the same places (each
    # paired with the nearest of the 4096-wide run), energies within 5 %
    runs = [L.detect_emitters(scene(w // 2, w, **ANGULAR_SCENE)) for w in (1024, 2048, 4096)]
    ref = runs[-1]
    assert len(ref.emitters) == 5
    for d in runs:
        assert len(d.emitters) == len(ref.emitters)
        for a in d.emitters:
            b = min(ref.emitters, key=lambda e: _angle_deg(a.direction, e.direction))
            assert _angle_deg(a.direction, b.direction) < 1.0
            assert a.energy_share == pytest.approx(b.energy_share, rel=0.05)


def test_a_window_with_mullions_is_one_light_and_separate_spots_stay_apart():
    panes = [((-40.0 + 10 * k, -40.0 + 10 * k + 9.0, 0.0, 25.0), 20000.0) for k in range(4)]
    spots = [((60.0, 64.0, 50.0, 54.0), 40000.0), ((80.0, 84.0, 50.0, 54.0), 40000.0)]
    d = L.detect_emitters(scene(512, 1024, spots=spots, rects=panes))
    assert len(d.emitters) == 3
    window = max(d.emitters, key=lambda e: e.pixels)
    x0, _, x1, _ = window.bbox
    assert (x1 - x0) == pytest.approx(39 / 360 * 1024, abs=2)


def test_a_light_across_the_seam_is_one_light():
    d = L.detect_emitters(scene(256, 512, rects=[((170.0, 180.0, 0.0, 20.0), 30000.0),
                                                 ((-180.0, -170.0, 0.0, 20.0), 30000.0)]))
    (e,) = d.emitters
    assert e.bbox[2] > 512  # wraps
    assert abs(e.direction[1]) < 0.02 and e.direction[0] < -0.9  # centred on the seam (lon 180)


def test_noise_negatives_nan_and_a_halo():
    rng = np.random.default_rng(0)
    img = scene(256, 512, rects=[((0.0, 10.0, 20.0, 30.0), 40000.0)])
    img *= rng.normal(1.0, 0.05, img.shape).astype(np.float32)         # noise
    img[100:104, 300:304] = -50.0                                     # negatives
    img[10, 10] = np.nan
    img[200, 5] = np.inf
    glow = cv2.GaussianBlur(np.where(img[..., 1] > 30000, 8000.0, 0.0).astype(np.float32), (0, 0), 3.0)
    img += glow[..., None]                                            # a halo round the light
    img[50, 400] = 60000.0                                            # one hot pixel
    d = L.detect_emitters(img)
    assert len(d.emitters) == 1
    assert d.stray.any and "negative" in d.stray.kinds and "nan" in d.stray.kinds
    assert np.isfinite(d.emitters[0].energy_share)


@pytest.mark.parametrize("clip", [65504.0, 1.0])
def test_clipping_plateaus(clip):
    # an HDR capture clipped at half-float max, or an LDR one at 1.0: the plateau is one light
    amb = 1000.0 if clip > 1 else 0.05
    img = scene(256, 512, rects=[((0.0, 20.0, 10.0, 30.0), clip), ((100.0, 103.0, 60.0, 63.0), clip)],
                ambient=amb)
    d = L.detect_emitters(img)
    assert len(d.emitters) == 2
    assert all(e.peak == clip for e in d.emitters)


def test_all_black_and_flat_panoramas_have_no_emitters():
    assert L.detect_emitters(np.zeros((32, 64, 3), np.float32)).emitters == []
    assert L.detect_emitters(np.full((32, 64, 3), 7.0, np.float32)).emitters == []


def test_cli_reads_exr_hdr_and_ldr(tmp_path, capsys):
    img = scene(128, 256, rects=[((0.0, 45.0, 0.0, 30.0), 30000.0)], ambient=1000.0)
    exr, hdr, png = tmp_path / "p.exr", tmp_path / "p.hdr", tmp_path / "p.png"
    hdrio.write_rgb(exr, img)
    assert cv2.imwrite(str(hdr), img[..., ::-1].copy())
    ldr = (np.clip(img / 30000.0, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8)
    assert cv2.imwrite(str(png), ldr)
    out = {}
    for p in (exr, hdr, png):
        assert main(["lights", str(p), "--json"]) == 0
        out[p.suffix] = json.loads(capsys.readouterr().out)
    for k in (".exr", ".hdr", ".png"):
        (e,) = out[k]["emitters"]
        assert e["energy_share"] == pytest.approx(out[".exr"]["emitters"][0]["energy_share"], rel=0.1)
    assert out[".png"]["emitter_detection"]["relative_units"] is True and out[".png"]["input_notes"]
    assert out[".exr"]["lights"]  # the thesis rule beside: this light holds > 1.5 % of the panorama
    assert main(["lights", str(tmp_path / "missing.hdr")]) == 1


def test_floor_mask_takes_a_sun_patch_off_the_emitters():
    # a ceiling light and a sunlit floor patch as bright as a lamp: without the floor mask both
    # are emitters; with it (labelling passes the face segmentation's floor) the patch is listed
    # apart, and the light stays
    img = scene(256, 512, rects=[((20.0, 40.0, 60.0, 70.0), 40000.0), ((-60.0, -20.0, -60.0, -35.0), 20000.0)])
    assert len(L.detect_emitters(img).emitters) == 2
    floor = np.zeros((256, 512), bool)
    floor[int(256 * (90 + 25) / 180):] = True                       # below 25 degrees under the horizon
    d = L.detect_emitters(img, no_emitter_mask=floor)
    (light,), (patch,) = d.emitters, d.off_surface
    assert np.degrees(np.arcsin(light.direction[2])) > 55 and np.degrees(np.arcsin(patch.direction[2])) < -30
    assert d.to_json()["off_surface"][0]["pixels"] == patch.pixels
    with pytest.raises(CuboidmapsError):
        L.detect_emitters(img, no_emitter_mask=floor[:10])


def test_extent_joins_a_window_to_its_sunlit_reveal():
    # a window whose sky (8000) sits below tau (10 x the median = 10000; a bright ceiling light
    # keeps the cap at half the peak out of the way) with a sunlit reveal (12000) along its
    # bottom: the half-maximum extent makes it one light the size of the window; without the
    # extent only the reveal is found
    rects = [((100.0, 104.0, 70.0, 74.0), 50000.0), ((-40.0, 0.0, -10.0, 20.0), 8000.0),
             ((-40.0, 0.0, -10.0, -8.0), 5000.0)]                      # scene() adds: 12000 there
    img = scene(256, 512, rects=rects)
    window = lambda d: min(d.emitters, key=lambda e: abs(e.centroid[0] - 512 * 160 / 360))  # noqa: E731
    joined = window(L.detect_emitters(img))
    alone = window(L.detect_emitters(img, L.EmitterProfile(extent_fraction=1.0)))
    assert joined.bbox[3] - joined.bbox[1] == pytest.approx(30 / 180 * 256, abs=2)
    assert alone.bbox[3] - alone.bbox[1] <= 4
    assert joined.energy_share > 5 * alone.energy_share


def test_extent_follows_each_lights_own_peak_so_a_glow_does_not_join_two_spots():
    # two spots 10 degrees apart with a glow between them above the extent threshold (half of
    # tau) but below half of the spots' peak: two lights, each without the glow
    rects = [((0.0, 3.0, 40.0, 43.0), 40000.0), ((13.0, 16.0, 40.0, 43.0), 40000.0),
             ((3.0, 13.0, 40.0, 43.0), 6000.0)]
    d = L.detect_emitters(scene(256, 512, rects=rects))
    p = L.ENERGY_PROFILE
    assert 6000 >= max(p.min_contrast * d.reference_level, p.extent_fraction * d.threshold)  # the glow may extend
    assert len(d.emitters) == 2
    assert all(e.pixels <= 5 * 5 for e in d.emitters)  # 3 degrees (4.3 pixels) square each; the glow is 14 wide
    assert all(e.peak == 40000 for e in d.emitters)


@pytest.mark.parametrize("channel", [0, 1, 2])
def test_one_infinite_channel_is_a_stray_pixel(channel):
    # +inf in one channel makes the luminance +inf or NaN; the preparation's one pass finds it
    img = scene(32, 64, rects=[((0.0, 40.0, 0.0, 30.0), 30000.0)])
    img[3, 5, channel] = np.inf
    prep = L.prepare(img)
    assert prep.stray.kinds["posinf"].first == (3, 5) and prep.valid is not None and not prep.valid[3, 5]
    assert np.isfinite(prep.scalar).all() and prep.scalar_max == pytest.approx(30000.0)


def test_the_weakest_lights_keep_their_energy_at_every_resolution():
    # spots of 0.5 to 3 degrees, each about 0.25 % of the energy (0.5 degree: 1.4 pixels at
    # 1024 wide), beside a window holding a third of it: the same lights at 1K, 2K and 4K,
    # every energy within 5 % of the 4K one, except where the light's rim share (its energy
    # uncertainty on that pixel grid) says more: the 3-degree spot at 2.2 x the threshold is
    # 8.5 pixels across at 1K, its edge pixels hold 7 % of its energy, and it is 5.3 % low there
    sizes = [0.5, 1.0, 2.0, 3.0]
    spots = [((-170.0 + 40 * k, -170.0 + 40 * k + s, 30.0 + 3 * k, 30.0 + 3 * k + s), 2e5 / s ** 2)
             for k, s in enumerate(sizes)]
    rects = [((-60.0, -20.0, -5.0, 25.0), 20000.0)]
    runs = [L.detect_emitters(scene(w // 2, w, spots=spots, rects=rects)) for w in (1024, 2048, 4096)]
    ref = runs[-1]
    assert len(ref.emitters) == 5 and min(e.energy_share for e in ref.emitters) < 0.003
    for d in runs:
        assert len(d.emitters) == 5
        for e in ref.emitters:
            b = min(d.emitters, key=lambda f: _angle_deg(e.direction, f.direction))
            assert _angle_deg(e.direction, b.direction) < 0.5
            assert b.energy_share == pytest.approx(e.energy_share, rel=max(0.05, b.rim_share + e.rim_share))
            if b.rim_share + e.rim_share <= 0.05:
                assert b.energy_share == pytest.approx(e.energy_share, rel=0.05)
    # the caveat is not vacuous: one light at 1K needs it, and none at 2K
    assert sum(e.rim_share > 0.05 for e in runs[0].emitters) == 1
    assert all(e.rim_share <= 0.05 for e in runs[1].emitters)


def test_a_patch_mostly_on_the_floor_by_pixels_is_off_even_when_its_energy_is_not():
    # one bright region from the nadir up a low wall: most of its pixels on the floor (rows near
    # the pole), most of its energy on the wall (rows there hold more solid angle). Face
    # assignment goes by pixels, so it must leave the emitters (else it lands on the floor face
    # as a false light)
    img = scene(256, 512, rects=[((-60.0, -20.0, -89.0, -50.0), 15000.0), ((-60.0, -20.0, -50.0, -30.0), 20000.0),
                                  ((20.0, 40.0, 60.0, 70.0), 40000.0)])
    floor = np.zeros((256, 512), bool)
    floor[int(256 * (90 + 50) / 180):] = True                       # below 50 degrees under the horizon
    d = L.detect_emitters(img, no_emitter_mask=floor)
    assert len(d.emitters) == 1 and np.degrees(np.arcsin(d.emitters[0].direction[2])) > 55
    (patch,) = d.off_surface
    on_floor = floor[patch.rows, patch.cols]
    assert 2 * on_floor.sum() > patch.pixels                        # by pixels: the floor's
    omega = np.cos(np.radians(np.linspace(90, -90, 257)[:-1] - 90 / 256))[patch.rows]
    assert 2 * (omega * on_floor).sum() < omega.sum()               # by energy-ish: the wall's
