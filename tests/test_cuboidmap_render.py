"""render_envmap: known answers (constant maps, face and light solid angles, where a light lands),
agreement with the brute-force ray_box reference, anti-aliasing that makes moving points smooth,
clamping, bad input; and the temporal-consistency metric."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cuboidmaps import conventions as cv
from cuboidmaps.cuboidmap import CuboidMap, Light, render_envmap, render_envmap_reference
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.metrics import temporal

FACES = cv.FACE_NAMES


def one_hot(face, size=(2.0, 2.0, 2.0), centre=(0.0, 0.0, 0.0), yaw=0.0):
    return CuboidMap(centre=centre, yaw=yaw, size=size,
                     ambient={f: ((1.0 if f == face else 0.0),) * 3 for f in FACES})


def sphere_integral(img):
    """Solid-angle-weighted sum of channel 0: (H, W, 3) -> steradians x value."""
    return float((img[..., 0] * cv.solid_angles(*img.shape[:2])[:, None]).sum())


def rect_solid_angle(x0, x1, y0, y1, h):
    """Solid angle of the rectangle [x0, x1] x [y0, y1] in a plane at distance h, seen from the
    foot's normal (the foot at the origin)."""
    def f(x, y):
        return math.atan(x * y / (h * math.sqrt(x * x + y * y + h * h)))

    return f(x1, y1) - f(x0, y1) - f(x1, y0) + f(x0, y0)


def face_solid_angle(m: CuboidMap, face, p_local):
    from cuboidmaps.cuboidmap import FACE_AXES, FACE_NORMAL

    n, sgn = FACE_NORMAL[face]
    sa, ta = FACE_AXES[face]
    half = m.half
    h = abs(sgn * half[n] - p_local[n])
    return rect_solid_angle(-half[sa] - p_local[sa], half[sa] - p_local[sa],
                            -half[ta] - p_local[ta], half[ta] - p_local[ta], h)


def test_constant_ambient_gives_a_constant_map():
    m = CuboidMap.constant((1, 2, 1.5), (4, 3, 3), (5.0, 6.0, 7.0), yaw=0.4)
    for pt, yaw in (((1, 2, 1.5), 0.0), ((2.9, 0.6, 0.2), 2.0), ((30, -4, 9), -1.0)):
        e = render_envmap(m, pt, 32, 64, yaw=yaw)
        assert e.dtype == np.float32 and e.shape == (32, 64, 3)
        assert np.all(e == np.array([5.0, 6.0, 7.0], np.float32))


def test_cube_centre_sees_each_face_over_4pi_over_6():
    for face in FACES:
        e = render_envmap(one_hot(face, yaw=0.37), (0, 0, 0), 128, 256, yaw=1.1)
        assert sphere_integral(e) == pytest.approx(4 * math.pi / 6, rel=1e-4)


@pytest.mark.parametrize("p_local", [(0.7, -0.4, 0.2), (-1.9, 1.2, -1.1), (0.0, 0.0, 1.3)])
def test_face_solid_angles_off_centre(p_local):
    size = (4.5, 3.0, 2.7)
    total = np.zeros((64, 128, 3), np.float32)
    for face in FACES:
        m = one_hot(face, size=size, centre=(1, 2, 1.35), yaw=-0.6)
        e = render_envmap(m, m.to_world(p_local), 64, 128, yaw=0.25)
        total += e
        assert sphere_integral(e) == pytest.approx(face_solid_angle(m, face, np.array(p_local)), rel=2e-3, abs=2e-4)
    assert np.allclose(total, 1.0, atol=1e-5)  # the faces' coverages partition every pixel


