"""`cuboidmaps envmap` (a point, a path with truth and blend), its error messages, `bench envmap`,
and the envmap demo stage on the tiny dataset (with and without a truth.json)."""
import json

import numpy as np
import pytest

from cuboidmaps import conventions as cv
from cuboidmaps import hdrio, schema
from cuboidmaps.cli import main
from cuboidmaps.cuboidmap import CuboidMap, Light, render_envmap, render_envmap_reference
from cuboidmaps.demo import DemoContext
from cuboidmaps.metrics.envmap_stage import demo_stage, load_path
from cuboidmaps.errors import CuboidmapsError


@pytest.fixture
def cuboid_file(tmp_path):
    m = CuboidMap.constant((2.0, 1.5, 1.3), (4.0, 3.0, 2.6), (300.0, 250.0, 200.0), yaw=0.2).with_lights(
        [Light("ceiling", (0.2, 0.1), (0.8, 0.7), (20000.0, 19000.0, 17000.0)),
         Light("wall_xmax", (-0.3, 0.2), (1.2, 1.0), (9000.0, 9500.0, 10000.0))])
    p = tmp_path / "cuboid.json"
    m.save(p)
    return m, p


def test_envmap_at_a_point(cuboid_file, tmp_path, capsys):
    m, p = cuboid_file
    out = tmp_path / "map.exr"
    assert main(["envmap", str(p), "--point", "2.5", "1.0", "1.4", "--width", "64", "--yaw", "0.3", "--out", str(out)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["shape"] == [32, 64, 3] and not info["clamped"]
    got = hdrio.read_rgb(out)
    assert np.array_equal(got, render_envmap(m, (2.5, 1.0, 1.4), 32, 64, yaw=0.3))
    # a point outside is clamped and says so
    assert main(["envmap", str(p), "--point", "9", "1", "1.4", "--width", "32", "--out", str(out)]) == 0
    assert json.loads(capsys.readouterr().out)["clamped"] is True


def test_envmap_along_a_path(cuboid_file, tmp_path, capsys):
    m, p = cuboid_file
    pts = [m.to_world([-1.0 + 0.25 * k, 0.3, 0.1]).tolist() for k in range(5)]
    # ground truth: the supersampled reference (as a Cycles sequence would be); a blend source:
    # a "panorama" at the first point, rendered at another yaw and a higher resolution
    (tmp_path / "gt").mkdir()
    names = []
    for k, q in enumerate(pts):
        hdrio.write_rgb(tmp_path / "gt" / f"{k}.exr", render_envmap_reference(m, q, 16, 32, supersample=6))
        names.append(f"gt/{k}.exr")
    hdrio.write_rgb(tmp_path / "pano.exr", render_envmap(m, pts[0], 64, 128, yaw=1.0))
    spec = {"points": pts, "truth": names,
            "blend": {"panorama": "pano.exr", "position": pts[0], "yaw": 1.0}}
    (tmp_path / "path.json").write_text(json.dumps(spec))
    out = tmp_path / "seq"
    assert main(["envmap", str(p), "--path", str(tmp_path / "path.json"), "--out", str(out)]) == 0
    head = json.loads(capsys.readouterr().out)
    assert head["frames"] == 5 and set(head["sequences"]) == {"cuboid", "blended", "truth"}
    rep = json.loads((out / "consistency.json").read_text())
    cub = rep["consistency"]["sequences"]["cuboid"]
    assert rep["width"] == 32  # taken from the truth maps
    assert cub["vs_truth"]["map_error_mean"] < 0.05
    assert 0.5 < cub["map_change_ratio"] < 1.5
    assert (out / "consistency.png").read_bytes()[:4] == b"\x89PNG"
    assert len(list(out.glob("frame_*.exr"))) == 5 and len(list((out / "blended").glob("*.exr"))) == 5
    # the thesis blend: at the source panorama's position the blend is the panorama itself
    # (resampled from 128 x 64 at yaw 1 into the 32 x 16 frame at yaw 0: blurred edges only)
    from cuboidmaps.metrics import temporal

    blended0 = hdrio.read_rgb(out / "blended" / "frame_0000.exr")
    err = temporal.frame_errors([blended0], [render_envmap(m, pts[0], 16, 32)])
    assert err["map_error_mean"] < 0.15 and err["irradiance_error_mean"] < 0.02
    # and at the destination (the last point) it is the cuboid map there
    blended4 = hdrio.read_rgb(out / "blended" / "frame_0004.exr")
    assert np.array_equal(blended4, render_envmap(m, pts[4], 16, 32))


def test_path_json_line_form(tmp_path):
    (tmp_path / "p.json").write_text(json.dumps({"line": {"start": [0, 0, 1], "end": [1, 2, 1], "count": 3}}))
    spec = load_path(tmp_path / "p.json")
    assert np.allclose(spec["points"], [[0, 0, 1], [0.5, 1, 1], [1, 2, 1]])


def test_path_json_errors_name_fields(tmp_path):
    bad = {"points": [[0, 0, 1], [0, float("inf"), 1], [1, 2]], "yaw": "north", "width": 33,
           "truth": ["a.exr"], "blend": {"panorama": "p.exr", "position": [0, 0]}}
    (tmp_path / "p.json").write_text(json.dumps(bad).replace("Infinity", "1e999"))
    with pytest.raises(CuboidmapsError) as e:
        load_path(tmp_path / "p.json")
    got = {q.field for q in e.value.problems}
    assert {"points[1]", "points[2]", "yaw", "width", "truth", "blend.position"} <= got
    (tmp_path / "q.json").write_text(json.dumps({"points": [[0, 0, 0]]}))
    with pytest.raises(CuboidmapsError, match="at least 2"):
        load_path(tmp_path / "q.json")


def test_envmap_bad_input_messages(cuboid_file, tmp_path, capsys):
    m, p = cuboid_file
    v = m.to_json()
    v["size"]["width"] = 0
    v["lights"][0]["strength"] = [1.0, float("nan"), 1.0]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(v))
    assert main(["envmap", str(bad), "--point", "0", "0", "1", "--out", str(tmp_path / "x.exr")]) == 1
    err = capsys.readouterr().err
    assert "size.width: must be > 0" in err and "lights[0].strength[1]: must be finite" in err
    assert "Traceback" not in err and not (tmp_path / "x.exr").exists()
    assert main(["envmap", str(tmp_path / "missing.json"), "--point", "0", "0", "1", "--out", "x.exr"]) == 1
    assert "file not found" in capsys.readouterr().err
    assert main(["envmap", str(p), "--point", "0", "nan", "1", "--out", str(tmp_path / "x.exr")]) == 2
    assert "--point: must be finite" in capsys.readouterr().err
    assert main(["envmap", str(p), "--point", "0", "0", "1", "--width", "7", "--out", "x.exr"]) == 2
    assert main(["envmap", str(p), "--out", "x.exr"]) == 2  # neither --point nor --path


def test_bench_envmap_quick(capsys):
    assert main(["bench", "envmap", "--json", "--quick"]) == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("envmap_128x256_ms", "envmap_512x1024_ms"):
        assert out[k] > 0 and out[k + "_target"] > 0
    assert "ni_pp_ratio" not in out and "bench methods" in out["ni_pp_ratio_note"]


def test_demo_stage_without_truth(tiny_dataset, tmp_path):
    ctx = DemoContext(out=tmp_path / "demo")
    ctx.out.mkdir()
    (ctx.out / "dataset").symlink_to(tiny_dataset, target_is_directory=True)
    res = demo_stage(ctx)
    json.dumps(res)  # a JSON-able summary
    assert res["truth_json"] is False and res["lights"] == 0 and res["room"] == "r0"
    out = ctx.out / "envmap"
    assert (out / "envmap.exr").is_file() and (out / "path" / "consistency.png").is_file()
    m = CuboidMap.load(out / "cuboid.json")
    assert m.size == pytest.approx((4.0, 3.0, 2.6))
    assert {"cuboid", "blended"} <= set(res["path"])
    # an analytic dataset has no generator scene: no true maps, and the summary says so (the
    # supersampled cuboid is not offered as a truth: it measures anti-aliasing, not light)
    assert res["path"]["truth_source"] is None and "generator scene" in res["path"]["truth_note"]
    assert "reference" not in res["path"] and "td_map_error_mean" not in res["path"]["cuboid"]
    assert "envmap/path/consistency.png" in res["files"]


def test_demo_stage_takes_lights_from_truth(tiny_dataset, tmp_path):
    home = schema.home_dirs(tiny_dataset)[0]
    truth = {"spaces": [{"id": "r0", "box": {"min": [0, 0, 0], "max": [4, 3, 2.6]}}],
             "lights": [{"space": "r0", "face": "ceiling", "rgb": [20000, 19000, 18000],
                         "corners": [[1.5, 1.0, 2.59], [2.5, 1.0, 2.59], [2.5, 2.0, 2.59], [1.5, 2.0, 2.59]]},
                        {"space": "r1", "face": "ceiling", "rgb": [1, 1, 1], "corners": [[5, 1, 2.6]] * 4},
                        {"space": "r0", "face": "skylight", "rgb": [1, 1, 1], "corners": [[0, 0, 0]] * 4}],
             "windows": [{"space": "r0", "face": "wall_ymin", "sky_rgb": [3000, 3500, 4000],
                          "corners": [[1, 0, 0.9], [2.5, 0, 0.9], [2.5, 0, 2.0], [1, 0, 2.0]]}]}
    schema.write_json(home / "truth.json", truth)
    ctx = DemoContext(out=tmp_path / "demo")
    ctx.out.mkdir()
    (ctx.out / "dataset").symlink_to(tiny_dataset, target_is_directory=True)
    res = demo_stage(ctx)
    assert res["truth_json"] is True and res["lights"] == 2 and res["lights_skipped"] == 1
    m = CuboidMap.load(ctx.out / "envmap" / "cuboid.json")
    ceil = next(lt for lt in m.lights if lt.face == "ceiling")
    assert ceil.extent == pytest.approx((1.0, 1.0)) and ceil.center == pytest.approx((0.0, 0.0))
    win = next(lt for lt in m.lights if lt.face == "wall_ymin")
    assert win.strength == (3000.0, 3500.0, 4000.0)
    assert cv.FACE_NAMES  # faces are the world-aligned names the generator uses


def test_path_blend_uses_a_tilted_panoramas_whole_pose(cuboid_file, tmp_path, capsys):
    """A hand-held panorama tilted by 6 degrees: with its whole pose in "blend" the blend at the
    panorama is the cuboid's level map; with position and yaw only the horizon is off by 6 deg."""
    from cuboidmaps.envmap import panorama_as_map
    from cuboidmaps.metrics import temporal

    m, p = cuboid_file
    pts = [m.to_world([-1.0 + 0.25 * k, 0.3, 0.1]).tolist() for k in range(3)]
    c, s = np.cos(np.radians(6.0)), np.sin(np.radians(6.0))
    pose = np.eye(4)
    pose[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]  # camera -> world: pitched about x
    pose[:3, 3] = pts[0]
    inverse = np.eye(4)
    inverse[:3, :3] = pose[:3, :3].T
    # the camera's panorama: the level map seen through the tilted camera
    tilted = panorama_as_map(render_envmap(m, pts[0], 128, 256), inverse, 64, 128)
    hdrio.write_rgb(tmp_path / "pano.exr", tilted)
    errors = {}
    for name, extra in (("whole", {"pose": pose.tolist()}), ("yaw_only", {})):
        spec = {"points": pts, "blend": {"panorama": "pano.exr", "position": pts[0], "yaw": 0.0, **extra}}
        (tmp_path / f"{name}.json").write_text(json.dumps(spec))
        out = tmp_path / name
        assert main(["envmap", str(p), "--path", str(tmp_path / f"{name}.json"), "--width", "64",
                     "--out", str(out)]) == 0
        capsys.readouterr()
        blended0 = hdrio.read_rgb(out / "blended" / "frame_0000.exr")
        errors[name] = temporal.frame_errors([blended0], [render_envmap(m, pts[0], 32, 64)])["map_error_mean"]
    assert errors["whole"] < 0.6 * errors["yaw_only"], errors
    # a pose that is not rigid is named
    spec["blend"]["pose"] = [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    (tmp_path / "bad.json").write_text(json.dumps(spec))
    with pytest.raises(CuboidmapsError, match="blend.pose"):
        load_path(tmp_path / "bad.json")
