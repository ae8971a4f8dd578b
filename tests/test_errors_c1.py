"""Group C1 of docs/errors.md's raise sites not raised elsewhere (issue 17): the Blender child
runner, the cuboid-map kernel's argument checks, the envmap / consistency / validate demo stages,
`cuboidmaps envmap --path`, `cuboidmaps metric`, `cuboidmaps evaluate`, `cuboidmaps leaderboard`,
the render harness's and the sphere protocols' failed batches, and the temporal metrics.

Each case goes through the most user-facing path that reaches the site: the CLI where a command
does (exit code, one line naming file and field, no traceback, nothing written), else the public
function (`pytest.raises(CuboidmapsError, match=field)`). No Blender render: the child-process
cases run targets that fail before any bpy import."""
import json

import numpy as np
import pandas as pd
import pytest

from cuboidmaps import cuboid_blend, hdrio
from cuboidmaps.cli import main
from cuboidmaps.cuboidmap import CuboidMap, Light, render_envmap_reference, viewer_face_map
from cuboidmaps.errors import CuboidmapsError


# ---------------------------------------------------------------- helpers
def _cli_fails(capsys, argv, code, *needles):
    """Run the CLI; assert the exit code, one error line per problem holding every needle, no
    traceback. Returns stderr."""
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == code, err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith(f"cuboidmaps {argv[0]}: error: ")]
    assert lines, err
    for n in needles:
        assert n in lines[0], (n, err)
    return err


def _cuboid():
    return CuboidMap.constant((2.0, 1.5, 1.3), (4.0, 3.0, 2.6), (300.0, 250.0, 200.0), yaw=0.2).with_lights(
        [Light("ceiling", (0.2, 0.1), (0.8, 0.7), (20000.0, 19000.0, 17000.0))])


@pytest.fixture
def cuboid_file(tmp_path):
    m = _cuboid()
    p = tmp_path / "cuboid.json"
    m.save(p)
    return m, p


def _listing(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) if folder.exists() else []


# ---------------------------------------------------------------- cuboidmaps.blender.run_job
def test_run_job_timeout_names_the_target():
    from cuboidmaps.blender import BlenderJobError, run_job

    with pytest.raises(BlenderJobError, match="timed out after 0.001 s") as e:
        run_job("os:getcwd", {}, timeout=0.001)
    assert e.value.field == "os:getcwd"


def test_run_job_failed_job_reports_its_message(tmp_path):
    from cuboidmaps.blender import BlenderJobError, run_job

    missing = tmp_path / "not-here"
    with pytest.raises(BlenderJobError, match="not-here") as e:
        run_job("os:listdir", {"path": str(missing)})  # OSError in the child: exits FAILED with its message
    assert e.value.field == "os:listdir"


# ---------------------------------------------------------------- cuboid blend / render arguments
@pytest.mark.parametrize("call, field", [
    (lambda: cuboid_blend.blend_envmaps(
        [np.zeros((2, 4, 3), dtype=complex)], [1.0]), r"maps\[0\]"),
    (lambda: cuboid_blend.blend_at(
        (0, 0, 0), [[0, 0, 0], [1, 2]], [np.zeros((2, 4, 3))] * 2), "positions"),   # ragged
    (lambda: cuboid_blend.blend_at(
        (0, 0, 0), [[0, 0, np.nan]], [np.zeros((2, 4, 3))]), "positions"),         # not finite
], ids=["blend-complex-dtype", "blend-at-ragged-positions", "blend-at-nan-position"])
def test_blend_arguments(call, field):
    with pytest.raises(CuboidmapsError, match=field) as e:
        call()
    assert e.value.field == field.replace("\\", "")


def test_blend_that_overflows_float32_is_refused():
    big = np.full((2, 4, 3), 1e300)  # finite in float64, inf once the blend stores float32
    with np.errstate(over="ignore"), pytest.raises(CuboidmapsError, match="non-finite") as e:
        cuboid_blend.blend_envmaps([big], [0.0])
    assert e.value.field == "blend"


@pytest.mark.parametrize("kwargs, field", [
    ({"supersample": 0}, "supersample"),
    ({"region": (0, 5, 0, 4)}, "region"),  # rows past the map's 4
], ids=["supersample-0", "region-outside"])
def test_render_envmap_reference_arguments(kwargs, field):
    with pytest.raises(CuboidmapsError, match=field) as e:
        render_envmap_reference(_cuboid(), (2.0, 1.5, 1.3), 4, 8, **kwargs)
    assert e.value.field == field


