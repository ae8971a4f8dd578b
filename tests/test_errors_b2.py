"""The errors of docs/errors.md (group B2: the cuboid model, the crop encoders, ni++, hdrio) that
no other test raised, each through the most user-facing path that reaches it: `cuboidmaps train`,
`predict` and `bench` where a command reaches the raise site (exit code, one line naming the file
and field, no traceback, no run or predictions folder left behind), else the public function.

Inputs are the session's analytic `tiny_pairs` (no Blender): its pairs and labels folders are
copied to tmp_path and damaged there; the dataset itself is only read."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from cuboidmaps import cli, hdrio
from cuboidmaps.errors import CuboidmapsError, UsageError


# ---------------------------------------------------------------- helpers
def copy_inputs(tiny_pairs, tmp_path: Path) -> tuple[Path, Path, Path]:
    """(dataset, pairs copy, labels copy): the copies may be damaged, the dataset is shared."""
    root, pairs = tiny_pairs
    pairs_copy = tmp_path / "pairs"
    labels_copy = tmp_path / "labels"
    shutil.copytree(pairs, pairs_copy)
    shutil.copytree(root / "derived" / "labels", labels_copy)
    return root, pairs_copy, labels_copy


def edit_pairs(pairs_dir: Path, edit) -> None:
    table = pd.read_parquet(pairs_dir / "pairs.parquet")
    table = edit(table)
    table.to_parquet(pairs_dir / "pairs.parquet")


def edit_bins(labels_dir: Path, edit) -> None:
    path = labels_dir / "bins.json"
    bins = json.loads(path.read_text())
    edit(bins)
    path.write_text(json.dumps(bins))


def run_cli(capsys, argv: list[str], code: int, *needles: str) -> str:
    """Runs the command; asserts its exit code and that stderr is one error line holding every
    needle (file and field), without a traceback. Returns the line."""
    capsys.readouterr()
    assert cli.main(argv) == code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def train_argv(root, pairs, labels, run, method="cuboid", *extra) -> list[str]:
    argv = ["train", str(root), "--method", method, "--out", str(run), "--pairs", str(pairs)]
    if labels is not None:
        argv += ["--labels", str(labels)]
    # the smallest, quickest cuboid model run: the errors come before any epoch
    if method == "cuboid":
        argv += ["--option", "input_size=64", "--option", "threads=1"]
    return argv + list(extra)


# ---------------------------------------------------------------- cuboid model: `cuboidmaps train`
def _drop_ambient(bins):
    del bins["parameters"]["ambient"]


def _fewer_ceiling_sizes(bins):
    p = bins["parameters"]["ceiling_light_size"]
    p["values"], p["classes"], p["overridden"] = p["values"][:2], p["classes"][:2], []


@pytest.mark.parametrize("edit,field", [
    (_drop_ambient, "parameters.ambient"),                           # load_label_space#1
    # a wall/ceiling class mismatch: labeling.bins.load_bins already refuses any parameter without
    # k values (same field), so load_label_space#2 behind it is never reached
    (_fewer_ceiling_sizes, "parameters.ceiling_light_size.values"),
], ids=["missing-parameter", "wall-ceiling-classes"])
def test_cuboid_train_refuses_bins(tiny_pairs, tmp_path, capsys, edit, field):
    root, pairs, labels = copy_inputs(tiny_pairs, tmp_path)
    edit_bins(labels, edit)
    run = tmp_path / "run"
    run_cli(capsys, train_argv(root, pairs, labels, run), 1, str(labels / "bins.json"), field)
    assert not run.exists()


def _drop_size(t):
    return t.drop(columns=["label_size_class"])


def _word_size(t):
    t["label_size_class"] = t["label_size_class"].astype(str)  # "0", "1": still read as classes
    t.loc[0, "label_size_class"] = "large"
    return t


def _no_size(t):
    t["label_size_class"] = t["label_size_class"].astype(float)
    t.loc[1, "label_size_class"] = np.nan
    return t


def test_cuboid_train_refuses_negative_hdr_crop(tiny_pairs, tmp_path, capsys):
    root, pairs, labels = copy_inputs(tiny_pairs, tmp_path)
    table = pd.read_parquet(pairs / "pairs.parquet")
    crop = pairs / table["crop_hdr"].iloc[0]
    rgb = hdrio.read_rgb(crop)
    rgb[3, 4, 1] = -1.0
    hdrio.write_rgb(crop, rgb)
    run = tmp_path / "run"
    run_cli(capsys, train_argv(root, pairs, labels, run, "cuboid", "--option", "input=hdr"), 1,
            str(crop), "crop_hdr", "negative radiance")  # read_crop#3
    assert not run.exists()


def _one_train_pair(t):
    t["split"] = "test"
    t.loc[0, "split"] = "train"
    return t


def _one_train_home(t):
    t["split"] = np.where(t["home"] == "h0000", "train", "test")
    return t


def _one_pair_per_home(t):
    t["split"] = "test"
    t.loc[[0, 2], "split"] = "train"  # h0000 and h0001: one pair each
    return t


@pytest.mark.parametrize("edit,field,needle", [
    (_drop_size, "label_size_class", "missing column"),                  # label_matrix#1
    (_word_size, "label_size_class", "is not a class index"),            # label_matrix#2
    (_no_size, "label_size_class", "no class"),                          # label_matrix#4
    (_one_train_pair, "split", "1 training pairs; need >= 2"),           # CuboidMethod.train#1
    (_one_train_home, "home", "validation needs 2"),                     # CuboidMethod.train#2
    (_one_pair_per_home, "split", "outside the validation homes"),      # CuboidMethod.train#3
], ids=["missing-column", "not-a-class", "no-class", "one-pair", "one-home", "nothing-left-to-fit"])
def test_cuboid_train_refuses_pairs(tiny_pairs, tmp_path, capsys, edit, field, needle):
    root, pairs, labels = copy_inputs(tiny_pairs, tmp_path)
    edit_pairs(pairs, edit)
    run = tmp_path / "run"
    run_cli(capsys, train_argv(root, pairs, labels, run), 1, str(pairs / "pairs.parquet"), f": {field}: ", needle)
    assert not run.exists()


def _missing(path: Path) -> None:
    pass


def _a_list(path: Path) -> None:
    torch.save([1, 2, 3], path)


def _foreign_dict(path: Path) -> None:
    torch.save({"conv1.weight": torch.zeros(1)}, path)


@pytest.mark.parametrize("make,needle", [
    (_missing, "file not found"),                 # load_trunk_weights#1
    (_a_list, "expected a state dict"),           # load_trunk_weights#3
    (_foreign_dict, "not a torchvision ResNet-18"),  # load_trunk_weights#4
], ids=["missing", "not-a-dict", "not-resnet18"])
def test_cuboid_train_refuses_weights(tiny_pairs, tmp_path, capsys, make, needle):
    root, pairs, labels = copy_inputs(tiny_pairs, tmp_path)
    weights = tmp_path / "trunk.pth"
    make(weights)
    run = tmp_path / "run"
    run_cli(capsys, train_argv(root, pairs, labels, run, "cuboid", "--weights", str(weights)), 1,
            str(weights), "--weights", needle)
    assert not run.exists()


@pytest.mark.parametrize("option", ["lr=0", "lr_gamma=-1", "flip=2"])
def test_cuboid_train_refuses_non_positive_numbers(tiny_pairs, tmp_path, capsys, option):
    root, pairs = tiny_pairs
    run = tmp_path / "run"
    name = option.split("=")[0]
    run_cli(capsys, train_argv(root, pairs, None, run, "cuboid", "--option", option), 2,
            f"--option {name}", "expected a positive number")  # check_options#2
    assert not run.exists()


# ---------------------------------------------------------------- loading runs: `cuboidmaps predict`
def write_run(run: Path, config) -> Path:
    run.mkdir(parents=True)
    (run / "config.json").write_text(config if isinstance(config, str) else json.dumps(config))
    return run / "config.json"


def _bins_of(tiny_pairs) -> dict:
    return json.loads((tiny_pairs[0] / "derived" / "labels" / "bins.json").read_text())


@pytest.mark.parametrize("config,field,needle", [
    (lambda bins: {"method": "cuboid", "bins": bins, "options": {}}, "classes",
     "not a cuboid model run"),                                                    # CuboidMethod.load#1
    (lambda bins: {"method": "cuboid", "classes": {}, "bins": {**bins, "format_version": 2}, "options": {}},
     "format_version", "expected 1, got 2"),                                       # CuboidMethod.load#2
    (lambda bins: {"method": "local-sh", "options": {}}, "radiance_scale",
     "missing from a local-sh run"),                                               # CropMethod.load#1
    (lambda bins: {"method": "ni++"}, "method", "not a ni++ run"),                 # NIPlusPlus.load#2
    (lambda bins: {"method": "ni++", "options": {"lr": 0}}, "options",
     "expected a positive number"),                                                # NIPlusPlus.load#3
], ids=["cuboid-no-classes", "cuboid-bad-bins", "local-sh-no-scale", "ni-no-options", "ni-bad-option"])
def test_predict_refuses_broken_run_config(tiny_pairs, tmp_path, capsys, config, field, needle):
    root, pairs = tiny_pairs
    cfg = write_run(tmp_path / "run", config(_bins_of(tiny_pairs)))
    out = tmp_path / "pred"
    run_cli(capsys, ["predict", str(tmp_path / "run"), str(root), "--pairs", str(pairs), "--out", str(out)], 1,
            str(cfg), field, needle)
    assert not out.exists()


def test_predict_refuses_a_cuboid_run_without_checkpoints(tiny_pairs, tmp_path, capsys):
    root, pairs = tiny_pairs
    write_run(tmp_path / "run", {"method": "cuboid", "classes": {"size": 3}, "bins": _bins_of(tiny_pairs),
                                 "options": {}})
    out = tmp_path / "pred"
    run_cli(capsys, ["predict", str(tmp_path / "run"), str(root), "--pairs", str(pairs), "--out", str(out)], 1,
            str(tmp_path / "run" / "checkpoints"), "no checkpoint")  # run_history#1
    assert not out.exists()


def test_ni_load_refuses_unreadable_config(tmp_path):
    """NIPlusPlus.load#1: the CLI's load_run reads config.json first (and refuses a broken one
    itself), so the method's own check is reached by loading directly."""
    from cuboidmaps.baselines.ni.method import NIPlusPlus

    cfg = write_run(tmp_path / "run", "{not json")
    with pytest.raises(CuboidmapsError) as e:
        NIPlusPlus.load(tmp_path / "run")
    assert str(cfg) in str(e.value)


