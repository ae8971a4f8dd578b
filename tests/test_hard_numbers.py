"""Numerically hard cases, by hypothesis, across the kernel and the stages: HDR values from 0
to 1e6 and subnormals, half-float overflow, all-black and saturated panoramas, a light at a
pole, extreme crop fields of view, points exactly on faces, edges and corners of a cuboid and at
a source panorama, degenerate cuboids, empty face segments, logits that overflow a naive
softmax, MSE on huge values. Outputs stay finite and every RuntimeWarning is an error. Each
property's example count is printed in the run's "cuboidmaps summaries" section. The limits
are documented in docs/reliability.md, "numbers"."""
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from cuboidmaps import conventions as cv
from cuboidmaps import geometry, hdrio
from cuboidmaps.cuboid_render import render_envmap, render_envmap_reference
from cuboidmaps.cuboidmap import CuboidMap, Light
from cuboidmaps.errors import CuboidmapsError

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

FIFTY = settings(max_examples=50)
TWENTY = settings(max_examples=20)  # properties whose example costs a file or a model

_count = {"n": 0}


def _seen():
    _count["n"] += 1


def run_property(prop, record_property, name):
    """Run the hypothesis property `prop`, print and record how many examples it tried."""
    _count["n"] = 0
    prop()
    line = f"hard numbers: {name}: {_count['n']} examples"
    record_property("cuboidmaps_summary", line)
    print(line)
    assert _count["n"] > 0


hdr_value = st.one_of(st.floats(0.0, 1e6, width=32), st.sampled_from([0.0, 1e-45, 1e-40, 1.1754942e-38, 65504.0,
                                                                      65520.0, 1e6]))


# ---------------------------------------------------------------- HDR files
def test_exr_round_trip_from_subnormals_to_1e6(tmp_path, record_property):
    @FIFTY
    @given(st.lists(hdr_value, min_size=12, max_size=12))
    def prop(values):
        _seen()
        rgb = np.asarray(values, np.float32).reshape(2, 2, 3)
        back = hdrio.read_rgb(hdrio.write_rgb(tmp_path / "a.exr", rgb))
        assert back.dtype == np.float32 and np.array_equal(back, rgb)  # float32 keeps subnormals exactly

    run_property(prop, record_property, "EXR float32 round trip, 0..1e6 and subnormals")


def test_half_float_overflow_is_refused_not_infinite(tmp_path, record_property):
    @FIFTY
    @given(st.lists(hdr_value, min_size=3, max_size=3))
    def prop(values):
        _seen()
        rgb = np.asarray(values, np.float32).reshape(1, 1, 3)
        path = tmp_path / "h.exr"
        path.unlink(missing_ok=True)  # the previous example's
        if np.abs(rgb).max() > 65504.0:
            with pytest.raises(CuboidmapsError, match="half-float maximum"):
                hdrio.write_rgb(path, rgb, half=True)
            assert not path.exists()  # refused before anything was written
            assert not any(p.name.startswith(".h.exr") for p in tmp_path.iterdir())
        else:
            back = hdrio.read_rgb(hdrio.write_rgb(path, rgb, half=True))
            assert np.isfinite(back).all()
            # half keeps 11 significant bits; values below its subnormal range flush to 0
            assert np.allclose(back, rgb, rtol=2 ** -10, atol=2 ** -24)

    run_property(prop, record_property, "EXR half: > 65504 refused, else finite within half precision")


# ---------------------------------------------------------------- directions and crops
def test_directions_at_and_near_the_poles_map_inside_the_panorama(record_property):
    @FIFTY
    @given(st.floats(-math.pi, math.pi), st.one_of(st.just(0.0), st.floats(0.0, 1e-6), st.floats(0.0, 1.0)),
           st.sampled_from([1.0, -1.0]), st.sampled_from([(8, 16), (1024, 2048)]))
    def prop(azimuth, off_pole, sign, size):
        _seen()
        h, w = size
        d = np.array([off_pole * math.cos(azimuth), off_pole * math.sin(azimuth), sign])
        x, y = cv.direction_to_pixel(d / np.linalg.norm(d), h, w)
        assert np.isfinite(x) and np.isfinite(y) and 0 <= x <= w and 0 <= y <= h
        back = cv.pixel_to_direction(x, y, h, w)
        assert np.isfinite(back).all() and abs(np.linalg.norm(back) - 1) < 1e-12

    run_property(prop, record_property, "direction <-> pixel at the poles")