def test_ceiling_light_at_zenith_with_its_angular_size():
    m = CuboidMap(centre=(0, 0, 1.5), yaw=0.0, size=(4, 4, 3), ambient={f: (0.0,) * 3 for f in FACES},
                  lights=(Light("ceiling", (0.0, 0.0), (1.0, 1.0), (1.0, 1.0, 1.0)),))
    H, W = 256, 512
    e = render_envmap(m, (0, 0, 1.0), H, W)[..., 0]
    assert np.all(e[0] == 1.0)  # the top row is the zenith: all light
    assert sphere_integral(np.repeat(e[..., None], 3, -1)) == pytest.approx(4 * rect_solid_angle(0, .5, 0, .5, 2.0), rel=1e-3)
    # angular radius: the edge midpoint at atan(0.5 / 2) from the zenith, the corner at atan(sqrt(0.5) / 2)
    col_edge = int(W * 0.5)  # azimuth 0: towards the +x edge midpoint
    lit = np.nonzero(e[:, col_edge] > 0.5)[0]
    assert (lit.max() + 1) == pytest.approx(math.atan(0.5 / 2) / math.pi * H, abs=1.0)
    col_corner = int(W * 0.375)  # azimuth +45 degrees: towards a corner
    lit = np.nonzero(e[:, col_corner] > 0.5)[0]
    assert (lit.max() + 1) == pytest.approx(math.atan(math.sqrt(0.5) / 2) / math.pi * H, abs=1.0)


def test_wall_light_lands_where_the_conventions_say():
    # a small light on wall_xmax at the point's height: world +x from the point
    m = CuboidMap(centre=(0, 0, 0), yaw=0.0, size=(4, 4, 4), ambient={f: (0.0,) * 3 for f in FACES},
                  lights=(Light("wall_xmax", (0.0, 0.0), (0.2, 0.2), (1.0, 2.0, 3.0)),))
    H, W = 64, 128
    for yaw, u in ((0.0, 0.5), (math.pi / 2, 0.75), (-math.pi / 2, 0.25)):
        e = render_envmap(m, (0, 0, 0), H, W, yaw=yaw)
        ys, xs = np.nonzero(e[..., 0] > 0)
        w = e[ys, xs, 0]
        assert np.average(xs + 0.5, weights=w) == pytest.approx(u * W, abs=0.05)
        assert np.average(ys + 0.5, weights=w) == pytest.approx(H / 2, abs=0.05)
        assert np.allclose(e[ys, xs] / e[ys, xs, :1], [1, 2, 3])


def test_cuboid_yaw_and_map_yaw_compose():
    m = CuboidMap.constant((0, 0, 0), (4, 3, 2.5), 0.0, yaw=0.3).with_lights(
        [Light("wall_ymax", (0.4, 0.2), (1.0, 0.6), (9.0, 9.0, 9.0)), Light("ceiling", (1, 0), (0.5, 0.5), (3.0, 3.0, 3.0))])
    H, W = 32, 64
    base = render_envmap(m, (0.2, 0.1, 0.3), H, W, yaw=0.0)
    shifted = render_envmap(m, (0.2, 0.1, 0.3), H, W, yaw=2 * math.pi * 5 / W)  # 5 columns
    # turning the map's centre counter-clockwise moves the scene to the right (increasing u)
    assert np.allclose(np.roll(shifted, -5, axis=1), base, atol=1e-3)


def lit_room():
    amb = {f: (100.0 * (i + 1), 40.0 + 30 * i, 300.0 - 20 * i) for i, f in enumerate(FACES)}
    return CuboidMap(centre=(1, 2, 1.35), yaw=0.3, size=(4.5, 3, 2.7), ambient=amb, lights=(
        Light("ceiling", (0.3, -0.2), (1.0, 0.8), (20000.0, 18000.0, 15000.0)),
        Light("wall_ymax", (0.5, 0.1), (1.5, 1.2), (15000.0, 14000.0, 13000.0)),
        Light("wall_xmin", (0.0, 0.3), (0.4, 0.3), (30000.0,) * 3),
        Light("floor", (-1.0, 0.5), (0.5, 0.5), (5000.0,) * 3),
        Light("ceiling", (-1.5, 1.0), (0.05, 0.04), (30000.0,) * 3)))