# ---------------------------------------------------------------- crop encoders and ni++: `train`
def _no_train_split(t):
    t["split"] = "test"
    return t


@pytest.mark.parametrize("method,needle", [
    ("local-sh", "no training pairs (split == 'train')"),  # load_training_set#1
    ("ni++", "no training pairs"),                          # NIPlusPlus.train#1
])
def test_train_refuses_no_training_pairs(tiny_pairs, tmp_path, capsys, method, needle):
    root, pairs, _ = copy_inputs(tiny_pairs, tmp_path)
    edit_pairs(pairs, _no_train_split)
    run = tmp_path / "run"
    run_cli(capsys, train_argv(root, pairs, None, run, method), 1, str(pairs / "pairs.parquet"), "split", needle)
    assert not run.exists()


@pytest.mark.parametrize("method,option,field,needle", [
    ("local-sh", "epochs=0", "--option epochs", "expected an integer >= 1"),        # CropMethod.options#3
    ("ni++", "batch_size=0", "--option batch_size", "expected an integer >= 1"),  # ni check_options#2
    ("ni++", "hole_weight=-1", "--option hole_weight", "expected a positive number"),  # ni check_options#3
    ("ni++", "channels=[4,0]", "--option channels", "expected a list of positive integers"),  # #4
    ("ni++", "channels=[]", "--option channels", "expected a list of positive integers"),
])
def test_train_refuses_bad_options(tiny_pairs, tmp_path, capsys, method, option, field, needle):
    root, pairs = tiny_pairs
    run = tmp_path / "run"
    run_cli(capsys, train_argv(root, pairs, None, run, method, "--option", option), 2, field, needle)
    assert not run.exists()


