"""docs/errors.md is the catalogue the source gives (cuboidmaps/errors_catalogue.py), the
recorder maps a raised error to its catalogue key, and the command-line errors each come out of
their catalogued site with their message, exit code and no output written."""
import json
import textwrap

import pytest

from cuboidmaps import errors_catalogue as ec
from cuboidmaps.cli import main
from cuboidmaps.testing import dataset_meta_json, make_tiny_dataset


def test_committed_catalogue_is_the_generated_one():
    assert ec.DOC.read_text(encoding="utf-8") == ec.render_markdown(ec.collect_sites()), \
        "docs/errors.md is out of date: run `python -m cuboidmaps.errors_catalogue` and commit it"


def test_catalogue_reads_every_form_of_raise(tmp_path):
    """Known answers on a small source tree: bare and qualified calls, a subclass defined in
    another module, f-strings, from_problems with the Problem messages of its function."""
    pkg = tmp_path / "cuboidmaps"
    pkg.mkdir()
    (pkg / "errors.py").write_text(textwrap.dedent("""
        class CuboidmapsError(Exception):
            @classmethod
            def from_problems(cls, problems):
                return cls(problems[0].path, problems[0].field, problems[0].message)
        class UsageError(CuboidmapsError):
            pass
    """))
    (pkg / "hdr.py").write_text(textwrap.dedent("""
        from . import errors
        from .errors import CuboidmapsError, UsageError, Problem
        class ExrError(errors.CuboidmapsError):
            pass
        def read(path, n):
            if n < 0:
                raise UsageError(None, "--n", f"must be >= 0, got {n}")
            raise ExrError(path, "", "not an EXR file")
        class Reader:
            def check(self, path):
                probs = [Problem(path, "rgb", "missing"), Problem(path, "depth", f"{1 + 1} channels")]
                raise errors.CuboidmapsError.from_problems(probs)
    """))
    sites = ec.collect_sites(tmp_path)
    assert [(s.key, s.error, s.exit_code, s.field, s.message) for s in sites] == [
        ("cuboidmaps.hdr:read#1", "UsageError", 2, "--n", "must be >= 0, got {n}"),
        ("cuboidmaps.hdr:read#2", "ExrError", 1, "", "not an EXR file"),
        ("cuboidmaps.hdr:Reader.check#1", "CuboidmapsError", 1, "(each problem's field)",
         "one line per collected problem: rgb: missing | depth: {1 + 1} channels"),
    ]
    assert sites[0].first_line == 8 and sites[1].path == "{path}"
    text = ec.render_markdown(sites)
    assert "3 raise sites in 1 modules; 1 are usage errors (exit 2)." in text
    assert "| `read#1` | UsageError (2) | --n | must be >= 0, got {n} |  |" in text


def test_check_mode_names_an_out_of_date_doc(tmp_path, capsys):
    doc = tmp_path / "errors.md"
    assert ec.main(["--out", str(doc)]) == 0 and ec.main(["--check", "--out", str(doc)]) == 0
    doc.write_text(doc.read_text() + "edited by hand\n")
    assert ec.main(["--check", "--out", str(doc)]) == 1
    assert "out of date" in capsys.readouterr().err


def test_recorder_maps_a_raise_to_its_key(recorder):
    assert main(["bench", "no-such-bench"]) == 2
    assert recorder.raised_keys() == {"cuboidmaps.bench:main#1"}


# ---------------------------------------------------------------- the command line's errors
def _paired(t):
    """A tiny analytic dataset, labelled and paired (what train reads before its own checks)."""
    from cuboidmaps.labeling import label_stage, pair_stage
    root = make_tiny_dataset(t / "ds", homes=2)
    label_stage.label_dataset(root, progress=False)
    pair_stage.pair_dataset(root, progress=False)
    return root


