"""Emitter detection where it used to be wrong (issue 13, docs/labels.md "Emitter detection"):
a lamp on the lit floor it touches, a lit diffuse floor that holds energy but is no emitter, a
window's panes that a 512-wide grid kept apart; and two real captures (bpy's CC0 studio lights)
with their lights annotated by hand, at 1024 and 512 wide."""
import numpy as np
import pytest

from cuboidmaps.labeling import lights as L
from cuboidmaps.labeling import lights_real as R
from test_lights_emitters import scene

#: a studio-like panorama: dark curtains (0.003), a grey floor below 10 degrees under the horizon
#: lit to 0.15 by a globe lamp (500) and a spot (480): the floor holds energy, is 50 x the
#: median, and is no emitter
FLOOR = ((-180.0, 180.0, -90.0, -10.0), 0.15)
SPOT = ((-60.0, -58.0, 20.0, 22.0), 480.0)


def _lonlat(e):
    x, y, z = e.direction
    return np.degrees(np.arctan2(y, x)), np.degrees(np.arcsin(z))


def test_a_lamp_touching_the_lit_floor_is_split_from_it():
    # the globe overlaps the floor: one connected bright region (before: one "emitter" of 92 %
    # of the energy spread over the whole floor, rgb 1.2); its peak is 3000 x its median, so it
    # is detected again inside with that median as the reference, and the floor left over is no
    # brighter than a white surface lit by the rest could be
    globe = ((20.0, 26.0, -14.0, -8.0), 500.0)
    d = L.detect_emitters(scene(256, 512, rects=[FLOOR, globe, SPOT], ambient=0.003))
    assert len(d.emitters) == 2
    lamp = max(d.emitters, key=lambda e: e.energy)
    lon, lat = _lonlat(lamp)
    assert lamp.luminance > 400 and lamp.solid_angle_sr < 0.02
    assert abs(lat + 11.0) < 1.5 and abs(abs(lon) - 23.0) < 1.5
    assert all(e.bbox[2] - e.bbox[0] < 20 for e in d.emitters)   # nothing as wide as the floor


def test_a_lit_floor_apart_from_the_lamps_is_a_lit_surface():
    # the same floor, the lamps above the horizon: the floor is a region of its own, 50 x the
    # median, 11 % of the energy (before: an emitter); at 0.15 it is under the 1.4 that a white
    # diffuse plane lit by the lamps could send back, so it is listed as lit_surface
    globe = ((20.0, 26.0, -4.0, 2.0), 500.0)
    d = L.detect_emitters(scene(256, 512, rects=[FLOOR, globe, SPOT], ambient=0.003))
    assert len(d.emitters) == 2 and all(e.luminance > 200 for e in d.emitters)
    (floor,) = d.lit_surface
    assert floor.luminance == pytest.approx(0.15, rel=0.05) and floor.bbox[2] - floor.bbox[0] == 512
    assert "lit_surface" in d.to_json()
    # the test off (albedo 0): the floor is an emitter again
    off = L.detect_emitters(scene(256, 512, rects=[FLOOR, globe, SPOT], ambient=0.003),
                            L.EmitterProfile(diffuse_albedo=0.0))
    assert len(off.emitters) == 3 and not off.lit_surface


def test_a_window_with_the_sun_in_it_stays_one_light():
    # peak (sun) / median (sky) is 1000, so the window is detected again inside; its sky, the
    # base, is brighter than any lit surface could be and keeps the window whole
    d = L.detect_emitters(scene(256, 512, rects=[((-40.0, -10.0, 0.0, 30.0), 5000.0),
                                                 ((-26.0, -25.5, 20.0, 20.5), 5e6)], ambient=300.0))
    (w,) = d.emitters
    assert w.bbox[2] - w.bbox[0] >= 42 and not d.lit_surface


@pytest.mark.parametrize("width", [512, 1024, 2048])
def test_two_panes_2_4_degrees_apart_are_one_window_at_every_width(width):
    # cells of half merge_deg rounded to the nearest pixel were 0.7 degrees at 512 (1.05 at
    # 1024 and 2048): the panes were two lights at 512 only; rounded up, one at every width
    img = scene(width // 2, width, rects=[((-40.0, -20.0, 0.0, 30.0), 5000.0), ((-17.6, 0.0, 0.0, 30.0), 5000.0)],
                ambient=300.0)
    assert len(L.detect_emitters(img).emitters) == 1


WORLD = R.captures_folder()


@pytest.mark.skipif(WORLD is None, reason="bpy's studio-light captures (bpy/<version>/datafiles/studiolights/"
                                          "world/*.exr) are absent")
@pytest.mark.parametrize("name", ["studio", "interior"])
@pytest.mark.parametrize("width", [1024, 512])
def test_real_capture_lights_one_to_one(name, width):
    # every annotated light holds exactly one emitter's centroid, and every emitter lies in an
    # annotated box; the one annotation that is not a light (a mirror's image of the window) is
    # named in KNOWN_REFLECTIONS and must be the only extra
    d = L.detect_emitters(R.load(WORLD, name, width))
    inside, outside = R.match(d, name)
    assert outside == [], [d.emitters[i].bbox for i in outside]
    assert {k: len(v) for k, v in inside.items()} == {k: 1 for k in inside}
    real = [i for k, v in inside.items() if k not in R.KNOWN_REFLECTIONS.get(name, ()) for i in v]
    assert len(real) == len(R.ANNOTATIONS[name]) - len(R.KNOWN_REFLECTIONS.get(name, ()))
    if name == "studio":
        # the floor (0.14, 3.25 sr) was an emitter with 37 % of the energy: now no emitter is
        # wider than a lamp and the lamps hold 94 % of the energy
        assert max(e.solid_angle_sr for e in d.emitters) < 0.05
        assert sum(e.energy_share for e in d.emitters) > 0.9


