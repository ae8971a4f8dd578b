"""The errors catalogue's last sites and the messages the last review flagged: an error raised
inside a Blender child process counts as covered (the child reports its raise sites to the
parent's recorder), the plan reader's single check, and one-line messages that name the path,
the field and what was expected, with the right exit code and no partial output."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cuboidmaps import blender, blender_job, errors_catalogue as ec, hdrio, insertion
from cuboidmaps.errors import CuboidmapsError


# ---------------------------------------------------------------- errors raised in child processes
def test_an_error_raised_in_a_job_child_counts_in_the_parent(recorder):
    """Any raise inside a `run_job` child reaches the parent's recorders (the session's and a
    nested one), beside the parent's own BlenderJobError."""
    with pytest.raises(blender.BlenderJobError, match="distances: need at least one distance"):
        blender.run_job("cuboidmaps.cuboid_blend:blend_weights", {"distances": []})
    assert recorder.raised_keys() == {"cuboidmaps.cuboid_blend:blend_weights#1", "cuboidmaps.blender:run_job#2"}


def test_a_child_records_only_while_the_parent_does(monkeypatch, tmp_path):
    """Without an installed recorder the child is not asked to record (no sites file)."""
    monkeypatch.setattr(ec, "_INSTALLED", [])
    seen = []
    real_run = blender.subprocess.run

    def run(cmd, **kw):
        seen.append(kw["env"].get(blender_job.CHILD_SITES_ENV))
        return real_run(cmd, **kw)

    monkeypatch.setattr(blender.subprocess, "run", run)
    monkeypatch.setenv(blender_job.CHILD_SITES_ENV, str(tmp_path / "inherited.json"))  # never passed on as it is
    assert blender.run_job("cuboidmaps.executor:echo", {"x": 1}) == {"x": 1}
    assert seen == [None] and not (tmp_path / "inherited.json").exists()


def test_the_catalogue_stays_out_of_the_generators_source_identity():
    """blender and blender_job reach the catalogue by name only: editing the test tooling does
    not change the synthetic dataset's identity (provenance.source_digest follows imports)."""
    from cuboidmaps.datasets.synthetic import generate

    files = generate.generator_source()["files"]
    assert "cuboidmaps/blender.py" in files and "cuboidmaps/blender_job.py" in files
    assert "cuboidmaps/errors_catalogue.py" not in files


@pytest.mark.slow
def test_insertion_batch_refuses_a_background_of_another_size(tmp_path, recorder):
    """metrics.render.insertion_job:render_batch#1, raised only in the Blender child: a
    background replaced after the jobs were checked (the harness checks sizes up front) is
    refused after the render, naming the file and both sizes, and nothing is written."""
    env, bg = tmp_path / "env.exr", tmp_path / "bg.exr"
    hdrio.write_rgb(env, np.ones((8, 16, 3), np.float32))
    hdrio.write_rgb(bg, np.ones((6, 8, 3), np.float32))
    job = {"id": "q0-m", "envmap": str(env), "object": "diffuse-sphere", "point": [0.0, 0.0, 0.3], "radius": 0.3,
           "floor_z": 0.0, "camera": {"position": [0.0, -3.0, 1.0], "yaw": math.pi / 2, "pitch": -0.2, "fov": 0.6},
           "background": str(bg), "width": 8, "height": 6, "samples": 1}
    jobs = insertion.check_jobs([job])
    hdrio.write_rgb(bg, np.ones((12, 16, 3), np.float32))  # replaced after the check
    out = tmp_path / "out"
    with pytest.raises(blender.BlenderJobError) as info:
        blender.run_job("cuboidmaps.metrics.render.insertion_job:render_batch",
                        {"jobs": jobs, "digests": ["d0"], "out_dir": str(out)})
    assert f"{bg}: background: expected the camera's size (6, 8, 3), got (12, 16, 3)" in str(info.value)
    assert "cuboidmaps.metrics.render.insertion_job:render_batch#1" in recorder.raised_keys()
    assert not (out / "q0-m").exists()


# ---------------------------------------------------------------- the plan labelling and pairing read
def _home(tiny_dataset):
    return tiny_dataset / "homes" / "h0000"


def _edit_home(hdir, edit):
    path = hdir / "home.json"
    v = json.loads(path.read_text())
    edit(v)
    path.write_text(json.dumps(v))
    return path


@pytest.mark.parametrize("edit,field,message", [
    (lambda v: v["floors"][0]["rooms"][0].update(ceiling_z=-1.0), "floors[0].rooms[0].ceiling_z",
     "must be above floor_z"),
    # a refused opening beside a refused room: the home is refused, both named
    (lambda v: (v["floors"][0]["rooms"][0].update(kind="cave"),
                v["floors"][0]["passageways"][0].update(segment=[[9, 9], [9, 10]])), "floors[0].rooms[0].kind",
     "expected one of"),
], ids=["bad-room", "bad-room-and-opening"])
def test_load_plan_refuses_a_plan_it_cannot_label(tiny_dataset, recorder, edit, field, message):
    from cuboidmaps.labeling import floorplan as fp

    path = _edit_home(_home(tiny_dataset), edit)
    with pytest.raises(CuboidmapsError) as info:
        fp.load_plan(path.parent)
    first = info.value.problems[0]
    assert (first.path, first.field) == (str(path), field) and message in first.message
    assert "cuboidmaps.labeling.floorplan:load_plan#1" in recorder.raised_keys()


