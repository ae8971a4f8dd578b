"""Errors of docs/errors.md not raised elsewhere (group C2: synth, labeling, userstudy): each
raised through the most user-facing path that reaches it, with the field it names."""
import json
import math
import shutil

import numpy as np
import pandas as pd
import pytest

from cuboidmaps import hdrio, schema
from cuboidmaps.cli import main
from cuboidmaps.errors import CuboidmapsError, UsageError
from cuboidmaps.testing import make_tiny_dataset
from cuboidmaps.userstudy.testing import make_results


def _cli_fails(capsys, argv, code, *needles):
    """Run the CLI: exit `code`, each needle on stderr, no traceback, problems as `cuboidmaps CMD: error:` lines."""
    capsys.readouterr()
    assert main(argv) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, err
    problems = [line for line in err.splitlines() if ": error: " in line]  # beside any progress bar
    assert problems and all(line.startswith("cuboidmaps ") for line in problems), err
    return err


# ---------------------------------------------------------------- synth: options
def test_synth_config_refuses_an_unknown_preset():
    from cuboidmaps.datasets.synthetic import generate as gen

    with pytest.raises(UsageError, match="--preset: expected one of"):
        gen.resolve_config("enormous")


def test_generate_refuses_an_unknown_verify_mode_before_writing(tmp_path):
    from cuboidmaps.datasets.synthetic import generate as gen

    with pytest.raises(UsageError, match="--verify: expected one of"):
        gen.generate(tmp_path / "out", gen.resolve_config("tiny"), verify="md5", progress=False)
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- synth: Blender's multi-part EXR
def test_render_parts_refuses_a_file_without_the_passes(tmp_path):
    from cuboidmaps.datasets.synthetic import render_job

    p = hdrio.write_rgb(tmp_path / "r.exr", np.ones((4, 8, 3), np.float32))
    with pytest.raises(hdrio.ExrError, match="parts: expected Combined, Depth and Object Index"):
        render_job._parts(p)


def test_render_parts_refuses_a_non_finite_render(tmp_path):
    from cuboidmaps.datasets.synthetic import render_job

    rgb = np.ones((4, 8, 3), np.float32)
    rgb[1, 2, 0] = np.nan
    parts = {"ViewLayer.Combined": {"RGB": rgb}, "ViewLayer.Depth": {"Z": np.ones((4, 8), np.float32)},
             "ViewLayer.Object Index": {"X": np.zeros((4, 8), np.float32)}}
    p = hdrio.write_exr(tmp_path / "r.exr", {}, parts=parts)
    with pytest.raises(hdrio.ExrError, match="Combined: the render has non-finite values"):
        render_job._parts(p)


# ---------------------------------------------------------------- synth: truth renders
def _synth_like(tmp_path, version_delta=0):
    """A tiny analytic dataset whose dataset.json says the cuboidmaps synth generator made it."""
    from cuboidmaps.datasets.synthetic import generate as gen

    root = make_tiny_dataset(tmp_path / "ds")
    meta = gen.dataset_meta(gen.resolve_config("tiny")).to_json()
    meta["generator"]["version"] += version_delta
    schema.write_json(root / schema.DATASET_JSON, meta)
    return root


ITEM = {"id": "a", "home": "home0000", "point": [0.0, 0.0, 1.0]}


def test_truth_refuses_another_generator_version(tmp_path):
    from cuboidmaps.datasets.synthetic import truth_renders as tr

    root = _synth_like(tmp_path, version_delta=-1)
    with pytest.raises(CuboidmapsError, match="generator.version: made by generator version"):
        tr.true_envmaps(root, [ITEM], tmp_path / "o", progress=False)


