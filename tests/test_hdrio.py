"""OpenEXR I/O: round trips, half, Blender's multi-part layout, damage found by decoding."""
import numpy as np
import OpenEXR
import pytest

from cuboidmaps import hdrio
from cuboidmaps.errors import CuboidmapsError


def _rgb(h=16, w=32, scale=1000.0, seed=0):
    return (np.random.default_rng(seed).random((h, w, 3)) * scale).astype(np.float32)


def test_rgb_round_trip_float32_bit_exact(tmp_path):
    a = _rgb(scale=45684.0)
    hdrio.write_rgb(tmp_path / "a.exr", a)
    b = hdrio.read_rgb(tmp_path / "a.exr")
    assert b.dtype == np.float32 and b.shape == a.shape and np.array_equal(a, b)


def test_rgb_round_trip_half(tmp_path):
    a = _rgb(scale=60000.0)
    hdrio.write_rgb(tmp_path / "h.exr", a, half=True)
    parts = hdrio.read_exr(tmp_path / "h.exr")
    assert next(iter(parts[""].values())).dtype == np.float16
    b = hdrio.read_rgb(tmp_path / "h.exr")
    assert b.dtype == np.float32 and np.allclose(a, b, rtol=1e-3)


def test_half_refused_above_65504(tmp_path):
    a = _rgb()
    a[3, 4, 1] = 70000.0
    with pytest.raises(CuboidmapsError, match=r"70000.*exceeds the half-float maximum 65504") as e:
        hdrio.write_rgb(tmp_path / "h.exr", a, half=True)
    assert e.value.field == "RGB"
    assert not list(tmp_path.iterdir()), "a refused write leaves nothing behind"


def test_depth_round_trip_and_background(tmp_path):
    d = np.full((8, 16), 2.5, np.float32)
    d[0, 0] = np.inf
    d[1, 1] = 1e10  # Blender's background value
    hdrio.write_depth(tmp_path / "d.exr", d)
    r = hdrio.read_depth(tmp_path / "d.exr")
    assert np.isinf(r[0, 0]) and np.isinf(r[1, 1]) and r[2, 2] == 2.5


def test_blender_style_multipart(tmp_path):
    """Parts named as Blender 5 writes them: ViewLayer.Combined (RGBA), ViewLayer.Depth (.Z)."""
    rgba = np.concatenate([_rgb(), np.ones((16, 32, 1), np.float32)], axis=2)
    z = np.full((16, 32), 3.0, np.float32)
    hdrio.write_exr(tmp_path / "m.exr", {}, parts={
        "ViewLayer.Combined": {"ViewLayer.Combined": rgba},
        "ViewLayer.Depth": {"ViewLayer.Depth.Z": z},
    })
    f = OpenEXR.File(str(tmp_path / "m.exr"))
    assert [p.name() for p in f.parts] == ["ViewLayer.Combined", "ViewLayer.Depth"]
    assert np.array_equal(hdrio.read_rgb(tmp_path / "m.exr"), rgba[..., :3])
    assert np.array_equal(hdrio.read_depth(tmp_path / "m.exr"), z)


def test_nonfinite_reported_with_count_and_first_pixel(tmp_path):
    a = _rgb()
    a[5, 7, 0] = np.nan
    a[9, 2, 2] = np.inf
    hdrio.write_rgb(tmp_path / "n.exr", a)
    with pytest.raises(CuboidmapsError, match=r"2 non-finite values \(1 NaN, 1 inf\), first at pixel \(row 5, col 7\)"):
        hdrio.read_rgb(tmp_path / "n.exr")
    assert np.isnan(hdrio.read_rgb(tmp_path / "n.exr", allow_nonfinite=True)[5, 7, 0])


def test_truncated_file_found_by_decoding(tmp_path):
    """The header of a truncated EXR reads fine; only a full decode finds the damage."""
    p = tmp_path / "t.exr"
    hdrio.write_rgb(p, _rgb(256, 512, seed=1))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    assert OpenEXR.isOpenExrFile(str(p))
    with pytest.raises(CuboidmapsError) as e:
        hdrio.read_rgb(p)
    assert str(p) in str(e.value)


def test_a_cut_multi_part_file_is_refused_not_half_read(tmp_path):
    """Blender writes colour and depth as two parts; cut off in the second part, the binding
    returns the first part alone (printing only a warning): read_exr must refuse the file."""
    rgb = _rgb(64, 64, seed=3)
    z = np.random.default_rng(4).uniform(0.5, 9.0, (64, 64)).astype(np.float32)
    def header():  # one dict per part: the binding writes the part's name into it
        return {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}

    p = tmp_path / "two.exr"
    with OpenEXR.File([OpenEXR.Part(header(), {"RGB": rgb}, name="V.Combined"),
                       OpenEXR.Part(header(), {"Z": z}, name="V.Depth")]) as f:
        f.write(str(p))
    assert set(hdrio.read_exr(p)) == {"V.Combined", "V.Depth"}
    data = p.read_bytes()
    p.write_bytes(data[: int(len(data) * 0.8)])
    with pytest.raises(CuboidmapsError, match="only 1 of its 2 parts could be decoded") as e:
        hdrio.read_exr(p)
    assert str(p) in str(e.value)


def test_corrupt_middle_found(tmp_path):
    p = tmp_path / "c.exr"
    hdrio.write_rgb(p, _rgb(256, 512, seed=2))
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 4096] = bytes(4096)
    p.write_bytes(bytes(data))
    with pytest.raises(CuboidmapsError):
        hdrio.read_rgb(p)


@pytest.mark.parametrize("content,msg", [(b"", "bad magic"), (b"P6 not an exr" * 10, "bad magic")])
def test_not_an_exr(tmp_path, content, msg):
    p = tmp_path / "x.exr"
    p.write_bytes(content)
    with pytest.raises(CuboidmapsError, match=msg):
        hdrio.read_rgb(p)


def test_missing_file_and_wrong_channels(tmp_path):
    with pytest.raises(CuboidmapsError, match="file not found"):
        hdrio.read_rgb(tmp_path / "nope.exr")
    hdrio.write_depth(tmp_path / "d.exr", np.ones((4, 8), np.float32))
    with pytest.raises(CuboidmapsError, match="expected an RGB") as e:
        hdrio.read_rgb(tmp_path / "d.exr")
    assert e.value.field == "channels"


def test_atomic_write_leaves_old_file_on_failure(tmp_path, monkeypatch):
    p = tmp_path / "a.exr"
    a = _rgb()
    hdrio.write_rgb(p, a)

    class Boom(Exception):
        pass

    def fail(*args, **kwargs):
        raise Boom()

    monkeypatch.setattr(OpenEXR, "File", fail)
    with pytest.raises(Boom):
        hdrio.write_rgb(p, a * 2)
    monkeypatch.undo()
    assert np.array_equal(hdrio.read_rgb(p), a)
    assert [q.name for q in tmp_path.iterdir()] == ["a.exr"]


def test_shape_checks_on_write(tmp_path):
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        hdrio.write_rgb(tmp_path / "a.exr", np.zeros((4, 4)))
    with pytest.raises(ValueError, match="differs"):
        hdrio.write_exr(tmp_path / "a.exr", {"R": np.zeros((4, 4)), "G": np.zeros((4, 5))})


def test_written_files_get_the_users_default_mode(tmp_path):
    import os
    import stat
    old = os.umask(0o022)
    try:
        p = hdrio.write_rgb(tmp_path / "a.exr", np.ones((2, 3, 3), np.float32))
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o644