def test_crops_at_extreme_fields_of_view_stay_finite(record_property):
    pano = np.random.default_rng(0).uniform(0, 1e6, (32, 64, 3)).astype(np.float32)

    @FIFTY
    @given(st.one_of(st.floats(1e-6, 0.01), st.floats(math.pi - 0.01, math.pi - 1e-6), st.floats(0.01, 3.0)),
           st.floats(-math.pi, math.pi), st.floats(-math.pi / 2, math.pi / 2))
    def prop(fov, yaw, pitch):
        _seen()
        d = geometry.perspective_directions(yaw, pitch, fov, 8, 8)
        assert np.isfinite(d).all() and np.allclose(np.linalg.norm(d, axis=-1), 1)
        crop = geometry.perspective_crop(pano, yaw, pitch, fov, 8, 8)
        assert np.isfinite(crop).all() and crop.min() >= 0 and crop.max() <= 1e6 * (1 + 1e-6)

    run_property(prop, record_property, "perspective crops, fov 1e-6 .. pi - 1e-6, any yaw and pitch")


# ---------------------------------------------------------------- cuboid maps
sizes = st.tuples(*[st.one_of(st.floats(1e-3, 50.0), st.sampled_from([1e-3, 1.0, 1e3]))] * 3)
ambients = st.tuples(*[hdr_value] * 3)


def _cuboid(size, ambient, light_rgb, yaw=0.3):
    faces = {f: tuple(float(a) * (i + 1) / 6 for a in ambient) for i, f in enumerate(cv.FACE_NAMES)}
    cm = CuboidMap(centre=(1.0, 2.0, 1.5), yaw=yaw, size=size, ambient=faces)
    face = cv.FACE_NAMES[5]
    ws, wt = cm.face_extent(face)
    return cm.with_lights([Light(face, (0.0, 0.0), (ws / 2, wt / 2), light_rgb)])


def _on_box(cm, corner):
    """A world point on the box surface: `corner` (3,) in {-1, 0, 1} per local axis, +-1 on the
    face, 0 at its centre (two +-1: an edge, three: a corner; all 0: the centre)."""
    return cm.to_world(np.asarray(corner, float) * cm.half)


def _envmap_on_the_box(record_property, check, name):
    @FIFTY
    @given(sizes, ambients, ambients, st.tuples(*[st.sampled_from([-1, 0, 1])] * 3), st.floats(-7.0, 7.0))
    def prop(size, ambient, light, corner, yaw):
        _seen()
        cm = _cuboid(size, ambient, light, yaw=yaw)
        m = render_envmap(cm, _on_box(cm, corner), 8, 16)
        assert m.dtype == np.float32 and m.shape == (8, 16, 3) and np.isfinite(m).all()
        check(m, max(max(ambient), max(light)))

    run_property(prop, record_property, name)


def test_envmaps_at_faces_edges_corners_of_degenerate_cuboids_are_finite(record_property):
    _envmap_on_the_box(record_property, lambda m, top: None,
                       "render_envmap on faces, edges, corners; sizes 1e-3..1e3; values 0..1e6: finite")


def test_envmaps_on_the_box_stay_within_their_inputs(record_property):
    def within(m, top):
        assert m.min() >= 0 and m.max() <= top * (1 + 1e-5) + 1e-30  # a box filter stays within its inputs

    _envmap_on_the_box(record_property, within, "render_envmap on the box: 0 <= value <= the brightest input")


def test_envmap_reference_agrees_at_the_centre_of_a_flat_box(record_property):
    """A box 1 mm high and a light on its floor: the analytic and brute-force maps stay finite
    and agree in mean (the flattest cuboid a labelling could give)."""
    @TWENTY
    @given(st.floats(1e-3, 0.01), ambients)
    def prop(height, ambient):
        _seen()
        assume(max(ambient) > 0)
        cm = _cuboid((3.0, 2.0, height), ambient, ambient)
        fast = render_envmap(cm, cm.to_world(np.zeros(3)), 8, 16)
        ref = render_envmap_reference(cm, cm.to_world(np.zeros(3)), 8, 16, supersample=4)
        assert np.isfinite(fast).all() and np.isfinite(ref).all()
        assert abs(fast.mean() - ref.mean()) <= 0.2 * max(ref.mean(), 1e-30)

    run_property(prop, record_property, "render_envmap vs reference in boxes 1..10 mm high")


def test_degenerate_cuboids_are_refused_by_name(record_property):
    @FIFTY
    @given(st.sampled_from([0.0, -1.0, math.inf, math.nan, -0.0]), st.integers(0, 2))
    def prop(bad, axis):
        _seen()
        size = [2.0, 2.0, 2.0]
        size[axis] = bad
        with pytest.raises(CuboidmapsError, match="size"):
            CuboidMap.constant((0, 0, 1), size, 100.0)

    run_property(prop, record_property, "zero, negative, infinite, NaN cuboid sizes refused")