def _thin_strip(split_cols: int) -> np.ndarray:
    """256 x 128, ambient 1500 (tau 15000): a strip one pixel thick at 20000 along row 40 for 10
    columns, then `split_cols` columns where it crosses to row 41 (each of the two pixels holds
    45 % of it), then 10 columns along row 41."""
    img = np.full((128, 256), 1500.0, np.float32)
    img[40, 100:110] = 20000.0
    part = 0.45 * 20000.0 + 0.55 * 1500.0
    img[40:42, 110:110 + split_cols] = part
    img[41, 110 + split_cols:120 + split_cols] = 20000.0
    return np.repeat(img[..., None], 3, axis=2)


def test_a_thin_strip_crossing_pixel_rows_is_one_light():
    # where the strip crosses rows each pixel holds 45 % of it, under half the peak: the half
    # maximum cut it in two (home0007/r4's ceiling strip l25 in the demo set). The two pixels
    # add up to 90 % of the peak, a coverage split and not a valley: one light, bridge included
    d = L.detect_emitters(_thin_strip(5))
    (e,) = d.emitters
    assert e.pixels == 10 + 2 * 5 + 10 and e.bbox == (100, 40, 125, 42)


def test_a_glow_between_two_lights_is_not_a_coverage_bridge():
    # the same two fragments with a 5-column glow at 30 % of the peak between them (above the
    # extent level, so the first pass joins them): two glow pixels sum to 60 % of the peak, a
    # valley and not the 75 % a coverage split keeps: two lights
    img = _thin_strip(5)
    img[40:42, 110:115] = 1500.0
    img[40, 110:115] = 0.3 * 20000.0
    assert len(L.detect_emitters(img).emitters) == 2


@pytest.mark.parametrize("occluder_m, in_view", [(None, True), (2.0, False)])
def test_scorer_counts_a_subpixel_light_in_view(tmp_path, occluder_m, in_view):
    # a ceiling spot that the face-index mask misses (0 pixels: the id pass takes one sample per
    # pixel) but that the render shows: demo home0007/r0 ceiling l0, detected and scored a false
    # positive. In view when the depth at its centre's pixel reaches it; not behind an occluder
    from cuboidmaps import conventions as cv
    from cuboidmaps import hdrio, schema
    from cuboidmaps.labeling import label_check as lc

    h, w = 32, 64
    pose = np.eye(4)
    pose[:3, 3] = (0.0, 0.0, 1.5)
    schema.write_json(tmp_path / schema.POSE_JSON, {"camera_to_world": pose.tolist()})
    centre = np.array([2.0, 1.0, 3.0])
    rel = centre - pose[:3, 3]
    depth = np.full((h, w), float(np.linalg.norm(rel)) + 0.01, np.float32)   # the ceiling just behind it
    if occluder_m is not None:
        x, y = cv.direction_to_pixel(rel, h, w)
        depth[max(int(y) - 2, 0):int(y) + 3, int(x) - 2:int(x) + 3] = occluder_m
    hdrio.write_depth(tmp_path / schema.DEPTH_EXR, depth)
    corners = [list(centre + d) for d in ((-0.05, -0.05, 0), (0.05, -0.05, 0), (0.05, 0.05, 0), (-0.05, 0.05, 0))]
    truth = {"lights": [{"id": "l0", "space": "r0", "face": "ceiling", "corners": corners},
                        {"id": "l1", "space": "r0", "face": "ceiling", "corners": corners}]}
    legend = [{"id": 7, "kind": "light", "light": "l0", "space": "r0"},
              {"id": 8, "kind": "light", "light": "l1", "space": "r0"}]
    tmask = np.zeros((h, w), np.int64)
    tmask[0, 0] = 8   # l1 has a pixel in the mask: counted as usual, not here
    assert lc._lights_in_view_unmasked(truth, legend, "r0", tmp_path, tmask) == ([7] if in_view else [])


@pytest.mark.parametrize("width", [256, 512, 1024])
def test_a_thin_slanted_strip_is_one_light_at_every_width(width):
    # a strip 0.5 degrees thick rising 1.4 degrees over 20 (drawn by angle, antialiased): at
    # 256 wide it is a third of a pixel thick and crosses two pixel rows; one light at every
    # width, with the coverage bridges as without them
    rects = [((0.5 * k, 0.5 * (k + 1), 30.0 + 0.035 * k, 30.5 + 0.035 * k), 30000.0) for k in range(40)]
    d = L.detect_emitters(scene(width // 2, width, rects=rects, ambient=2000.0))
    (e,) = d.emitters
    assert abs(_lonlat(e)[1] - 30.95) < 0.5


@pytest.mark.skipif(WORLD is None, reason="bpy's studio-light captures (bpy/<version>/datafiles/studiolights/"
                                          "world/*.exr) are absent")
@pytest.mark.parametrize("name", ["studio", "interior"])
def test_real_capture_lights_survive_noise_and_scale(name):
    # 3 % multiplicative noise (seeded) and another HDR scale (x 1000): the same lights, one to one
    rgb = R.load(WORLD, name, 512)
    noise = np.random.default_rng(0).standard_normal(rgb.shape).astype(np.float32)
    for img in (rgb * (1 + 0.03 * noise), rgb * np.float32(1000)):
        d = L.detect_emitters(img)
        inside, outside = R.match(d, name)
        assert outside == [] and all(len(v) == 1 for v in inside.values())
