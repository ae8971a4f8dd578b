"""Errors of the method side (baselines/: adapters, cli, method, queries, references, training)
raised through the most user-facing path that reaches each (docs/errors.md, group B1).

CLI cases assert the exit code (1, or 2 for usage), one `cuboidmaps CMD: error: PATH: FIELD: ...`
line naming the file and field on stderr, no traceback and nothing partial written; the others
call the public function with pytest.raises(..., match=field)."""
import json
import shutil
from dataclasses import replace

import cv2
import numpy as np
import pandas as pd
import pytest
import torch

from cuboidmaps import cli, hdrio
from cuboidmaps.baselines import adapters as ad
from cuboidmaps.baselines import cli as bcli
from cuboidmaps.baselines import method as mt
from cuboidmaps.baselines import queries as qs
from cuboidmaps.baselines import references as refs
from cuboidmaps.baselines import training
from cuboidmaps.errors import CuboidmapsError, UsageError


@pytest.fixture(scope="module")
def queries(tiny_pairs):
    root, pairs = tiny_pairs
    return qs.to_query_objects(qs.make_queries(root, pairs, split="test"), root, pairs)


@pytest.fixture(scope="module")
def ambient_run(tiny_pairs, tmp_path_factory):
    """A constant-ambient run folder trained for 1 epoch (read it, copy it to change it)."""
    root, pairs = tiny_pairs
    run = tmp_path_factory.mktemp("ambient") / "run"
    refs.ConstantAmbient.train(root, pairs, run, {"epochs": 1, "progress": False})
    return run


def run_cli(capsys, argv, code, *needles):
    """cli.main(argv) must exit `code` with one-line errors holding every needle, no traceback."""
    assert cli.main([str(a) for a in argv]) == code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ": error: " in ln]
    assert lines, err
    for n in needles:
        assert any(str(n) in ln for ln in lines), (n, err)
    return err


def files_under(path):
    return sorted(p.relative_to(path).as_posix() for p in path.rglob("*")) if path.exists() else []


# ---------------------------------------------------------------- adapters: options (predict --method)
@pytest.mark.parametrize("method,options,field", [
    ("equirect-folder", ["scale=-1"], "--option scale: expected a positive number"),
    ("equirect-folder", ["size=abc"], "--option size: expected HxW"),
    ("equirect-folder", ["size=0x5"], "--option size: expected positive sizes"),
    ("lighthouse", ["yaw=north"], "--option yaw: expected 'input' or radians"),
    ("ground-truth", ["samples=0"], "--option: ground-truth: samples and workers must be >= 1"),
])
def test_adapter_and_reference_options_are_usage_errors(tiny_pairs, tmp_path, capsys, method, options, field):
    root, pairs = tiny_pairs
    preds = tmp_path / "preds"
    preds.mkdir()
    argv = ["predict", "--method", method, root, "--pairs", pairs, "--out", tmp_path / "out"]
    extra = [] if method == "ground-truth" else ["--option", f"root={preds}"]
    for o in options:
        extra += ["--option", o]
    run_cli(capsys, argv + extra, 2, field)
    assert not (tmp_path / "out").exists()


def test_frame_directions_refuses_an_unknown_frame():
    # EquirectFolder checks its frame first; the public resampler is the door left open
    with pytest.raises(UsageError, match="--option frame"):
        ad.resample_equirect(np.ones((8, 16, 3), np.float32), 4, 8, frame="opengl")


# ---------------------------------------------------------------- adapters: prediction files
def _write_pfm_as_hdr(path, img):
    # OpenCV reads by content, not by suffix: a float PFM named .hdr decodes with its inf kept
    # (Radiance's RGBE cannot hold an inf, so no true .hdr file reaches this check)
    pfm = path.with_suffix(".pfm")
    assert cv2.imwrite(str(pfm), img)
    pfm.rename(path)