# ---------------------------------------------------------------- CuboidMap faces and labels
LABELS = {"width": 4.0, "depth": 3.0, "height": 2.6}


@pytest.mark.parametrize("call, field", [
    (lambda: _cuboid().face_of("upstairs", view_dir=(1.0, 0.0)), "face"),
    (lambda: _cuboid().face_of("front"), "view_dir"),            # a cuboid made without a view_dir
    (lambda: _cuboid().face_extent("roof"), "face"),
    (lambda: viewer_face_map(0.0, (0.0, 0.0, 1.0)), "view_dir"),  # no horizontal part
    (lambda: CuboidMap.from_labels([4.0, 3.0, 2.6], view_dir=(0.0, 1.0), centre=(0, 0, 0)), ""),
    (lambda: CuboidMap.from_labels(LABELS, view_dir=(0.0, 1.0)), "anchor"),
    (lambda: CuboidMap.from_labels(LABELS, view_dir=(0.0, 1.0), centre=(0, 0, 0), anchor=(0, 0, 0)), "anchor"),
], ids=["unknown-face", "viewer-face-without-view-dir", "face-extent-unknown", "vertical-view-dir",
        "labels-not-an-object", "neither-anchor-nor-centre", "both-anchor-and-centre"])
def test_cuboidmap_arguments(call, field):
    with pytest.raises(CuboidmapsError, match=field or "expected an object, got list") as e:
        call()
    assert e.value.field == field


# ---------------------------------------------------------------- insertion jobs
def test_check_jobs_wants_a_list():
    from cuboidmaps.insertion import check_jobs

    with pytest.raises(CuboidmapsError, match="jobs") as e:
        check_jobs({"id": "a"})
    assert e.value.field == "jobs" and "dict" in e.value.message


# ---------------------------------------------------------------- demo stages on a bad context
def test_validate_demo_stage_fails_on_a_bad_dataset(tmp_path):
    from cuboidmaps.demo import DemoContext
    from cuboidmaps.validate import demo_stage

    ctx = DemoContext(out=tmp_path)
    ctx.dataset.mkdir()  # no dataset.json, no homes
    with pytest.raises(CuboidmapsError) as e:
        demo_stage(ctx)
    assert e.value.problems and all(str(ctx.dataset) in p.path for p in e.value.problems)


def test_envmap_demo_stage_without_homes(tmp_path):
    from cuboidmaps.demo import DemoContext
    from cuboidmaps.metrics.envmap_stage import demo_stage

    ctx = DemoContext(out=tmp_path)
    ctx.dataset.mkdir()
    with pytest.raises(CuboidmapsError, match="synth stage") as e:
        demo_stage(ctx)
    assert e.value.field == "homes"
    assert not (tmp_path / "envmap").exists()


@pytest.mark.parametrize("results, report, field", [
    ({}, None, "envmap"),                              # the envmap stage never ran
    ({"envmap": {"files": []}}, {"version": 0}, "sequence_paths"),  # an older report
], ids=["no-envmap-stage", "old-report"])
def test_consistency_demo_stage_needs_the_envmap_path(tmp_path, results, report, field):
    from cuboidmaps.demo import DemoContext
    from cuboidmaps.metrics.consistency_stage import demo_stage

    if report is not None:
        (tmp_path / "envmap" / "path").mkdir(parents=True)
        (tmp_path / "envmap" / "path" / "consistency.json").write_text(json.dumps(report))
    ctx = DemoContext(out=tmp_path, results=results)
    with pytest.raises(CuboidmapsError, match="envmap stage") as e:
        demo_stage(ctx)
    assert e.value.field == field and e.value.path.endswith("consistency.json")
    assert not (tmp_path / "consistency").exists()


# ---------------------------------------------------------------- cuboidmaps envmap --path
def _truth(tmp_path, shapes):
    (tmp_path / "gt").mkdir()
    names = []
    for k, (h, w) in enumerate(shapes):
        hdrio.write_rgb(tmp_path / "gt" / f"{k}.exr", np.ones((h, w, 3), dtype=np.float32))
        names.append(f"gt/{k}.exr")
    return names