# (name, argv from tmp_path, catalogue key, a piece of the printed message); the exit code is
# the catalogued class's (2 for UsageError, 1 otherwise)
CASES = [
    ("bench", lambda t: ["bench", "ioo"], "cuboidmaps.bench:main#1", "did you mean 'io'"),
    ("demo-workers", lambda t: ["demo", "--out", str(t / "o"), "--workers", "0"], "cuboidmaps.demo:main#1",
     "--workers: must be >= 1, got 0"),
    ("validate-missing", lambda t: ["validate", str(t / "nowhere")], "cuboidmaps.validate:main#1",
     "dataset folder not found"),
    ("synth-homes", lambda t: ["synth", "--out", str(t / "o"), "--homes", "0"],
     "cuboidmaps.datasets.synthetic.generate:resolve_config#2", "--homes: must be an integer >= 1, got 0"),
    ("synth-resolution", lambda t: ["synth", "--out", str(t / "o"), "--resolution", "34000"],
     "cuboidmaps.datasets.synthetic.generate:resolve_config#3", "the panorama width must be even"),
    ("synth-height-error", lambda t: ["synth", "--out", str(t / "o"), "--plan-height-error", "2"],
     "cuboidmaps.datasets.synthetic.generate:resolve_config#4", "must be metres in 0..1"),
    ("synth-out-file", lambda t: (t / "f").write_text("x") and ["synth", "--out", str(t / "f")],
     "cuboidmaps.datasets.synthetic.generate:check_output#1", "exists and is not a folder"),
    ("synth-out-not-empty", lambda t: (t / "o").mkdir() or (t / "o" / "x").write_text("x") and
     ["synth", "--out", str(t / "o")], "cuboidmaps.datasets.synthetic.generate:check_output#2",
     "is not empty and holds no dataset.json"),
    ("synth-out-bad-json", lambda t: (t / "o").mkdir() or (t / "o" / "dataset.json").write_text("{") and
     ["synth", "--out", str(t / "o")], "cuboidmaps.datasets.synthetic.generate:check_output#3",
     "cannot tell which dataset this folder holds"),
    ("synth-out-other-dataset", lambda t: make_tiny_dataset(t / "o") and ["synth", "--out", str(t / "o")],
     "cuboidmaps.datasets.synthetic.generate:check_output#4", "this folder holds a different dataset"),
    ("synth-timeout", lambda t: ["synth", "--out", str(t / "o"), "--timeout", "0"],
     "cuboidmaps.datasets.synthetic.generate:generate#1", "--timeout: must be > 0 seconds"),
    ("label-missing", lambda t: ["label", str(t / "nowhere")], "cuboidmaps.labeling.label_stage:main#6",
     "dataset folder not found"),
    ("label-bins", lambda t: ["label", str(t), "--bins", "thesys"], "cuboidmaps.labeling.label_stage:main#1",
     "expected 'search' or one of"),
    ("label-bins-k", lambda t: ["label", str(t), "--bins-k", "0"], "cuboidmaps.labeling.label_stage:main#2",
     "--bins-k: must be >= 1, got 0"),
    ("label-bins-k-fixed", lambda t: ["label", str(t), "--bins", "thesis", "--bins-k", "4"],
     "cuboidmaps.labeling.label_stage:main#3", "only with --bins search"),
    ("label-workers", lambda t: ["label", str(t), "--workers", "0"], "cuboidmaps.labeling.label_stage:main#4",
     "--workers: must be >= 1"),
    ("label-test-fraction", lambda t: ["label", str(t), "--test-fraction", "1"],
     "cuboidmaps.labeling.label_stage:main#5", "--test-fraction: must be in [0, 1)"),
    ("label-not-dataset", lambda t: ["label", str(t)], "cuboidmaps.labeling.label_stage:label_dataset#1",
     "not a dataset folder (no dataset.json)"),
    ("label-no-homes", lambda t: (t / "dataset.json").write_text(json.dumps(dataset_meta_json())) and ["label", str(t)],
     "cuboidmaps.labeling.label_stage:label_dataset#2", "holds no home folders"),
    ("pair-missing", lambda t: ["pair", str(t / "nowhere")], "cuboidmaps.labeling.pair_stage:main#3",
     "dataset folder not found"),
    ("pair-fov", lambda t: ["pair", str(t), "--fov", "180"], "cuboidmaps.labeling.pair_stage:main#1",
     "--fov: must be in [1, 180) degrees"),
    ("pair-size", lambda t: ["pair", str(t), "--size", "4"], "cuboidmaps.labeling.pair_stage:main#2",
     "--size: must be >= 8 pixels"),
    ("pair-not-dataset", lambda t: ["pair", str(t)], "cuboidmaps.labeling.pair_stage:pair_dataset#1",
     "not a dataset folder"),
    ("pair-unlabelled", lambda t: make_tiny_dataset(t / "ds") and ["pair", str(t / "ds")],
     "cuboidmaps.labeling.pair_stage:pair_dataset#2", "run `cuboidmaps label DATASET` first"),
    ("train-not-trainable", lambda t: make_tiny_dataset(t / "ds") and ["train", str(t / "ds"), "--method", "source-panorama", "--out", str(t / "r")],
     "cuboidmaps.baselines.cli:main_train#1", "does not train"),
    ("train-epochs", lambda t: _paired(t) and
     ["train", str(t / "ds"), "--method", "cuboid", "--out", str(t / "r"), "--epochs", "0"],
     "cuboidmaps.baselines.cli:main_train#2", "--epochs: must be >= 1, got 0"),
    ("train-not-dataset", lambda t: ["train", str(t), "--method", "cuboid", "--out", str(t / "r")],
     "cuboidmaps.baselines.cli:_dataset#1", "not a dataset folder (no dataset.json)"),
    ("train-option", lambda t: _paired(t) and
     ["train", str(t / "ds"), "--method", "cuboid", "--out", str(t / "r"), "--option", "epochs"],
     "cuboidmaps.baselines.cli:parse_options#1", "expected KEY=VALUE, got 'epochs'"),
    ("predict-not-run", lambda t: make_tiny_dataset(t / "ds") and ["predict", str(t), str(t / "ds"), "--out",
                                                                      str(t / "p")],
     "cuboidmaps.baselines.cli:load_run#1", "not a run folder (no config.json)"),
    ("predict-args", lambda t: ["predict", "a", "b", "c", "--out", str(t / "p")],
     "cuboidmaps.baselines.cli:main_predict#2", "expected RUN DATASET"),
    ("predict-method-args", lambda t: ["predict", "--method", "source-panorama", "a", "b", "--out", str(t / "p")],
     "cuboidmaps.baselines.cli:main_predict#1", "with --method, give only DATASET"),
    ("evaluate-missing", lambda t: ["evaluate", str(t / "nowhere"), "--out", str(t / "r")],
     "cuboidmaps.metrics.eval_cli:main_evaluate#1", "DATASET: no such folder"),
    ("evaluate-max-queries", lambda t: ["evaluate", str(t), "--out", str(t / "r"), "--max-queries", "0"],
     "cuboidmaps.metrics.eval_cli:main_evaluate#2", "--max-queries: must be >= 1"),
    ("evaluate-predictions", lambda t: ["evaluate", str(t), "--out", str(t / "r"), "--predictions", "gt"],
     "cuboidmaps.metrics.eval_cli:_predictions#1", "expected NAME=PRED_DIR, got 'gt'"),
    ("evaluate-method-option", lambda t: ["evaluate", str(t), "--out", str(t / "r"), "--method-option", "x=1"],
     "cuboidmaps.metrics.eval_cli:_method_options#1", "expected NAME:KEY=VALUE"),
    ("leaderboard-resamples", lambda t: ["leaderboard", str(t), "--resamples", "0"],
     "cuboidmaps.metrics.eval_cli:main_leaderboard#1", "--resamples: must be >= 1"),
    ("metric-arguments", lambda t: ["metric", "object-mse"], "cuboidmaps.metrics.metric_cli:main#1",
     "missing PRED, GT (or use --list)"),
    ("envmap-width", lambda t: ["envmap", str(t / "c.json"), "--point", "0", "0", "0", "--width", "3",
                                "--out", str(t / "m.exr")], "cuboidmaps.metrics.envmap_stage:main#1",
     "--width: must be an even integer >= 2"),
    ("envmap-reference", lambda t: ["envmap", str(t / "c.json"), "--path", str(t / "p.json"), "--reference", "-1",
                                    "--out", str(t / "o")], "cuboidmaps.metrics.envmap_stage:main#2",
     "--reference: must be >= 0"),
    ("envmap-margin", lambda t: ["envmap", str(t / "c.json"), "--point", "0", "0", "0", "--margin", "nan",
                                 "--out", str(t / "m.exr")], "cuboidmaps.metrics.envmap_stage:main#3",
     "--margin: must be a finite number >= 0"),
    ("lights-min-fraction", lambda t: ["lights", str(t / "p.exr"), "--min-fraction", "2"],
     "cuboidmaps.labeling.lights_cli:_thresholds#2", "expected a fraction in (0, 1]"),
    ("lights-profile", lambda t: ["lights", str(t / "p.exr"), "--profile", "thesys"],
     "cuboidmaps.labeling.lights_cli:_thresholds#1", "--profile"),
    ("lights-hdr-missing", lambda t: ["lights", str(t / "p.hdr")], "cuboidmaps.labeling.lights_cli:read_panorama#1",
     "no such file"),
    ("lights-hdr-unreadable", lambda t: (t / "p.hdr").write_bytes(b"not an image") and ["lights", str(t / "p.hdr")],
     "cuboidmaps.labeling.lights_cli:read_panorama#2", "not a readable Radiance .hdr colour image"),
    ("convert-camera-height", lambda t: ["convert", "zind", str(t), "--out", str(t / "o"),
                                         "--assume-camera-height", "0"],
     "cuboidmaps.datasets.converters.cli:options_for#1", "--assume-camera-height: must be > 0 metres"),
]