@pytest.mark.parametrize("items, kw, field", [
    ([{"id": "a"}], {}, r"items\[0\]: expected a dict with id, home and point"),
    ([ITEM, dict(ITEM)], {}, r"items\[1\]\.id: 'a': repeated"),
    ([ITEM], {"width": 7}, "width: must be an even integer >= 8"),
    ([ITEM], {"samples": 0}, "samples: must be an integer >= 1"),
])
def test_true_envmaps_refuses_bad_items_and_options(tmp_path, items, kw, field):
    from cuboidmaps.datasets.synthetic import truth_renders as tr

    root = _synth_like(tmp_path)
    with pytest.raises(CuboidmapsError, match=field):
        tr.true_envmaps(root, items, tmp_path / "o", progress=False, **kw)
    assert not (tmp_path / "o").exists()


def test_true_insertions_needs_the_home_of_each_job(tmp_path):
    from cuboidmaps.datasets.synthetic import truth_renders as tr

    root = _synth_like(tmp_path)
    job = {"id": "q0", "envmap": None, "object": "diffuse-sphere", "point": [0.0, 0.0, 0.3], "radius": 0.3,
           "floor_z": 0.0, "camera": {"position": [0.0, -3.0, 1.0], "yaw": math.pi / 2, "pitch": -0.2, "fov": 0.6},
           "background": None, "width": 32, "height": 24, "samples": 4}
    with pytest.raises(CuboidmapsError, match=r"jobs\[0\]\.home: missing"):
        tr.true_insertions(root, [job], tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- labeling: bins, classes, lights
def test_bins_refuse_bad_candidates_k_and_shape():
    from cuboidmaps.labeling import bins

    x = [1.0, 2.0, 3.0]
    with pytest.raises(CuboidmapsError, match="values.candidates: expected a non-empty set"):
        bins.search_k_bruteforce(x, 1, candidates=[1.0, math.inf])
    with pytest.raises(CuboidmapsError, match="k: expected 1 <= k <= 2, got 3"):
        bins.search_k_bruteforce(x, 3, candidates=[1.0, 2.0])
    with pytest.raises(CuboidmapsError, match=r"cuboid_dimension: expected \(n, 3\) rows"):
        bins.search_parameter("cuboid_dimension", np.ones((4, 2)))


def test_cuboid_from_classes_needs_an_object():
    from cuboidmaps.labeling.classes_to_cuboid import cuboid_from_classes

    with pytest.raises(CuboidmapsError, match="classes: expected an object, got list"):
        cuboid_from_classes(["small"], view_dir=[1.0, 0.0, 0.0], centre=[0.0, 0.0, 1.5])


@pytest.mark.parametrize("kw, field", [
    ({"scalar": "median"}, "scalar: expected one of"),
    ({"image": np.ones((4, 8, 3), np.uint8)}, "rgb: expected floating-point HDR values"),
    ({"region": np.ones((4, 8), np.uint8)}, "region: expected a boolean mask, got dtype uint8"),
    ({"method": "slow"}, "method: expected one of"),
    ({"growth": "outward"}, "growth: expected one of"),
])
def test_detect_lights_refuses_bad_arguments(kw, field):
    from cuboidmaps.labeling import lights

    kw = {"image": np.ones((4, 8, 3), np.float32), **kw}
    with pytest.raises(CuboidmapsError, match=field):
        lights.detect_lights(kw.pop("image"), **kw)


# ---------------------------------------------------------------- labeling: splits
@pytest.mark.parametrize("ids, kw, field", [
    (["h0", "h1"], {"test_fraction": 1.0}, r"test_fraction: must be in \[0, 1\)"),
    (["h0", "h0"], {}, "homes: home ids must be unique"),
])
def test_make_split_refuses(ids, kw, field):
    from cuboidmaps.labeling import splits

    with pytest.raises(CuboidmapsError, match=field):
        splits.make_split(ids, **kw)


def test_a_broken_split_json_is_refused(tmp_path):
    from cuboidmaps.labeling import splits

    (tmp_path / splits.SPLIT_JSON).write_text("{not json")
    with pytest.raises(CuboidmapsError, match="split.json"):
        splits.load_or_make_split(tmp_path, ["h0", "h1"])
    assert (tmp_path / splits.SPLIT_JSON).read_text() == "{not json"


# ---------------------------------------------------------------- labeling: geometry of a home
@pytest.fixture(scope="module")
def tiny_home(tmp_path_factory):
    root = make_tiny_dataset(tmp_path_factory.mktemp("c2home") / "ds")
    hdir = root / schema.HOMES_DIR / "h0000"
    return root, schema.load_home(hdir)


def test_floor_fusion_and_alignment_need_depth(tiny_home):
    from cuboidmaps.labeling import floorplan as fp

    _, home = tiny_home
    floor = home.floors[0]
    with pytest.raises(CuboidmapsError, match="panoramas: floor .* has no panoramas with depth"):
        fp.fuse_floor([], floor)
    rec = fp.FloorReconstruction(points=np.zeros((0, 3)), wall_points=np.zeros((3, 2)),
                                 floor_points=np.zeros((0, 2)), voxel_m=0.03)
    with pytest.raises(CuboidmapsError, match=r"floors\[f0\]: only 3 wall points"):
        fp.align_floorplan(rec, floor)


def test_segmentation_needs_a_2d_depth(tiny_home):
    from cuboidmaps.labeling import segmentation as sg

    _, home = tiny_home
    room = home.floors[0].rooms[0].id
    with pytest.raises(CuboidmapsError, match=r"depth: expected \(H, W\) depth"):
        sg.segment_panorama(home, room, np.ones((4, 8, 1)), np.eye(4))


# ---------------------------------------------------------------- userstudy: make
@pytest.fixture
def results(tmp_path):
    return make_results(tmp_path / "res", methods=("a", "b", "c"), queries=2)


def _study_argv(results, out, *extra):
    return ["study", "make", str(results), "--out", str(out), *extra]


def test_study_make_refuses_negative_catch(results, tmp_path, capsys):
    _cli_fails(capsys, _study_argv(results, tmp_path / "st", "--catch", "-1"), 2, "--catch")
    assert not (tmp_path / "st").exists()


def test_study_make_needs_a_truth_method(tmp_path, capsys):
    res = make_results(tmp_path / "res", methods=("a", "b"), queries=2, truth="oracle")
    _cli_fails(capsys, _study_argv(res, tmp_path / "st"), 1, "renders.parquet: method: no truth renders")
    assert not (tmp_path / "st").exists()


def test_study_make_refuses_a_broken_results_json(results, tmp_path, capsys):
    (results / "results.json").write_text("{broken")
    _cli_fails(capsys, _study_argv(results, tmp_path / "st"), 1, "results.json")
    assert not (tmp_path / "st" / "manifest.json").exists()


def test_study_make_refuses_empty_strings_in_renders(results, tmp_path, capsys):
    df = pd.read_parquet(results / "renders.parquet")
    df.loc[1, "method"] = ""
    df.to_parquet(results / "renders.parquet")
    _cli_fails(capsys, _study_argv(results, tmp_path / "st"), 1, "method[1]: must be a non-empty string")
    assert not (tmp_path / "st" / "manifest.json").exists()


def test_wrong_render_reports_an_image_it_cannot_write(results, tmp_path, monkeypatch):
    import cv2

    from cuboidmaps.userstudy import make

    truth = next((results / "renders").glob("*.png"))
    monkeypatch.setattr(cv2, "imwrite", lambda *a, **k: False)  # the disk refuses the file
    with pytest.raises(CuboidmapsError, match="could not write the image"):
        make.wrong_render(truth, tmp_path / "wrong.png")
    assert list(tmp_path.glob("wrong*")) == [] and list(tmp_path.glob(".*")) == []


# ---------------------------------------------------------------- userstudy: manifest, simulate, score
@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from cuboidmaps.userstudy import make

    root = tmp_path_factory.mktemp("c2study")
    res = make_results(root / "res", methods=("a", "b", "c"), queries=3)
    return root / "study", make.make_study(res, root / "study", seed=0)


@pytest.mark.parametrize("edit, needle", [
    (lambda m: "{not json", "manifest.json"),
    (lambda m: json.dumps({**m, "format": "other"}), "format: not a"),
    (lambda m: json.dumps({k: v for k, v in m.items() if k != "questions"}), "questions: missing"),
])
def test_simulate_refuses_a_bad_manifest(study, tmp_path, capsys, edit, needle):
    d, m = study
    bad = tmp_path / "study"
    shutil.copytree(d, bad)
    (bad / "manifest.json").write_text(edit(m))
    _cli_fails(capsys, ["study", "simulate", str(bad), "--raters", "2", "--prefer", "a>b>c",
                        "--out", str(tmp_path / "resp")], 1, needle)
    assert not (tmp_path / "resp").exists()


@pytest.mark.parametrize("extra, field", [(["--raters", "0"], "--raters"),
                                          (["--raters", "2", "--noise", "-1"], "--noise: must be a number >= 0, got -1.0"),
                                          (["--raters", "2", "--tie", "nan"], "--tie: must be a number >= 0 (JOD), got nan"),
                                          (["--raters", "2", "--lapse", "1.5"], "--lapse: must be a probability in [0, 1]"),
                                          (["--raters", "2", "--careless", "3"], "--careless: must be a count in 0..2")])
def test_simulate_refuses_bad_options(study, tmp_path, capsys, extra, field):
    d, _ = study
    _cli_fails(capsys, ["study", "simulate", str(d), "--prefer", "a>b>c", *extra, "--out", str(tmp_path / "r")],
               2, field)
    assert not (tmp_path / "r").exists()


def _response(manifest, rater, choose, keep=lambda q: True):
    """A response file's dict: rater answers the questions of their assignment that `keep`."""
    from cuboidmaps.userstudy import make

    by_id = {q["id"]: q for q in manifest["questions"]}
    return {"format": make.RESPONSE_FORMAT, "version": 1, "study_id": manifest["study_id"], "rater_id": rater,
            "started_at": "2026-01-01T00:00:00Z", "finished_at": None, "user_agent": "test",
            "answers": [{"question_id": q, "choice": choose(by_id[q]), "seconds": 1.0, "at": "x"}
                        for q in make.rater_questions(manifest, rater) if keep(by_id[q])]}


def _right(q):
    return q["expected"] if q["kind"] != "pair" else "left"


def _wrong(q):
    return ("right" if q["expected"] == "left" else "left") if q["kind"] != "pair" else "left"


def _only_a_b(q):
    return q["kind"] != "pair" or {q["left"]["method"], q["right"]["method"]} == {"a", "b"}


@pytest.mark.parametrize("choose, keep, extra, code, needle", [
    (_right, lambda q: True, ["--reference", "zz"], 2, "--reference"),
    (_right, lambda q: True, ["--bootstrap", "0"], 2, "--bootstrap"),
    (_wrong, lambda q: True, [], 1, "responses: no rater left to score"),
    (_right, _only_a_b, [], 1, "responses: the methods are not all connected"),
])
def test_score_refuses(study, tmp_path, capsys, choose, keep, extra, code, needle):
    d, m = study
    for k in range(2):
        schema.write_json(tmp_path / "resp" / f"r{k}.json", _response(m, f"rater-{k}", choose, keep))
    _cli_fails(capsys, ["study", "score", str(tmp_path / "resp"), "--study", str(d), "--out", str(tmp_path / "o"),
                        "--bootstrap", "20", *extra], code, needle)
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- synth truth: a render job that fails
def test_true_envmaps_reports_a_home_whose_job_failed(tmp_path):
    from cuboidmaps.datasets.synthetic import truth_renders as tr

    root = _synth_like(tmp_path)
    shutil.move(root / schema.HOMES_DIR / "h0000", root / schema.HOMES_DIR / "home0000")
    meta = json.loads((root / schema.DATASET_JSON).read_text())
    meta["generator"]["plan"] = {"no_such_option": 1}  # the job cannot rebuild the scene: it fails at once
    schema.write_json(root / schema.DATASET_JSON, meta)
    with pytest.raises(CuboidmapsError, match=r"home0000: render: failed after \d attempt"):
        tr.true_envmaps(root, [ITEM], tmp_path / "o", width=8, samples=1, workers=1, progress=False)
    assert not list((tmp_path / "o").glob("*.exr"))


# ---------------------------------------------------------------- labeling: one home, the stage
def _problem_fields(result):
    return {p["field"] for p in result["problems"]}


def test_label_home_reports_depth_of_another_size_and_a_floor_without_depth(tmp_path):
    from cuboidmaps.labeling import label as lb

    root = make_tiny_dataset(tmp_path / "ds")
    panos = root / schema.HOMES_DIR / "h0000" / schema.PANOS_DIR
    depth = hdrio.read_depth(panos / "k0" / schema.DEPTH_EXR)
    hdrio.write_depth(panos / "k0" / schema.DEPTH_EXR, depth[::2, ::2])
    res = lb.label_home(str(root), "h0000", str(tmp_path / "lab"))
    assert "size" in _problem_fields(res)
    for k in ("k0", "k1"):
        (panos / k / schema.DEPTH_EXR).unlink()
    res = lb.label_home(str(root), "h0000", str(tmp_path / "lab2"))
    assert "floors[f0]" in _problem_fields(res)


def test_label_home_reports_a_mask_it_cannot_write(tmp_path, monkeypatch):
    import cv2

    from cuboidmaps.labeling import label as lb

    root = make_tiny_dataset(tmp_path / "ds")
    monkeypatch.setattr(cv2, "imwrite", lambda *a, **k: False)  # the disk refuses the file
    with pytest.raises(CuboidmapsError, match="could not be written"):
        lb.label_home(str(root), "h0000", str(tmp_path / "lab"))
    assert not list((tmp_path / "lab").rglob("*.png"))


def test_label_stage_reports_a_home_whose_job_failed(tmp_path, capsys):
    root = make_tiny_dataset(tmp_path / "ds")
    out = tmp_path / "lab"
    (out / "homes").mkdir(parents=True)
    (out / "homes" / "h0000").write_text("a file where the home's folder goes")
    _cli_fails(capsys, ["label", str(root), "--out", str(out), "--executor", "local", "--workers", "1"], 1,
               "homes: labelling failed for h0000")
    assert not (out / "labels.parquet").exists()


def test_old_labels_without_emitters_are_refused_by_the_check():
    from cuboidmaps.labeling import label_check

    with pytest.raises(CuboidmapsError, match="labels: labels made before emitter detection"):
        label_check._emitter_face({}, "ceiling", {"source_pano": "k0"}, {}, {}, [], "r0", None, "h/r0/ceiling")


# ---------------------------------------------------------------- labeling: pairs
@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    from cuboidmaps.labeling import label_stage

    root = make_tiny_dataset(tmp_path_factory.mktemp("c2lab") / "ds")
    labels = root.parent / "labels"
    label_stage.label_dataset(root, labels, progress=False)
    return root, labels


def test_pair_check_needs_the_synthetic_truth(labelled, tmp_path, capsys):
    root, labels = labelled
    _cli_fails(capsys, ["pair", str(root), "--labels", str(labels), "--out", str(tmp_path / "p"), "--check"], 1,
               "truth.json: --check needs the synthetic truth")
    assert not (tmp_path / "p" / "report.json").exists()


def test_pair_refuses_labels_without_their_split(labelled, tmp_path, capsys):
    root, labels = labelled
    shutil.copytree(labels, tmp_path / "labels")
    (tmp_path / "labels" / "split.json").unlink()
    _cli_fails(capsys, ["pair", str(root), "--labels", str(tmp_path / "labels"), "--out", str(tmp_path / "p")], 1,
               "split.json")
    assert not (tmp_path / "p" / "pairs.parquet").exists()


def test_make_split_takes_any_iterable_of_home_ids():
    """A generator of ids was used up by the uniqueness check and falsely refused."""
    from cuboidmaps.labeling.splits import make_split

    assert make_split(iter(["a", "b", "c"]), seed=0) == make_split(["a", "b", "c"], seed=0)