@pytest.mark.parametrize("case, extra, needles", [
    ("not-json", [], ["path.json", "JSON"]),
    ("a-list", [], ["path.json", "expected an object"]),
    ("truth-sizes-differ", [], ["truth", "differ in size"]),
    ("truth-vs-width", ["--width", "16"], ["truth", "--width 16 differs"]),
    ("truth-not-equirect", [], ["truth", "must be W x W/2"]),
])
def test_envmap_path_errors(cuboid_file, tmp_path, capsys, case, extra, needles):
    m, cub = cuboid_file
    pts = [m.to_world([-1.0 + 0.5 * k, 0.3, 0.1]).tolist() for k in range(2)]
    spec_path = tmp_path / "path.json"
    if case == "not-json":
        spec_path.write_text('{"points": [')
    elif case == "a-list":
        spec_path.write_text(json.dumps(pts))
    else:
        shapes = {"truth-sizes-differ": [(4, 8), (8, 16)], "truth-vs-width": [(4, 8), (4, 8)],
                  "truth-not-equirect": [(4, 4), (4, 4)]}[case]
        spec_path.write_text(json.dumps({"points": pts, "truth": _truth(tmp_path, shapes)}))
    out = tmp_path / "seq"
    _cli_fails(capsys, ["envmap", str(cub), "--path", str(spec_path), *extra, "--out", str(out)], 1, *needles)
    assert _listing(out) == []


# ---------------------------------------------------------------- cuboidmaps metric
def _png(path, h, w, value=128):
    import cv2

    assert cv2.imwrite(str(path), np.full((h, w, 3), value, dtype=np.uint8))
    return path


@pytest.mark.parametrize("case, code, needles", [
    ("not-equirect", 1, ["prediction", "(H, 2H, 3)"]),
    ("exr-without-rgb", 1, ["pred.exr", "channels"]),
    ("undecodable-png", 1, ["pred.png", "cannot be decoded as PNG"]),
    ("nan-exr", 1, ["pred.exr", "non-finite"]),
    ("mask-size", 1, ["mask.png", "mask is 2x2, the images are 4x8"]),
])
def test_metric_cli_errors(tmp_path, capsys, case, code, needles):
    gt = _png(tmp_path / "gt.png", 4, 8)
    argv = ["metric", "weber-rmse"]
    if case == "not-equirect":
        argv = ["metric", "envmap-log-rmse", str(_png(tmp_path / "pred.png", 4, 4)), str(_png(tmp_path / "g4.png", 4, 4))]
    elif case == "exr-without-rgb":
        hdrio.write_exr(tmp_path / "pred.exr", {"Y": np.ones((4, 8), dtype=np.float32)})
        argv += [str(tmp_path / "pred.exr"), str(gt)]
    elif case == "undecodable-png":
        (tmp_path / "pred.png").write_bytes(b"not a png at all")
        argv += [str(tmp_path / "pred.png"), str(gt)]
    elif case == "nan-exr":
        a = np.ones((4, 8, 3), dtype=np.float32)
        a[1, 2, 0] = np.nan
        hdrio.write_exr(tmp_path / "pred.exr", {"RGB": a})
        argv += [str(tmp_path / "pred.exr"), str(gt)]
    else:
        argv = ["metric", "object-mse", str(_png(tmp_path / "pred.png", 4, 8)), str(gt),
                "--mask", str(_png(tmp_path / "mask.png", 2, 2, 255))]
    _cli_fails(capsys, argv, code, *needles)


def test_compute_mask_of_another_size():
    from cuboidmaps.metrics import images

    pred = np.ones((4, 8, 3))
    with pytest.raises(CuboidmapsError, match="mask") as e:
        images.compute("object-mse", pred, pred, mask=np.ones((2, 2), dtype=bool))
    assert "(2, 2)" in e.value.message and "(4, 8)" in e.value.message


# ---------------------------------------------------------------- cuboidmaps evaluate
def test_evaluate_no_query_in_the_test_split(tiny_pairs, tmp_path, capsys):
    dataset, pairs_dir = tiny_pairs
    pairs = pd.read_parquet(pairs_dir / "pairs.parquet")
    pairs["split"] = "train"  # nothing left to evaluate on
    mine = tmp_path / "pairs"
    mine.mkdir()
    pairs.to_parquet(mine / "pairs.parquet")
    out = tmp_path / "results"
    _cli_fails(capsys, ["evaluate", str(dataset), "--pairs", str(mine), "--out", str(out)], 1,
               str(mine), "queries", "no query")
    assert not out.exists()