def test_load_plan_refuses_unreadable_json_once(tiny_dataset, recorder):
    from cuboidmaps.labeling import floorplan as fp

    path = _home(tiny_dataset) / "home.json"
    path.write_text('{"floors": [')
    with pytest.raises(CuboidmapsError) as info:
        fp.load_plan(path.parent)
    assert str(info.value).startswith(f"{path}: line 1 column") and "invalid JSON" in str(info.value)
    assert len(info.value.problems) == 1
    assert "cuboidmaps.labeling.floorplan:load_plan#1" in recorder.raised_keys()


def test_load_plan_drops_only_the_refused_opening(tiny_dataset, recorder):
    from cuboidmaps.labeling import floorplan as fp

    hdir = _home(tiny_dataset)
    before = json.loads((hdir / "home.json").read_text())
    _edit_home(hdir, lambda v: v["floors"][0]["passageways"][0].update(segment=[[9, 9], [9, 10]]))
    home, dropped = fp.load_plan(hdir)
    assert [p.field for p in dropped] == ["floors[0].passageways[0].segment"] * len(dropped) and dropped
    assert all(p.message.endswith("this opening is left out, the rest of the home is labelled") for p in dropped)
    assert len(home.floors[0].passageways) == len(before["floors"][0]["passageways"]) - 1
    assert len(home.floors[0].rooms) == len(before["floors"][0]["rooms"])
    assert "cuboidmaps.labeling.floorplan:load_plan#1" not in recorder.raised_keys()


# ---------------------------------------------------------------- messages the last review flagged
def _one_error_line(capsys, argv, code) -> str:
    """cli.main(argv) exits `code` printing exactly one line (the error), no traceback."""
    from cuboidmaps import cli

    capsys.readouterr()
    assert cli.main([str(a) for a in argv]) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def _run_folder(run, config: dict):
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(config))
    return run


def test_predict_names_the_run_folder_of_a_method_that_does_not_train(tiny_pairs, tmp_path, capsys, recorder):
    """Method.load#1: the run folder the user gave, and what to do instead."""
    root, pairs = tiny_pairs
    run = _run_folder(tmp_path / "run", {"method": "cuboid-gt"})
    line = _one_error_line(capsys, ["predict", run, root, "--pairs", pairs, "--out", tmp_path / "out"], 2)
    assert line == (f"cuboidmaps predict: error: {run}: RUN: cuboid-gt has no run folder to load (it does not "
                    f"train): predict with `cuboidmaps predict --method cuboid-gt DATASET --out PRED`")
    assert "cuboidmaps.baselines.method:Method.load#1" in recorder.raised_keys()
    assert not (tmp_path / "out").exists()


def test_predict_names_the_bins_field_of_a_cuboid_run(tiny_pairs, tmp_path, capsys, recorder):
    """CuboidMethod.load#2: the file as the path, `bins.<field>` as the field (not glued)."""
    root, pairs = tiny_pairs
    bins = json.loads((root / "derived" / "labels" / "bins.json").read_text())
    run = _run_folder(tmp_path / "run", {"method": "cuboid", "classes": {}, "options": {},
                                         "bins": {**bins, "format_version": 2}})
    line = _one_error_line(capsys, ["predict", run, root, "--pairs", pairs, "--out", tmp_path / "out"], 1)
    assert line == f"cuboidmaps predict: error: {run / 'config.json'}: bins.format_version: expected 1, got 2"
    assert "cuboidmaps.baselines.cuboid.method:CuboidMethod.load#2" in recorder.raised_keys()
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("option,got", [("epochs=0", "0"), ("epochs=abc", "'abc'"), ("epochs=true", "True"),
                                        ("threads=0", "0")])
def test_train_option_epochs_is_a_usage_error_naming_the_option(tiny_pairs, tmp_path, capsys, recorder, option,
                                                                 got):
    """constant-ambient's --option epochs=0 was exit 1 from the training loop ('abc' a traceback)."""
    root, pairs = tiny_pairs
    run = tmp_path / "run"
    name = option.split("=")[0]
    line = _one_error_line(capsys, ["train", root, "--method", "constant-ambient", "--pairs", pairs, "--out", run,
                                    "--option", option], 2)
    assert line == f"cuboidmaps train: error: --option {name}: expected an integer >= 1, got {got}"
    assert "cuboidmaps.baselines.references:_int_option#1" in recorder.raised_keys()
    assert not run.exists()