def test_crop_method_refuses_a_non_integer_seed():
    """CropMethod.options#4: the CLI always passes its own integer --seed, so only a caller of
    the method's API can hand it another."""
    from cuboidmaps.baselines.sh.method import LocalSH

    with pytest.raises(UsageError, match="expected an integer, got 'one'") as e:
        LocalSH.options({"seed": "one"})
    assert e.value.field == "--seed"


def test_heldout_scores_refuses_an_empty_split(tiny_pairs):
    from cuboidmaps.baselines.encoders import heldout_scores

    root, pairs = tiny_pairs
    with pytest.raises(CuboidmapsError, match="no pairs of split 'validation'") as e:
        heldout_scores(lambda q: None, root, pairs, split="validation", scale=1000.0)
    assert e.value.field == "split"


def test_ni_file_digest_refuses_a_missing_pairs_table(tmp_path):
    """ni.method:_file_digest#1: train reads pairs.parquet (queries.read_pairs refuses a missing
    one) before it digests the file, so only a direct call reaches this guard."""
    from cuboidmaps.baselines.ni.method import _file_digest

    with pytest.raises(UsageError, match="no pairs.parquet here") as e:
        _file_digest(tmp_path / "pairs.parquet")
    assert e.value.field == "pairs"


# ---------------------------------------------------------------- benches
def test_train_sweep_needs_a_dataset(capsys):
    run_cli(capsys, ["bench", "train-sweep"], 2, "--dataset", "train-sweep needs a dataset")  # run_sweep#1