@pytest.mark.parametrize("case, code, needles", [
    ("bad-config", 1, ["config.json"]),
    ("two-runs", 2, ["--runs", "two runs of cuboid"]),
])
def test_evaluate_runs_errors(tiny_pairs, tmp_path, capsys, case, code, needles):
    dataset, pairs_dir = tiny_pairs
    runs = [tmp_path / "r1", tmp_path / "r2"]
    for r in runs:
        r.mkdir()
        (r / "config.json").write_text('{"method": ' if case == "bad-config" else json.dumps({"method": "cuboid"}))
    out = tmp_path / "results"
    _cli_fails(capsys, ["evaluate", str(dataset), "--pairs", str(pairs_dir), "--runs", *map(str, runs),
                        "--out", str(out)], code, *needles)
    assert not out.exists()


def test_read_render_without_its_mask(tmp_path):
    # reached only after the harness rendered (Blender); the helper is fed a render result directly
    from cuboidmaps.metrics.evaluate import _read_render

    hdrio.write_rgb(tmp_path / "composite.exr", np.ones((4, 8, 3), dtype=np.float32))
    with pytest.raises(CuboidmapsError, match="mask") as e:
        _read_render({"composite": str(tmp_path / "composite.exr"), "mask": str(tmp_path / "mask.png")})
    assert e.value.path.endswith("mask.png")


# ---------------------------------------------------------------- cuboidmaps leaderboard
def test_leaderboard_bad_results_json(tmp_path, capsys):
    from cuboidmaps.metrics.leaderboard import tables

    res = tmp_path / "results"
    res.mkdir()
    pd.DataFrame({c: pd.Series([], dtype=object) for c in tables.RECORD_COLUMNS}).to_parquet(res / "records.parquet")
    (res / "results.json").write_text("{not json")
    _cli_fails(capsys, ["leaderboard", str(res)], 1, "results.json")
    assert not (res / "leaderboard").exists()


# ---------------------------------------------------------------- failed render batches
def test_run_batched_reports_the_failed_jobs(tmp_path):
    from cuboidmaps.metrics.render.harness import run_batched

    jobs = [{"id": "q0"}, {"id": "q1"}]
    # a target that refuses the harness's keyword arguments: the child fails before any bpy
    with pytest.raises(CuboidmapsError, match="jobs q0, q1 failed") as e:
        run_batched(jobs, ["d0", "d1"], tmp_path, "os:getcwd", [[0, 1]], executor="serial", workers=1,
                    progress=False, desc="test")
    assert e.value.field == "render" and e.value.path == str(tmp_path)


def test_sphere_protocol_reports_a_failed_batch(tmp_path, monkeypatch):
    from cuboidmaps.metrics import spheres

    hdrio.write_rgb(tmp_path / "map.exr", np.ones((4, 8, 3), dtype=np.float32))
    monkeypatch.setattr(spheres, "JOB_TARGET", "os:getcwd")  # fails in the child before any bpy
    protocol = sorted(spheres.SPHERES)[0]
    with pytest.raises(CuboidmapsError, match="render batch") as e:
        spheres.render_protocol(protocol, [tmp_path / "map.exr"], tmp_path / "spheres", executor="serial",
                                workers=1, progress=False)
    assert e.value.field == protocol


def test_read_passes_needs_combined_and_shadow_catcher(tmp_path):
    from cuboidmaps.metrics.render.insertion_job import read_passes

    hdrio.write_rgb(tmp_path / "plain.exr", np.ones((4, 8, 3), dtype=np.float32))
    with pytest.raises(hdrio.ExrError, match="Shadow Catcher") as e:
        read_passes(tmp_path / "plain.exr")
    assert e.value.field == "parts"


# ---------------------------------------------------------------- temporal metrics
def _maps(n, h=2, w=4, value=1.0):
    return [np.full((h, w, 3), value + k, dtype=np.float32) for k in range(n)]


@pytest.mark.parametrize("call, field", [
    (lambda t: t.temporal_consistency([np.zeros((2, 4))] * 2), r"frames\[0\]"),
    (lambda t: t.temporal_consistency(_maps(3), positions=[[0, 0, 0], [1, 0, 0]]), "positions"),
    (lambda t: t.frame_errors(_maps(3), _maps(2)), "truth"),
    (lambda t: t.frame_errors(_maps(2), _maps(2, h=4, w=8)), r"truth\[0\]"),
    (lambda t: t.temporal_difference_error(_maps(1), _maps(1)), "frames"),
    (lambda t: t.compare({"a": _maps(2)}, truth="b"), "truth"),
], ids=["not-a-map", "positions-count", "truth-count", "truth-shape", "one-frame", "unknown-truth"])
def test_temporal_arguments(call, field):
    from cuboidmaps.metrics import temporal

    with pytest.raises(CuboidmapsError, match=field) as e:
        call(temporal)
    assert e.value.field == field.replace("\\", "")
