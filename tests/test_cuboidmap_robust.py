"""Robustness of the cuboid-map kernel at its public entries (issue 15, items 2 and 3): values
beyond float32 refused by field name (no command writes a non-finite map), the margin on tiny
boxes, blend_at's positions shape, non-finite maps refused by blending."""
import json

import numpy as np
import pytest

from cuboidmaps import conventions as cv
from cuboidmaps.cli import main
from cuboidmaps.cuboidmap import CuboidMap, Light, blend_at, blend_envmaps, render_envmap
from cuboidmaps.errors import CuboidmapsError


def _box(**kw):
    return CuboidMap.constant((0, 0, 1.0), (3.0, 3.0, 2.0), 100.0, **kw)


def test_strength_beyond_float32_is_refused_naming_the_field():
    with pytest.raises(CuboidmapsError) as e:
        _box().with_lights([Light("ceiling", (0.0, 0.0), (1.0, 1.0), (1e39, 1.0, 1.0))])
    assert "lights[0].strength[0]" in str(e.value) and "float32" in str(e.value)
    js = _box().to_json()
    js["lights"] = [{"face": "ceiling", "center": [0, 0], "extent": [1, 1], "strength": 1e39}]
    with pytest.raises(CuboidmapsError) as e:
        CuboidMap.from_json(js, "c.json")
    assert "lights[0].strength" in str(e.value)
    js = _box().to_json()
    js["ambient"]["floor"] = [1e39, 0, 0]
    with pytest.raises(CuboidmapsError, match=r"ambient\.floor"):
        CuboidMap.from_json(js)


def test_envmap_command_refuses_1e39_and_writes_nothing(tmp_path, capsys):
    js = _box().to_json()
    js["lights"] = [{"face": "ceiling", "center": [0, 0], "extent": [1, 1], "strength": [1e39, 1, 1]}]
    p = tmp_path / "c.json"
    p.write_text(json.dumps(js))
    out = tmp_path / "m.exr"
    assert main(["envmap", str(p), "--point", "0", "0", "1", "--width", "32", "--out", str(out)]) == 1
    assert "lights[0].strength" in capsys.readouterr().err
    assert not out.exists()


def test_largest_float32_strength_renders_finite():
    m = _box().with_lights([Light("ceiling", (0.0, 0.0), (1.0, 1.0), (3e38, 3e38, 3e38))])
    e = render_envmap(m, (0, 0, 1.0), 16, 32)
    assert np.isfinite(e).all() and e.max() > 1e38


@pytest.mark.parametrize("side", [2e-6, 1e-6, 2e-7])
def test_margin_keeps_the_point_inside_tiny_boxes(side):
    m = CuboidMap(centre=(0, 0, 0), yaw=0.3, size=(side, side, side),
                  ambient={f: (0.0,) * 3 for f in cv.FACE_NAMES},
                  lights=(Light("ceiling", (0.0, 0.0), (side, side), (5.0, 5.0, 5.0)),))
    q = m.to_local(m.clamp_point((0, 0, 1.0)))  # far above: clamped towards the ceiling
    assert np.all(np.abs(q) < m.half)  # strictly inside
    e = render_envmap(m, (0, 0, 1.0), 32, 64)
    assert e[0, :, 0].min() == pytest.approx(5.0)  # the light fills the zenith: it has not vanished


def test_blend_at_reads_positions_as_n_by_3():
    a, b, c = (np.full((4, 8, 3), v, np.float32) for v in (1.0, 2.0, 4.0))
    with pytest.raises(CuboidmapsError, match=r"positions.*\(3, 2\)"):
        blend_at((0, 0, 0), np.zeros((3, 2)), [a, b, c])
    with pytest.raises(CuboidmapsError, match="positions"):
        blend_at((0, 0, 0), np.zeros((2, 3)), [a, b, c])
    got = blend_at((0, 0, 0), [[1, 0, 0], [0, 2, 0], [0, 0, 4]], [a, b, c])
    w = np.array([1, 0.5, 0.25]) / 1.75
    assert np.allclose(got, w @ np.array([1.0, 2.0, 4.0]))


def test_blending_refuses_non_finite_maps():
    good = np.ones((4, 8, 3), np.float32)
    bad = good.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(CuboidmapsError, match=r"maps\[1\].*non-finite"):
        blend_envmaps([good, bad], [1.0, 2.0])
    bad[1, 2, 0] = np.inf
    with pytest.raises(CuboidmapsError, match=r"maps\[1\]"):
        blend_at((0, 0, 0), [[1, 0, 0], [2, 0, 0]], [good, bad])


def test_panorama_as_map_checks_shape_and_finiteness():
    from cuboidmaps.envmap import panorama_as_map

    assert panorama_as_map(np.ones((8, 16, 3)), np.eye(4), 4, 8).shape == (4, 8, 3)
    with pytest.raises(CuboidmapsError, match="panorama"):
        panorama_as_map(np.ones((8, 16)), np.eye(4), 4, 8)
    with pytest.raises(CuboidmapsError, match="non-finite"):
        panorama_as_map(np.full((8, 16, 3), np.nan), np.eye(4), 4, 8)
    with pytest.raises(CuboidmapsError, match="pano_to_world"):
        panorama_as_map(np.ones((8, 16, 3)), np.eye(3), 4, 8)