def _labels_copy(tiny_pairs, tmp_path):
    import shutil

    root, _ = tiny_pairs
    labels = tmp_path / "labels"
    shutil.copytree(root / "derived" / "labels", labels)
    return root, labels


def test_pair_check_without_truth_is_refused_before_pairing(tiny_pairs, tmp_path, capsys, recorder, monkeypatch):
    from cuboidmaps.labeling import pair_stage

    root, labels = _labels_copy(tiny_pairs, tmp_path)
    monkeypatch.setattr(pair_stage, "_pair_home", lambda *a, **k: pytest.fail("paired before the check"))
    out = tmp_path / "pairs"
    line = _one_error_line(capsys, ["pair", root, "--labels", labels, "--out", out, "--check"], 1)
    first = sorted((root / "homes").iterdir())[0] / "truth.json"
    assert line == (f"cuboidmaps pair: error: {first}: --check needs the synthetic truth (truth.json) of "
                    f"every home")
    assert "cuboidmaps.labeling.pair_check:read_truths#1" in recorder.raised_keys()
    assert not out.exists()


@pytest.mark.parametrize("split,key,needle", [
    (None, "cuboidmaps.labeling.pair_stage:pair_dataset#3", "file not found"),
    ('{"train": ["h0000"]}', "cuboidmaps.labeling.pair_stage:pair_dataset#4",
     'expected an object with the lists of home ids "train" and "test"'),
], ids=["missing", "no-test-list"])
def test_pair_without_a_split_leaves_no_output_folder(tiny_pairs, tmp_path, capsys, recorder, split, key, needle):
    root, labels = _labels_copy(tiny_pairs, tmp_path)
    if split is None:
        (labels / "split.json").unlink()
    else:
        (labels / "split.json").write_text(split)
    out = tmp_path / "pairs"
    line = _one_error_line(capsys, ["pair", root, "--labels", labels, "--out", out], 1)
    assert line.startswith(f"cuboidmaps pair: error: {labels / 'split.json'}: ") and needle in line, line
    assert key in recorder.raised_keys()
    assert not out.exists()


# ---------------------------------------------------------------- the catalogue's keys
def test_check_names_the_sites_a_raise_inserted_above_renumbers(tmp_path, capsys, monkeypatch):
    """A key is `function#n`: a raise added at the top of a function renumbers the ones after
    it in that function only; --check fails and names each changed key."""
    import textwrap

    pkg = tmp_path / "cuboidmaps"
    pkg.mkdir()
    (pkg / "errors.py").write_text("class CuboidmapsError(Exception):\n    pass\n")
    src = textwrap.dedent("""
        from .errors import CuboidmapsError
        def f(x):
            {extra}if x < 0:
                raise CuboidmapsError(None, "x", "must be >= 0")
            raise CuboidmapsError(None, "x", "too big")
        def g():
            raise CuboidmapsError(None, "", "g")
    """)
    (pkg / "m.py").write_text(src.replace("{extra}", ""))
    before = ec.render_markdown(ec.collect_sites(tmp_path))
    (pkg / "m.py").write_text(src.replace("{extra}", 'if x is None:\n        raise CuboidmapsError(None, "x", "missing")\n    '))
    after = ec.render_markdown(ec.collect_sites(tmp_path))
    assert ec.key_changes(before, after) == [
        "cuboidmaps/m.py:f#3: new: CuboidmapsError (1) | x | too big",
        "cuboidmaps/m.py:f#1: now CuboidmapsError (1) | x | missing (was: CuboidmapsError (1) | x | must be >= 0)",
        "cuboidmaps/m.py:f#2: now CuboidmapsError (1) | x | must be >= 0 (was: CuboidmapsError (1) | x | too big)",
    ]
    doc = tmp_path / "errors.md"
    doc.write_text(before)
    real = ec.collect_sites
    monkeypatch.setattr(ec, "collect_sites", lambda root=ec.ROOT: real(tmp_path))
    assert ec.main(["--check", "--out", str(doc)]) == 1
    err = capsys.readouterr().err
    assert "out of date" in err and "cuboidmaps/m.py:f#2: now" in err and "g#1" not in err


@pytest.mark.parametrize("epochs", [0, 1.5, True])
def test_the_training_loop_refuses_a_bad_epoch_count(tmp_path, recorder, epochs):
    """training.run_training#1: the commands refuse a bad count as a usage error first, so the
    loop's own check is reached by a caller of the API."""
    from cuboidmaps.baselines import training

    with pytest.raises(CuboidmapsError, match=f"epochs: expected an integer >= 1, got {epochs!r}"):
        training.run_training(tmp_path / "run", {"method": "x"}, lambda cfg: pytest.fail("built"),
                              lambda *a: pytest.fail("trained"), epochs=epochs, seed=0)
    assert "cuboidmaps.baselines.training:run_training#1" in recorder.raised_keys()
    assert not (tmp_path / "run").exists()