@pytest.mark.parametrize("case,match", [
    ("negative_exr", "negative values"),
    ("garbage_hdr", "not a readable Radiance .hdr image"),
    ("nonfinite_hdr", "non-finite values"),
])
def test_equirect_folder_bad_files_name_the_file(tmp_path, queries, case, match):
    q = queries[0]
    img = np.ones((*ad.OUTPUT, 3), np.float32)
    if case == "negative_exr":
        img[0, 0, 0] = -1.0
        hdrio.write_rgb(tmp_path / f"{q.query_id}.exr", img)
    elif case == "garbage_hdr":
        (tmp_path / f"{q.query_id}.hdr").write_bytes(b"#?RADIANCE\nnot pixels")
    else:
        img[3, 4, 1] = np.inf
        _write_pfm_as_hdr(tmp_path / f"{q.query_id}.hdr", img)
    m = mt.get("equirect-folder").create({"root": str(tmp_path)})
    with pytest.raises(CuboidmapsError, match=f"{q.query_id}.*{match}"):
        m.predict(q)


@pytest.mark.parametrize("case,match", [
    ("negative_exr", "negative values"),
    ("garbage_png", "not a readable PNG"),
])
def test_lighthouse_bad_files_name_the_file(tmp_path, queries, case, match):
    q = queries[0]
    if case == "negative_exr":
        img = np.ones((*ad.LIGHTHOUSE_SIZE, 3), np.float32)
        img[5, 5] = -0.5
        hdrio.write_rgb(tmp_path / f"{q.query_id}.exr", img)
    else:
        (tmp_path / f"{q.query_id}.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    m = mt.get("lighthouse").create({"root": str(tmp_path)})
    with pytest.raises(CuboidmapsError, match=f"{q.query_id}.*{match}"):
        m.read(q)


def _li_arrays():
    sg = np.zeros((ad.LI_CHANNELS, 4, 4), np.float32)
    sg[2] = 1.0
    sg[3 * ad.LI_LOBES] = 0.3
    sg[4 * ad.LI_LOBES:4 * ad.LI_LOBES + 3] = 0.2
    normal = np.zeros((8, 8, 3), np.float32)
    normal[..., 2] = 1.0
    return {"sg": sg, "normal": normal, "c_light": np.float32(1.0)}


@pytest.mark.parametrize("case,match", [
    ("garbage", "not a readable .npz"),
    ("normal_shape", "normal: wrong size"),
    ("sg_nan", "sg: non-finite values"),
    ("c_light_zero", "c_light: must be > 0"),
    ("zero_normal", "normal: zero normal at the query's pixel"),
    ("zero_axis", "sg: lobe 0 has weight but a zero axis"),
])
def test_li2020_bad_files_name_the_file_and_array(tmp_path, queries, case, match):
    q = queries[0]
    path = tmp_path / f"{q.query_id}.npz"
    a = _li_arrays()
    if case == "garbage":
        path.write_bytes(b"not an archive at all")  # numpy takes it for a pickle: ValueError
    else:
        if case == "normal_shape":
            a["normal"] = np.ones((8, 8), np.float32)
        elif case == "sg_nan":
            a["sg"][0, 0, 0] = np.nan
        elif case == "c_light_zero":
            a["c_light"] = np.float32(0.0)
        elif case == "zero_normal":
            a["normal"][:] = 0.0
        elif case == "zero_axis":
            a["sg"][:3 * ad.LI_LOBES] = 0.0  # lobe 0 keeps its weight, loses its axis
        np.savez(path, **a)
    m = mt.get("li2020").create({"root": str(tmp_path)})
    with pytest.raises(CuboidmapsError, match=match) as ei:
        m.predict(q)
    assert str(path) in str(ei.value)  # even the lobe error, raised without a path, names the file


def test_li2020_truncated_npz_names_the_file(tmp_path, queries):
    q = queries[0]
    path = tmp_path / f"{q.query_id}.npz"
    np.savez(path, **_li_arrays())
    path.write_bytes(path.read_bytes()[:200])  # a copy cut short
    with pytest.raises(CuboidmapsError, match="not a readable .npz"):
        mt.get("li2020").create({"root": str(tmp_path)}).predict(q)


def test_write_example_refuses_an_unknown_layout(tmp_path, queries):
    with pytest.raises(UsageError, match="name: no example layout"):
        ad.write_example("nope", queries[0], tmp_path / "ex")
    assert files_under(tmp_path / "ex") == []


# ---------------------------------------------------------------- predict / train commands
def _config(run, text):
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(text)
    return run


@pytest.mark.parametrize("config,code,needle", [
    ("{not json", 1, "config.json"),  # load_run: the JSON problem, naming the file
    ('{"x": 1}', 1, "config.json: method: expected the name of the method"),
    ('{"method": "cuboid-gt"}', 2, "RUN: cuboid-gt has no run folder to load"),
    ('{"method": "constant-ambient"}', 1, "no checkpoint in this run folder"),
])
def test_predict_refuses_a_bad_run_folder(tiny_pairs, tmp_path, capsys, config, code, needle):
    root, pairs = tiny_pairs
    run = _config(tmp_path / "run", config)
    run_cli(capsys, ["predict", run, root, "--pairs", pairs, "--out", tmp_path / "out"], code, needle)
    assert not (tmp_path / "out").exists()


def _run_with_edited_checkpoint(ambient_run, run, edit):
    """A copy of the trained run at `run` whose epoch-1 checkpoint dict went through edit(ck) -> ck."""
    shutil.copytree(ambient_run, run)
    ck_path = training.checkpoints(run)[1]
    torch.save(edit(torch.load(ck_path, weights_only=True)), ck_path)
    return ck_path


def _negative_mean(ck):
    ck["model"]["mean"] = torch.tensor([-1.0, 0.5, 0.5], dtype=torch.float64)
    return ck


@pytest.mark.parametrize("edit,needle", [
    (lambda ck: {"epoch": 1}, "{ck}: model: missing from the checkpoint"),
    (_negative_mean, "{run}: mean: not a radiance"),
])
def test_predict_refuses_a_damaged_checkpoint(ambient_run, tiny_pairs, tmp_path, capsys, edit, needle):
    root, pairs = tiny_pairs
    run = tmp_path / "run"
    ck_path = _run_with_edited_checkpoint(ambient_run, run, edit)
    run_cli(capsys, ["predict", run, root, "--pairs", pairs, "--out", tmp_path / "out"], 1,
            needle.format(ck=ck_path, run=run))
    assert not (tmp_path / "out").exists()


def test_predict_of_a_method_that_trains_is_a_usage_error(tiny_pairs, tmp_path, capsys):
    root, pairs = tiny_pairs
    run_cli(capsys, ["predict", "--method", "constant-ambient", root, "--pairs", pairs, "--out", tmp_path / "out"],
            2, "--method: constant-ambient trains")
    assert not (tmp_path / "out").exists()


def test_predict_with_no_queries_in_the_split(tiny_pairs, tmp_path, capsys):
    root, pairs = tiny_pairs
    out = tmp_path / "out"
    run_cli(capsys, ["predict", "--method", "cuboid-gt", root, "--pairs", pairs, "--out", out,
                     "--split", "nosuch"], 1, f"{pairs}: queries: no queries in split 'nosuch'")
    assert not out.exists()  # refused before anything is written


def _queries_table(tiny_pairs, tmp_path, change):
    root, pairs = tiny_pairs
    df = qs.make_queries(root, pairs, split="test")
    change(df)
    path = tmp_path / "q.parquet"
    df.to_parquet(path, index=False)
    return path


def _dup(df):
    df.loc[1, "query_id"] = df.loc[0, "query_id"]


def _other_home(df):
    df.loc[0, "home"] = "h_nowhere"


@pytest.mark.parametrize("change,code,needle", [
    (None, 2, "queries: no such queries table"),
    (_dup, 1, "query_id: duplicated"),
    (_other_home, 1, "pairs: query"),
])
def test_predict_refuses_bad_queries_tables(tiny_pairs, tmp_path, capsys, change, code, needle):
    root, pairs = tiny_pairs
    qpath = tmp_path / "missing.parquet" if change is None else _queries_table(tiny_pairs, tmp_path, change)
    err = run_cli(capsys, ["predict", "--method", "cuboid-gt", root, "--pairs", pairs, "--out", tmp_path / "out",
                           "--queries", qpath], code, needle)
    assert (str(qpath) if change is not _other_home else str(pairs / qs.PAIRS_PARQUET)) in err
    assert not (tmp_path / "out").exists()


def _pairs_copy(tiny_pairs, tmp_path, change):
    _, pairs = tiny_pairs
    df = pd.read_parquet(pairs / qs.PAIRS_PARQUET)
    df = change(df)
    out = tmp_path / "pairs"
    out.mkdir()
    df.to_parquet(out / qs.PAIRS_PARQUET, index=False)
    return out


@pytest.mark.parametrize("change,needle", [
    (lambda df: df.drop(columns=["crop_ldr"]), "columns: missing ['crop_ldr']"),
    (lambda df: df.assign(split="test"), "split: no training pairs"),
])
def test_train_refuses_bad_pairs_tables(tiny_pairs, tmp_path, capsys, change, needle):
    root, _ = tiny_pairs
    pairs = _pairs_copy(tiny_pairs, tmp_path, change)
    run_cli(capsys, ["train", root, "--method", "constant-ambient", "--pairs", pairs, "--out", tmp_path / "run"],
            1, f"{pairs / qs.PAIRS_PARQUET}: {needle}")
    assert not (tmp_path / "run").exists()


def _broken_config(run):
    _config(run, "{broken")


def _list_config(run):
    _config(run, "[1, 2]")


def _orphan_checkpoint(run):
    (run / training.CHECKPOINT_DIR).mkdir(parents=True)
    (run / training.CHECKPOINT_DIR / "epoch_0001.pt").write_bytes(b"x")


@pytest.mark.parametrize("prepare,options,needle", [
    (_broken_config, [], "config.json"),
    (_list_config, [], "config.json: expected a JSON object"),
    (_orphan_checkpoint, [], "config.json: run folder has checkpoints but no config.json"),
])
def test_train_refuses_a_bad_run_folder_or_epochs(tiny_pairs, tmp_path, capsys, prepare, options, needle):
    root, pairs = tiny_pairs
    run = tmp_path / "run"
    if prepare is not None:
        prepare(run)
    before = {p: (run / p).read_bytes() for p in files_under(run) if (run / p).is_file()}
    argv = ["train", root, "--method", "constant-ambient", "--pairs", pairs, "--out", run]
    for o in options:
        argv += ["--option", o]
    run_cli(capsys, argv, 1, needle)
    assert {p: (run / p).read_bytes() for p in files_under(run) if (run / p).is_file()} == before


def test_train_refuses_a_checkpoint_of_another_config(ambient_run, tiny_pairs, tmp_path, capsys):
    root, pairs = tiny_pairs
    run = tmp_path / "run"
    ck_path = _run_with_edited_checkpoint(ambient_run, run, lambda ck: {**ck, "config_digest": "0" * 16})
    run_cli(capsys, ["train", root, "--method", "constant-ambient", "--pairs", pairs, "--out", run,
                     "--option", "epochs=2", "--option", "progress=false"], 1,
            f"{ck_path}: config_digest: checkpoint of another config")
    assert sorted(training.checkpoints(run)) == [1]


def test_read_predictions_refuses_a_folder_without_index(tmp_path):
    with pytest.raises(UsageError, match="PRED: not a predictions folder"):
        bcli.read_predictions(tmp_path)


# ---------------------------------------------------------------- method interface
def test_train_of_a_method_that_does_not_train(tiny_pairs, tmp_path):
    # `cuboidmaps train` refuses it first (main_train#1); the class method is the public door
    root, pairs = tiny_pairs
    with pytest.raises(UsageError, match="--method: cuboid-gt does not train"):
        mt.get("cuboid-gt").train(root, pairs, tmp_path / "run", {})
    assert not (tmp_path / "run").exists()


def test_query_images_and_passageway_name_the_file(queries, tmp_path):
    q = queries[0]
    with pytest.raises(CuboidmapsError, match="crop_ldr: missing or not a readable PNG"):
        replace(q, pairs_dir=tmp_path).crop_ldr
    with pytest.raises(CuboidmapsError, match="home.json: passageways: no passageway 'nowhere'"):
        replace(q, pair={**q.pair, "passageway": "nowhere"}).passageway


@pytest.mark.parametrize("m,match", [
    (np.zeros((4, 8, 3), np.float32), r"expected a map of shape \(128, 256, 3\), got \(4, 8, 3\)"),
    ([[0.0]], r"expected a map of shape \(128, 256, 3\), got list"),
    (np.full((128, 256, 3), np.nan, np.float32), "98304 values not finite or negative"),
    (-np.ones((128, 256, 3), np.float32), "98304 values not finite or negative"),
])
def test_check_map_refuses_maps_off_the_declaration(m, match):
    info = mt.MethodInfo(inputs=("point",), trains=False)
    with pytest.raises(CuboidmapsError, match=f"method x: query q0: {match}"):
        mt.check_map(m, info, "x", "q0")


def test_make_queries_needs_one_spot_per_pair(tiny_pairs):
    root, pairs = tiny_pairs
    with pytest.raises(UsageError, match="--per-pair: must be >= 1, got 0"):
        qs.make_queries(root, pairs, per_pair=0)


# ---------------------------------------------------------------- references
@pytest.mark.parametrize("config,match", [
    ("{broken", "config.json"),
    ('{"method": "cuboid"}', "method: not a constant-ambient run"),
])
def test_constant_ambient_load_refuses_other_run_folders(tmp_path, config, match):
    # `cuboidmaps predict RUN` reads config.json and picks the class by its method first
    # (load_run#2, #3), so these two are reached by the class's own load
    run = _config(tmp_path / "run", config)
    with pytest.raises(CuboidmapsError, match=match):
        refs.ConstantAmbient.load(run)


def _synthetic_dataset(tiny_pairs, tmp_path):
    """A copy of the tiny dataset's dataset.json claiming `cuboidmaps synth` as its generator."""
    root, _ = tiny_pairs
    ds = tmp_path / "ds"
    ds.mkdir()
    meta = json.loads((root / "dataset.json").read_text())
    meta["source"] = "synthetic"
    meta["generator"] = {"name": "cuboidmaps synth"}
    (ds / "dataset.json").write_text(json.dumps(meta))
    return ds


def test_ground_truth_without_the_truth_renderer(tiny_pairs, queries, tmp_path, monkeypatch):
    q = replace(queries[0], dataset=_synthetic_dataset(tiny_pairs, tmp_path))
    monkeypatch.setitem(__import__("sys").modules, "cuboidmaps.datasets.synthetic.truth_renders", None)
    with pytest.raises(CuboidmapsError, match="ground-truth: the truth renderer is not available"):
        mt.get("ground-truth").create({}).prepare([q])


def test_ground_truth_when_the_renderer_returns_no_map(tiny_pairs, queries, tmp_path, monkeypatch):
    from cuboidmaps.datasets.synthetic import truth_renders

    q = replace(queries[0], dataset=_synthetic_dataset(tiny_pairs, tmp_path))
    monkeypatch.setattr(truth_renders, "true_envmaps", lambda *a, **k: {})
    with pytest.raises(CuboidmapsError, match=f"{q.query_id}: the truth renderer returned no map"):
        mt.get("ground-truth").create({"cache": str(tmp_path / "cache")}).predict(q)


# ---------------------------------------------------------------- training loop
def test_full_config_refuses_a_contradicting_seed_and_non_json():
    with pytest.raises(CuboidmapsError, match="seed: config says seed 1 but seed=0"):
        training.full_config({"seed": 1}, seed=0)
    with pytest.raises(CuboidmapsError, match="config: must be JSON-able"):
        training.full_config({"x": object()}, seed=0)


def test_read_config_refuses_broken_and_non_object_configs(tmp_path):
    with pytest.raises(CuboidmapsError, match="config.json"):
        training.read_config(_config(tmp_path / "a", "{broken"))
    with pytest.raises(CuboidmapsError, match="expected a JSON object"):
        training.read_config(_config(tmp_path / "b", "[]"))


def test_load_weights_of_a_missing_epoch_and_a_missing_checkpoint(ambient_run, tmp_path):
    model = torch.nn.Module()
    model.mean = torch.nn.Parameter(torch.zeros(3, dtype=torch.float64))
    with pytest.raises(CuboidmapsError, match="epoch: no checkpoint of epoch 5; have 1"):
        training.load_weights(ambient_run, model, epoch=5)
    # load_weights lists the files it reads; a path that is not there reaches read_checkpoint directly
    with pytest.raises(CuboidmapsError, match="epoch_0009.pt: checkpoint not found"):
        training.read_checkpoint(tmp_path / "epoch_0009.pt")