# ---------------------------------------------------------------- light detection
def _finite_numbers(v) -> bool:
    """Every number in a JSON-able value is finite (None allowed: "no value")."""
    if isinstance(v, dict):
        return all(_finite_numbers(x) for x in v.values())
    if isinstance(v, (list, tuple)):
        return all(_finite_numbers(x) for x in v)
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return math.isfinite(v)
    return True


def test_light_detection_on_black_saturated_and_polar_panoramas(record_property):
    from cuboidmaps.labeling import lights

    @settings(max_examples=12)
    @given(st.sampled_from(["black", "saturated", "pole", "subnormal"]), st.floats(15001.0, 1e6),
           st.booleans(), st.sampled_from([(16, 32)]))
    def prop(kind, level, empty_region, size):
        _seen()
        h, w = size
        img = np.full((h, w, 3), 100.0, np.float32)
        if kind == "black":
            img[:] = 0.0
        elif kind == "saturated":
            img[:] = level
        elif kind == "pole":
            img[0] = level  # a light covering the zenith: every column of the top row
        else:
            img[:] = 1e-40
        region = np.zeros((h, w), bool) if empty_region else None
        det = lights.detect_lights(img, region)
        # an empty segment (or one with every pixel a light) has ambient None: documented, not NaN
        assert det.ambient is None or _finite_numbers(det.ambient.to_json())
        assert all(_finite_numbers(light.to_json()) for light in det.lights)
        if kind == "pole" and not empty_region:
            assert det.lights, "the zenith light was not found"
        em = lights.detect_emitters(img)
        assert math.isfinite(em.total_energy)
        for e in em.emitters:
            assert np.isfinite(e.direction).all() and math.isfinite(e.energy) and math.isfinite(e.energy_share)

    run_property(prop, record_property, "detect_lights / detect_emitters: black, saturated, polar, subnormal, "
                                        "empty segments")


# ---------------------------------------------------------------- models and metrics
def test_cross_entropy_on_logits_that_overflow_a_naive_softmax(record_property):
    """The cuboid model's loss and class choice on logits far past exp's float32 range (88):
    the heads' shapes as CuboidNet documents them, k = 3 classes."""
    import torch

    from cuboidmaps.baselines.cuboid import model as net

    k, b = 3, 4
    shapes = {"size": (b, k), "ambient": (b, len(net.FACES), k), "light": (b, len(net.LIGHT_FACES), 2),
              "strength": (b, len(net.LIGHT_FACES), k), "light_size": (b, len(net.LIGHT_FACES), k)}

    @FIFTY
    # the limit: the loss sums 17 tasks' cross-entropies in float32, each up to the logits'
    # range, so logits must stay within about +-1e37 (float32's maximum / 2 / 17); a spread of
    # 3.2e37 gives an infinite loss (hypothesis found it). No trained head comes near.
    @given(st.floats(-1e36, 1e36), st.floats(1000.0, 1e36), st.integers(0, 2 ** 31 - 1),
           st.floats(0.0, 0.5))
    def prop(centre, spread, seed, smoothing):
        _seen()
        g = torch.Generator().manual_seed(seed)
        out = {name: centre + spread * (torch.rand(shape, generator=g) * 2 - 1) for name, shape in shapes.items()}
        for v in out.values():  # both ends of the range in every head: exp() of one end overflows or
            v.view(b, -1)[0, :2] = torch.tensor([centre + spread, centre - spread])  # underflows to 0/0
        labels = torch.randint(-1, 2, (b, len(net.TASKS)), generator=g)
        loss = net.loss(out, labels, label_smoothing=smoothing)
        assert torch.isfinite(loss) and loss >= 0
        classes = net.predict_classes(out)
        assert classes.shape == (b, len(net.TASKS)) and (classes >= 0).all()

    run_property(prop, record_property, "cross-entropy on logits up to 1e36 (a naive softmax overflows past 88)")


def test_mse_metrics_on_huge_values_stay_finite(record_property):
    from cuboidmaps.metrics import images

    @FIFTY
    @given(st.floats(0.0, 1e30), st.floats(0.0, 1e30), st.sampled_from(["full-mse", "object-mse", "weber-rmse"]),
           st.booleans())
    def prop(a, b, name, tiny_mask):
        _seen()
        metric = images.get_metric(name)
        pred = np.full((4, 8, 3), a)
        gt = np.full((4, 8, 3), b)
        gt[0, 0] = 0.0
        mask = np.zeros((4, 8), bool)
        mask[0, 0] = True
        if not tiny_mask:
            mask[:] = True
        use_mask = mask if metric.mask != "none" else None
        v = images.compute(name, pred, gt, use_mask)
        assert math.isfinite(v) and v >= 0

    run_property(prop, record_property, "MSE metrics on values up to 1e30")