SITES = {s.key: s for s in ec.collect_sites()}


@pytest.mark.parametrize("name,argv,key,message", CASES, ids=[c[0] for c in CASES])
def test_command_line_errors_come_from_their_catalogued_site(name, argv, key, message, tmp_path, recorder, capsys):
    assert key in SITES, f"{key} is not in the catalogue"
    work = tmp_path / "w"
    work.mkdir()
    args = argv(work)
    before = sorted(p.relative_to(work) for p in work.rglob("*"))
    assert main(args) == SITES[key].exit_code
    err = capsys.readouterr().err
    assert message in err and f"cuboidmaps {args[0]}: error: " in err and "Traceback" not in err
    assert key in recorder.raised_keys(), (key, sorted(recorder.raised_keys()))
    # refused before writing: the folder holds what the case put there, nothing more
    assert sorted(p.relative_to(work) for p in work.rglob("*")) == before


# ---------------------------------------------------------------- the kernel's and metrics' argument checks
def _calls():
    import numpy as np

    from cuboidmaps import cuboid_blend, executor
    from cuboidmaps.metrics import images
    m = np.zeros((2, 4, 3))
    return [
        ("blend-no-distance", lambda: cuboid_blend.blend_weights([]), "cuboidmaps.cuboid_blend:blend_weights#1",
         "need at least one distance"),
        ("blend-negative", lambda: cuboid_blend.blend_weights([1.0, -1.0]), "cuboidmaps.cuboid_blend:blend_weights#2",
         "must be finite and >= 0"),
        ("blend-count", lambda: cuboid_blend.blend_envmaps([m], [1.0, 2.0]), "cuboidmaps.cuboid_blend:blend_envmaps#1",
         "1 maps for 2 distances"),
        ("blend-shapes", lambda: cuboid_blend.blend_envmaps([m, np.zeros((4, 8, 3))], [1.0, 2.0]),
         "cuboidmaps.cuboid_blend:blend_envmaps#2", "expected maps of one shape"),
        ("blend-nan", lambda: cuboid_blend.blend_envmaps([m, m + np.nan], [1.0, 2.0]),
         "cuboidmaps.cuboid_blend:blend_envmaps#4", "non-finite values"),
        ("executor-name", lambda: executor.check_options("threads", 1, 0), "cuboidmaps.executor:check_options#1",
         "--executor"),
        ("executor-workers", lambda: executor.check_options("serial", 0, 0), "cuboidmaps.executor:check_options#2",
         "must be an integer >= 1"),
        ("executor-retries", lambda: executor.check_options("serial", 1, -1), "cuboidmaps.executor:check_options#3",
         "must be an integer >= 0"),
        ("executor-threads", lambda: executor.check_options("serial", 1, 0, 0), "cuboidmaps.executor:check_options#4",
         "must be an integer >= 1"),
        ("metric-name", lambda: images.get_metric("object-mes"), "cuboidmaps.metrics.images:get_metric#1",
         "unknown metric"),
        ("metric-shape", lambda: images.compute("full-mse", np.zeros((2, 4)), m), "cuboidmaps.metrics.images:_as_rgb#1",
         "expected (H, W, 3) or (H, W, 4)"),
        ("metric-sizes", lambda: images.compute("full-mse", m, np.zeros((4, 8, 3))), "cuboidmaps.metrics.images:compute#1",
         "prediction is (2, 4), ground truth is (4, 8)"),
        ("metric-nan", lambda: images.compute("full-mse", m + np.nan, m), "cuboidmaps.metrics.images:compute#2",
         "holds non-finite values"),
    ]


@pytest.mark.parametrize("index", range(13), ids=[c[0] for c in _calls()])
def test_argument_errors_come_from_their_catalogued_site(index, recorder):
    from cuboidmaps.errors import CuboidmapsError

    name, call, key, message = _calls()[index]
    assert key in SITES, f"{key} is not in the catalogue"
    with pytest.raises(CuboidmapsError, match=None) as info:
        call()
    assert message in str(info.value)
    assert key in recorder.raised_keys(), (key, sorted(recorder.raised_keys()))