def test_matches_the_supersampled_reference():
    m = lit_room()
    pt = m.to_world([0.6, -0.4, 0.2])
    a = render_envmap(m, pt, 64, 128, yaw=0.5)
    r = render_envmap_reference(m, pt, 64, 128, yaw=0.5, supersample=16)
    err = np.abs(a - r).sum(-1) / np.abs(r).sum(-1)
    assert np.median(err) == 0.0                    # away from edges: exact
    assert err.mean() < 2e-3
    assert np.quantile(err, 0.99) < 0.05
    assert sphere_integral(a) == pytest.approx(sphere_integral(r), rel=1e-3)


def test_point_sampled_reference_is_the_exit_face():
    # one ray per pixel: every pixel is exactly one emitted value (no blending)
    m = lit_room()
    r = render_envmap_reference(m, m.to_world([0.1, 0.2, -0.3]), 16, 32)
    emitted = {tuple(v) for v in m.ambient.values()} | {lt.strength for lt in m.lights}
    assert {tuple(float(x) for x in px) for px in r.reshape(-1, 3)} <= {tuple(np.float32(v).tolist()) for v in emitted}


@settings(max_examples=25, derandomize=True)
@given(st.floats(1.0, 8.0), st.floats(1.0, 8.0), st.floats(2.0, 4.0), st.floats(-3.2, 3.2), st.floats(-3.2, 3.2),
       st.tuples(st.floats(-0.45, 0.45), st.floats(-0.45, 0.45), st.floats(-0.45, 0.45)),
       st.sampled_from(FACES), st.floats(0.05, 0.9), st.floats(0.05, 0.9))
def test_random_cuboids_match_reference(w, d, h, yaw, map_yaw, frac, face, fs, ft):
    m = CuboidMap.constant((0.5, -1.0, h / 2), (w, d, h), 1.0, yaw=yaw)
    Ls, Lt = m.face_extent(face)
    m = m.with_lights([Light(face, ((0.5 - fs) * Ls * 0.4, (ft - 0.5) * Lt * 0.4), (fs * Ls * 0.5, ft * Lt * 0.5),
                             (100.0, 50.0, 10.0))])
    pt = m.to_world(np.array(frac) * np.array([w, d, h]))
    a = render_envmap(m, pt, 32, 64, yaw=map_yaw)
    r = render_envmap_reference(m, pt, 32, 64, yaw=map_yaw, supersample=8)
    assert np.all(np.isfinite(a)) and a.min() >= 1.0 - 1e-4 and a.max() <= 100.0 + 1e-3
    # the footprint is linearised at each pixel centre: at 64 x 32, where one pixel can span a
    # good part of a nearby light, the light's energy is within a few % (a random room reached
    # 4.0 %: 48.28 against 46.42); it falls as 1 / W^2
    assert sphere_integral(a) == pytest.approx(sphere_integral(r), rel=0.05)


def test_moving_point_changes_the_map_smoothly():
    m = lit_room()
    path = [m.to_world([0.3 + 0.002 * k, -0.2 + 0.001 * k, 0.1]) for k in range(40)]
    ours = [render_envmap(m, p, 64, 128) for p in path]
    point = [render_envmap_reference(m, p, 64, 128) for p in path]
    ch_ours = temporal.temporal_consistency(ours)["map_change"]
    ch_point = temporal.temporal_consistency(point)["map_change"]
    # equal steps give nearly equal changes with anti-aliasing; point sampling jumps
    assert max(ch_ours) < 3 * np.median(ch_ours)
    assert max(ch_point) > 5 * max(ch_ours)
    # and the worst pixel moves by a small part of the light-to-ambient contrast per 2 mm
    step = max(float(np.abs(ours[k + 1] - ours[k]).max()) for k in range(39))
    assert step < 0.12 * 30000