def test_warp_bench_refuses_no_pairs(tiny_pairs, tmp_path, capsys):
    root, pairs, _ = copy_inputs(tiny_pairs, tmp_path)
    edit_pairs(pairs, lambda t: t.assign(split="unused"))
    run_cli(capsys, ["bench", "warp", "--dataset", str(root), "--pairs", str(pairs)], 2,
            str(pairs), "pairs", "no pairs to warp")  # ni.bench:run#2


# ---------------------------------------------------------------- hdrio
def test_read_exr_reports_an_unreadable_file(tmp_path, monkeypatch):
    """read_exr#2: a file that exists but cannot be opened (tests run as root here, so a mode
    of 000 would still open: the open is made to fail as a permission error would)."""
    p = tmp_path / "a.exr"
    hdrio.write_rgb(p, np.ones((4, 8, 3), np.float32))

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(p))

    monkeypatch.setattr(hdrio, "open", denied, raising=False)
    with pytest.raises(hdrio.ExrError, match=r"cannot be read \(Permission denied\)") as e:
        hdrio.read_exr(p)
    assert e.value.path == str(p) or Path(e.value.path) == p


def test_read_exr_reports_a_part_without_pixels(tmp_path, monkeypatch):
    """read_exr#4: the binding hands back None pixels for a channel it could not decode; with
    this OpenEXR build a damaged part is dropped whole instead, so the binding's part is stood in."""
    import OpenEXR

    p = tmp_path / "a.exr"
    hdrio.write_rgb(p, np.ones((4, 8, 3), np.float32))

    class Channel:
        pixels = None

    class Part:
        channels = {"RGB": Channel()}

        def name(self):
            return ""

    class File:
        def __init__(self, path, header_only=False):
            self.parts = [Part()]

    monkeypatch.setattr(OpenEXR, "File", File)
    with pytest.raises(hdrio.ExrError, match="has no pixel data") as e:
        hdrio.read_exr(p)
    assert e.value.field == "part 0 channel RGB"


def test_read_exr_reports_a_header_that_cannot_be_decoded(tmp_path):
    p = tmp_path / "a.exr"
    hdrio.write_rgb(p, np.ones((16, 16, 3), np.float32))
    p.write_bytes(p.read_bytes()[:40])  # the magic number and half a header
    with pytest.raises(hdrio.ExrError, match="cannot be decoded"):  # read_exr#5
        hdrio.read_exr(p)


def test_readers_refuse_the_wrong_channels(tmp_path):
    grey = tmp_path / "grey.exr"
    hdrio.write_exr(grey, {"RGB": np.ones((4, 8), np.float32)})  # one channel under the colour name
    with pytest.raises(hdrio.ExrError, match=r"expected \(H, W, 3 or 4\) colour data") as e:  # read_rgb#2
        hdrio.read_rgb(grey)
    assert e.value.field == "RGB"
    z3 = tmp_path / "z3.exr"
    hdrio.write_exr(z3, {"Z": np.ones((4, 8, 3), np.float32)})
    with pytest.raises(hdrio.ExrError, match=r"expected \(H, W\) depth, got shape \(4, 8, 3\)") as e:  # read_depth#2
        hdrio.read_depth(z3)
    assert e.value.field == "Z"
    rgb = tmp_path / "rgb.exr"
    hdrio.write_rgb(rgb, np.ones((4, 8, 3), np.float32))
    with pytest.raises(hdrio.ExrError, match="expected a Z") as e:  # read_depth#1
        hdrio.read_depth(rgb)
    assert e.value.field == "channels"
    with pytest.raises(hdrio.ExrError, match="expected a channel named 'IndexOB'") as e:  # read_channel#1
        hdrio.read_channel(rgb, "IndexOB")
    assert e.value.field == "channels"


def test_write_exr_reports_what_the_binding_refuses_and_leaves_nothing(tmp_path):
    p = tmp_path / "a.exr"
    with pytest.raises(hdrio.ExrError, match="cannot be written: .*channel name"):  # write_exr#2
        hdrio.write_exr(p, {"": np.ones((4, 8), np.float32)})
    assert list(tmp_path.iterdir()) == []