def test_points_outside_are_clamped_into_the_box():
    m = lit_room()
    outside = m.to_world([9.0, 0.1, -7.0])
    inside = m.clamp_point(outside)
    assert np.array_equal(render_envmap(m, outside, 16, 32), render_envmap(m, inside, 16, 32))
    # a point on a face renders (from 1 cm inside) without NaN
    assert np.all(np.isfinite(render_envmap(m, m.to_world([2.25, 0.0, 0.0]), 32, 64)))
    on_corner = render_envmap(m, m.to_world([2.25, 1.5, 1.35]), 32, 64, margin=0.0)
    assert np.all(np.isfinite(on_corner))


def test_bad_render_input():
    m = lit_room()
    for bad in ([0, float("nan"), 1], [float("inf"), 0, 0]):
        with pytest.raises(CuboidmapsError, match="point"):
            render_envmap(m, bad, 16, 32)
    for h, w in ((0, 32), (16, -1), (16, 2.5)):
        with pytest.raises(CuboidmapsError):
            render_envmap(m, m.centre, h, w)
    with pytest.raises(CuboidmapsError, match="yaw"):
        render_envmap(m, m.centre, 16, 32, yaw=float("nan"))
    with pytest.raises(CuboidmapsError, match="margin"):
        render_envmap(m, m.centre, 16, 32, margin=-1.0)


# ---------------------------------------------------------------- temporal metric
def test_irradiance_known_answers():
    const = np.full((64, 128, 3), 2.0, np.float32)
    assert np.allclose(temporal.irradiance(const), 2.0 * math.pi, rtol=2e-3)
    m = CuboidMap(centre=(0, 0, 1.5), yaw=0.0, size=(4, 4, 3), ambient={f: (0.0,) * 3 for f in FACES},
                  lights=(Light("ceiling", (0.0, 0.0), (0.5, 0.5), (1.0, 1.0, 1.0)),))
    e = temporal.irradiance(render_envmap(m, (0, 0, 1.0), 128, 256))
    up, down = 2, 5  # +z, -z in IRRADIANCE_NORMALS
    assert e[up, 0] > 0 and e[down, 0] == 0.0
    # a small source straight above: E ~ its solid angle (cosine ~ 1)
    assert e[up, 0] == pytest.approx(4 * rect_solid_angle(0, .25, 0, .25, 2.0), rel=0.01)


def test_temporal_metric_static_is_zero_and_flicker_grows():
    base = render_envmap(lit_room(), lit_room().centre, 32, 64)
    static = temporal.temporal_consistency([base] * 5)
    assert static["map_change_mean"] == 0.0 and static["irradiance_change_mean"] == 0.0
    assert static["map_jitter_mean"] == 0.0
    prev = 0.0
    for amp in (0.01, 0.05, 0.2):
        seq = [base * (1 + amp * (-1) ** k) for k in range(6)]
        r = temporal.temporal_consistency(seq)
        assert r["map_change_mean"] > prev and r["irradiance_change_mean"] > 0
        assert r["map_jitter_mean"] > r["map_change_mean"]  # flicker: second differences dominate
        prev = r["map_change_mean"]
    black = np.zeros_like(base)
    assert temporal.temporal_consistency([black, black])["map_change_mean"] == 0.0


def test_temporal_compare_against_truth(tmp_path):
    m = lit_room()
    pts = [m.to_world([0.1 * k - 0.5, 0.0, 0.0]) for k in range(6)]
    ours = [render_envmap(m, p, 32, 64) for p in pts]
    ref = [render_envmap_reference(m, p, 32, 64, supersample=6) for p in pts]
    rep = temporal.compare({"ours": ours, "truth": ref}, positions=pts, truth="truth")
    r = rep["sequences"]["ours"]
    assert r["step_m"] == pytest.approx([0.1] * 5)
    assert r["vs_truth"]["map_error_mean"] < 0.02
    assert r["map_change_ratio"] == pytest.approx(1.0, abs=0.2)
    png = temporal.plot(rep, tmp_path / "c.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(CuboidmapsError):
        temporal.temporal_consistency([ours[0]])
    with pytest.raises(CuboidmapsError):
        temporal.temporal_consistency([ours[0], ours[1][:8]])
