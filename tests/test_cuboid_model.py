"""The cuboid model (baselines/cuboid): same bytes, resume, refusals, scorer with known answers,
flip, bad input, prediction placed at the anchor. Tiny images (64 px), 1-2 epochs."""
import json
import shutil

import numpy as np
import pandas as pd
import pytest
import torch

from cuboidmaps import cli
from cuboidmaps.baselines import method as mt
from cuboidmaps.baselines import queries as qs
from cuboidmaps.baselines import training
from cuboidmaps.baselines.cuboid import data, report
from cuboidmaps.baselines.cuboid import model as net
from cuboidmaps.baselines.cuboid.method import (CuboidMethod, HeadPredictor, best_epoch, check_options, classes_dict,
                                                kept_epochs, make_optimizer, predict_dataset, select_heads)
from cuboidmaps.cuboidmap import CuboidMap
from cuboidmaps.labeling.classes_to_cuboid import cuboid_from_classes
from cuboidmaps.errors import CuboidmapsError, UsageError

#: keep_checkpoints=all: the tests below compare every epoch's weights (pruning: test_keep_selected...)
FAST = {"epochs": 1, "input_size": 64, "progress": False, "figures": False, "keep_checkpoints": "all"}


def _weights(run_dir, epoch=None):
    done = training.checkpoints(run_dir)
    ck = torch.load(done[epoch or max(done)], weights_only=True)
    return b"".join(v.numpy().tobytes() for v in ck["model"].values())


@pytest.fixture(scope="module")
def runs(tiny_pairs, tmp_path_factory):
    """Run b (1 epoch, then resumed to 2) and c (2 epochs straight), both seed 0."""
    root, pairs = tiny_pairs
    base = tmp_path_factory.mktemp("cuboid_runs")
    res = {"b1": CuboidMethod.train(root, pairs, base / "b", FAST)}
    torch.rand(10)  # the global RNG moved on: a run must not depend on it
    res["b"] = CuboidMethod.train(root, pairs, base / "b", {**FAST, "epochs": 2})
    res["c"] = CuboidMethod.train(root, pairs, base / "c", {**FAST, "epochs": 2, "figures": True})
    return base, res


def test_same_seed_same_weight_bytes_and_resume_equals_straight(runs):
    base, res = runs
    assert _weights(base / "b", 1) == _weights(base / "c", 1)  # two runs, same seed: same bytes
    assert _weights(base / "b") == _weights(base / "c")  # resumed after epoch 1 = straight
    assert _weights(base / "b", 1) != _weights(base / "c")
    for key in ("mean_accuracy", "majority_mean_accuracy", "easy_mean_accuracy", "hard_mean_accuracy", "epochs",
                "train_seconds", "table"):
        assert key in res["c"]
    assert res["c"]["epochs"] == 2 and res["b"]["epochs"] == 2
    ck = torch.load(training.checkpoints(base / "c")[2], weights_only=True)
    assert {"model", "optimizer", "scheduler", "rng", "generator"} <= set(ck)
    cfg = json.loads((base / "c" / "config.json").read_text())
    assert cfg["method"] == "cuboid" and cfg["options"]["input_size"] == 64 and cfg["options"]["batch_size"] == 20
    assert cfg["options"]["lr"] == 2e-4 and cfg["options"]["lr_step"] == 15 and cfg["bins"]["k"] == 3
    assert cfg["dataset"]["digest"] and cfg["code_version"]


def test_eval_outputs(runs):
    base, res = runs
    md = (base / "c" / "eval" / "table_4_1.md").read_text()
    assert "Presence of Light" in md and "(majority class)" in md and "## easy" in md and "## hard" in md
    wide = pd.read_csv(base / "c" / "eval" / "table_4_1.csv")
    assert set(wide["subset"]) == {"all", "easy", "hard"} and set(wide["method"]) == {"model", "majority"}
    for name in ("confusion_light.png", "confusion_ambient.png", "distribution_ambient.png"):
        assert (base / "c" / "eval" / name).stat().st_size > 1000
    cuboids = sorted((base / "c" / "eval" / "cuboids").glob("*.json"))
    assert len(cuboids) == res["c"]["test_pairs"] == 2
    CuboidMap.load(cuboids[0])


def test_other_config_refused_naming_keys(runs, tiny_pairs):
    base, _ = runs
    root, pairs = tiny_pairs
    before = (base / "b" / "config.json").read_bytes()
    with pytest.raises(CuboidmapsError) as e:
        CuboidMethod.train(root, pairs, base / "b", {**FAST, "epochs": 2, "input_size": 96, "flip": 0.0})
    assert "options.input_size" in str(e.value) and "options.flip" in str(e.value)
    assert (base / "b" / "config.json").read_bytes() == before


def test_truncated_checkpoint_named(runs, tiny_pairs, tmp_path):
    base, _ = runs
    root, pairs = tiny_pairs
    run = tmp_path / "run"
    shutil.copytree(base / "b", run)
    ck = training.checkpoint_path(run, 2)
    ck.write_bytes(ck.read_bytes()[:1000])
    with pytest.raises(CuboidmapsError) as e:
        CuboidMethod.train(root, pairs, run, {**FAST, "epochs": 3})
    assert str(ck) in str(e.value)
    with pytest.raises(CuboidmapsError, match="truncated"):
        CuboidMethod.load(run)
    assert cli.main(["predict", str(run), str(root), "--out", str(tmp_path / "pred")]) == 1


def _copy_pairs(tiny_pairs, tmp_path):
    root, pairs = tiny_pairs
    dst = tmp_path / "pairs"
    shutil.copytree(pairs, dst)
    return root, dst


def test_corrupt_crop_named_and_nothing_written(tiny_pairs, tmp_path):
    root, pairs = _copy_pairs(tiny_pairs, tmp_path)
    table = pd.read_parquet(pairs / "pairs.parquet")
    crop = pairs / table[table.split == "train"].iloc[0]["crop_ldr"]
    crop.write_bytes(b"not a png")
    with pytest.raises(CuboidmapsError) as e:
        CuboidMethod.train(root, pairs, tmp_path / "run", {**FAST, "labels": str(root / "derived" / "labels")})
    assert str(crop) in str(e.value) and "crop_ldr" in str(e.value)
    assert not (tmp_path / "run").exists()
    crop.unlink()
    assert cli.main(["train", str(root), "--method", "cuboid", "--pairs", str(pairs), "--out", str(tmp_path / "r2"),
                     "--option", "input_size=64", "--epochs", "1"]) == 1
    assert not (tmp_path / "r2").exists()


def test_class_outside_bins_named(tiny_pairs, tmp_path, capsys):
    root, pairs = _copy_pairs(tiny_pairs, tmp_path)
    table = pd.read_parquet(pairs / "pairs.parquet")
    table.loc[table.index[3], "label_left_ambient_class"] = 7
    table.to_parquet(pairs / "pairs.parquet", index=False)
    code = cli.main(["train", str(root), "--method", "cuboid", "--pairs", str(pairs), "--out", str(tmp_path / "run"),
                     "--option", "input_size=64", "--epochs", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1
    assert "pairs.parquet" in err[0] and "label_left_ambient_class" in err[0] and "outside the bins" in err[0]
    assert not (tmp_path / "run").exists()


def test_no_pairs_and_bad_options_are_usage_errors(tiny_pairs, tmp_path):
    root, _ = tiny_pairs
    with pytest.raises(UsageError, match="pairs.parquet"):
        CuboidMethod.train(root, tmp_path, tmp_path / "run", FAST)
    with pytest.raises(UsageError, match="did you mean input_size"):
        check_options({"input_sise": 64})
    with pytest.raises(UsageError, match="input"):
        check_options({"input": "raw"})
    with pytest.raises(UsageError, match="input_size"):
        check_options({"input_size": 32})
    assert cli.main(["train", str(root), "--method", "cuboid", "--out", str(tmp_path / "run"),
                     "--option", "bogus=1"]) == 2
    assert not (tmp_path / "run").exists()


def test_scorer_known_accuracies_and_majority():
    n = len(data.TASKS)
    true = np.zeros((4, n), dtype=np.int64)
    pred = np.zeros((4, n), dtype=np.int64)
    size = data.task_index("size", "size")
    pred[:, size] = [0, 0, 1, 2]                      # 2 of 4 right
    amb = data.task_index("ambient", "floor")
    true[:, amb] = [2, 2, 1, 0]
    pred[:, amb] = [2, 2, 1, 1]                       # 3 of 4
    st = data.task_index("strength", "ceiling")
    true[:, st] = [-1, -1, 1, 2]                      # lit only in the last two pairs
    pred[:, st] = [1, 1, 1, 0]                        # 1 of 2 (the unlit pairs do not count)
    acc = report.accuracies(pred, true)
    assert acc[("size", "size")] == (2, 4)
    assert acc[("ambient", "floor")] == (3, 4)
    assert acc[("strength", "ceiling")] == (1, 2)
    assert acc[("ambient", "front")] == (4, 4)
    others = [c / k for key, (c, k) in acc.items() if key not in {("size", "size"), ("ambient", "floor"),
                                                                  ("strength", "ceiling")}]
    assert report.mean_accuracy(acc) == pytest.approx((0.5 + 0.75 + 0.5 + sum(others)) / n)
    rows = {r["parameter"]: r for r in report.table_rows(acc)}
    assert rows["Cuboid Size"]["size"] == 50.0 and rows["Ambient"]["floor"] == 75.0
    assert rows["Light Strength"]["ceiling"] == 50.0 and rows["Presence of Light"]["floor"] is None
    space = data.LabelSpace(classes={"size": 3, "ambient": 3, "light": 2, "strength": 3, "light_size": 3},
                            bins=None, bins_json={}, path="")
    train = np.zeros((5, n), dtype=np.int64)
    train[:, amb] = [1, 1, 2, 2, 0]                   # tie 1 / 2: the lower class
    train[:, st] = [-1, -1, -1, 2, 2]                 # unlabelled entries do not vote
    maj = data.majority_classes(train, space)
    assert maj[amb] == 1 and maj[st] == 2
    sc = report.score(pred, maj, true, ["easy", "hard", "hard", "easy"])
    assert sc["easy"]["n"] == 2 and sc["hard"]["n"] == 2
    assert sc["all"]["majority"][("strength", "ceiling")] == (1, 2)  # majority 2 matches the last pair
    assert sc["easy"]["model"][("size", "size")] == (1, 2)


def test_flip_swaps_left_and_right():
    n = len(data.TASKS)
    labels = torch.arange(n).repeat(2, 1)
    img = torch.arange(2 * 3 * 4 * 4, dtype=torch.uint8).view(2, 3, 4, 4)
    fi, fl = data.flip_batch(img, labels, torch.tensor([True, False]))
    assert torch.equal(fi[0], torch.flip(img[0], dims=[2])) and torch.equal(fi[1], img[1])
    for prm in ("ambient", "light", "strength", "light_size"):
        left, right = data.task_index(prm, "left"), data.task_index(prm, "right")
        assert fl[0, left] == labels[0, right] and fl[0, right] == labels[0, left]
        front = data.task_index(prm, "front")
        assert fl[0, front] == labels[0, front]
    assert torch.equal(fl[1], labels[1])


def test_loss_masks_unlit_faces():
    torch.manual_seed(0)
    model = net.CuboidNet({"size": 3, "ambient": 3, "light": 2, "strength": 3, "light_size": 3}).eval()
    out = model(torch.randn(2, 3, 64, 64))
    y = torch.zeros(2, len(data.TASKS), dtype=torch.long)
    st = data.task_index("strength", "front")
    y[:, st] = -1
    base = net.loss(out, y)
    out2 = {k: v.clone() for k, v in out.items()}
    out2["strength"][:, 0] += torch.tensor([5.0, -3.0, 1.0])  # the masked head's logits do not matter
    assert torch.equal(net.loss(out2, y), base)
    y[0, st] = 2
    assert not torch.equal(net.loss(out2, y), base)


def test_torchvision_checkpoint_loads_into_trunk(tmp_path):
    from torchvision.models import resnet18
    torch.manual_seed(1)
    ref = resnet18(weights=None)
    torch.save(ref.state_dict(), tmp_path / "r18.pth")
    model = net.build_model({"size": 3, "ambient": 3, "light": 2, "strength": 3, "light_size": 3},
                            str(tmp_path / "r18.pth"))
    assert torch.equal(model.trunk.conv1.weight, ref.conv1.weight)
    (tmp_path / "bad.pth").write_bytes(b"junk")
    with pytest.raises(CuboidmapsError, match="--weights"):
        net.load_trunk_weights(model, tmp_path / "bad.pth")


def test_predict_places_cuboid_at_anchor(runs, tiny_pairs, tmp_path):
    base, _ = runs
    root, pairs = tiny_pairs
    method = mt.get("cuboid").load(base / "c")
    queries = qs.to_query_objects(qs.make_queries(root, pairs, split="test", per_pair=1), root, pairs)
    q = queries[0]
    m = mt.check_map(method.predict(q), CuboidMethod.info, "cuboid", q.query_id)
    assert m.shape == (128, 256, 3)
    cm = CuboidMap.from_json(method.representation(q))
    local = cm.to_local(q.anchor)
    half = np.asarray(cm.size) / 2
    assert local[1] == pytest.approx(-half[1]) and local[2] == pytest.approx(-half[2]) and abs(local[0]) < 1e-9
    pred = method.pair_prediction(q)
    assert cm.size == cuboid_from_classes(classes_dict(pred), view_dir=(1, 0), centre=(0, 0, 0),
                                          bins=method.bins).size


def test_demo_stages_train_and_predict(tiny_pairs, tmp_path, monkeypatch):
    from types import SimpleNamespace

    from cuboidmaps.baselines.cuboid import demo_stage
    root, pairs = tiny_pairs
    out = tmp_path / "demo"
    out.mkdir()
    (out / "dataset").symlink_to(root)
    (out / "pairs").symlink_to(pairs)
    (out / "labels").symlink_to(root / "derived" / "labels")
    monkeypatch.setattr(mt, "REGISTRY", {"cuboid": mt.REGISTRY["cuboid"],
                                         "source-panorama": mt.REGISTRY["source-panorama"]})
    ctx = SimpleNamespace(out=out, dataset=out / "dataset", seed=0, preset="tiny", workers=1, results={})
    tr = demo_stage.train_stage(ctx)
    assert tr["runs"] == {"cuboid": "train/cuboid"} and tr["cuboid"]["epochs"] == 1
    assert "train/cuboid/eval/table_4_1.md" in tr["files"] and "errors" not in tr
    ctx.results["train"] = tr
    pr = demo_stage.predict_stage(ctx)
    assert set(pr["predictions"]) == {"cuboid", "source-panorama"} and "errors" not in pr
    assert pr["seconds_per_query"]["cuboid"] > 0 and (out / pr["queries"]).is_file()
    assert pr["files"] == ["predict/maps.png"]
    idx = pd.read_parquet(out / "predict" / "cuboid" / "predictions.parquet")
    assert (idx["status"] == "ok").all() and (idx["representation"] != "").all()


def test_pareto_front_known_points():
    from cuboidmaps.baselines.cuboid.bench import pareto
    pts = [(10.0, 0.5), (20.0, 0.6), (30.0, 0.55), (5.0, 0.4), (20.0, 0.6), (40.0, 0.7)]
    # (30, 0.55) is beaten by (20, 0.6); equal points do not dominate each other
    assert pareto(pts) == [True, True, False, True, True, True]


def test_hdr_and_ldr_crops_read_at_input_size(tiny_pairs):
    _, pairs = tiny_pairs
    row = pd.read_parquet(pairs / "pairs.parquet").iloc[0]
    ldr = data.read_crop(pairs, row["crop_ldr"], "ldr", 64)
    hdr = data.read_crop(pairs, row["crop_hdr"], "hdr", 64)
    assert ldr.shape == hdr.shape == (3, 64, 64) and ldr.dtype == np.uint8 and hdr.dtype == np.float32
    assert np.isfinite(hdr).all() and hdr.min() >= 0 and hdr.max() > 0
    with pytest.raises(CuboidmapsError, match="crop_hdr"):
        data.read_crop(pairs, "crops/none.exr", "hdr", 64)


# ---------------------------------------------------------------- prior init and validation choice
def test_prior_init_untrained_model_predicts_the_majority_classes(tiny_pairs):
    root, pairs = tiny_pairs
    space = data.load_label_space(root / "derived" / "labels")
    train = data.PairsDataset(pairs, space, split="train", size=64)
    every = data.PairsDataset(pairs, space, split=None, size=64)
    torch.manual_seed(0)
    model = net.build_model(space)
    prior = data.log_prior(train.labels, space)
    net.init_heads_to_prior(model, prior)
    majority = data.majority_classes(train.labels, space)
    pred = predict_dataset(model, every)
    assert pred.shape == (len(every), len(data.TASKS)) and (pred == majority[None]).all()
    # add-one smoothing, known answer: size classes of the training pairs
    y = train.labels[:, data.task_index("size", "size")].numpy()
    counts = np.bincount(y, minlength=3)
    assert np.allclose(prior[0], np.log((counts + 1) / (len(y) + 3)))
    assert np.allclose(model.size.bias.detach().numpy(), prior[0]) and not model.size.weight.any()
    # the light head is (5 faces x 2): the ceiling's slice holds the ceiling task's prior
    j = data.task_index("light", "ceiling")
    c = data.LIGHT_FACES.index("ceiling")
    assert np.allclose(model.light.bias.detach().numpy()[2 * c:2 * c + 2], prior[j])


def test_best_epoch_known_answers():
    h = [{"epoch": 1, "val_mean_accuracy": 0.5}, {"epoch": 2, "val_mean_accuracy": 0.7},
         {"epoch": 3, "val_mean_accuracy": 0.7}, {"epoch": 4, "val_mean_accuracy": None}]
    assert best_epoch(h) == 2  # ties: the earliest
    assert best_epoch([{"epoch": 1}, {"epoch": 2}]) == 2  # no validation: the last epoch


def test_validation_homes_seeded_by_home_never_all():
    homes = [f"home_{i:02d}" for i in range(7) for _ in range(3)]
    a = data.validation_homes(homes, 0.15, seed=0)
    assert a == data.validation_homes(list(reversed(homes)), 0.15, seed=0) and len(a) == 1
    assert {tuple(data.validation_homes(homes, 0.15, seed=s)) for s in range(8)} != {tuple(a)}
    assert len(data.validation_homes(homes, 0.5, seed=0)) == 4
    assert data.validation_homes(homes, 0.0, seed=0) == [] and len(data.validation_homes(homes[:6], 0.9, 0)) == 1
    with pytest.raises(UsageError, match="val_fraction"):
        check_options({"val_fraction": 1.0})
    with pytest.raises(UsageError, match="prior_init"):
        check_options({"prior_init": "yes"})


def test_chosen_epoch_is_the_validation_argmax_and_load_uses_it(runs):
    base, res = runs
    run = base / "c"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["options"]["prior_init"] is True and cfg["options"]["val_fraction"] == 0.15
    assert len(cfg["val_homes"]) == 1 and cfg["fit_pairs"] + cfg["val_pairs"] == cfg["train_pairs"]
    hist = training.read_checkpoint(training.checkpoints(run)[2])["history"]
    val = [h["val_mean_accuracy"] for h in hist]
    assert all(v is not None for v in val)
    assert res["c"]["best_epoch"] == 1 + int(np.argmax(val)) and res["c"]["selected_by"] == "per-task val accuracy"
    sel = json.loads((run / "selection.json").read_text())
    assert sel["best_epoch"] == res["c"]["best_epoch"] and [e["val_mean_accuracy"] for e in sel["per_epoch"]] == val
    # load() and the test table use the selected heads' epochs' weights, not the last
    loaded = CuboidMethod.load(run)
    heads = [sel["head_epochs"][f"{p}.{f}"] for p, f in data.TASKS]
    assert loaded.predictor.head_epochs == heads == select_heads(hist, "per_task", True)["head_epochs"]
    assert set(loaded.predictor.models) == {e for e in heads if e > 0}
    for e, m in loaded.predictor.models.items():
        ck = training.read_checkpoint(training.checkpoints(run)[e])
        assert all(torch.equal(v, ck["model"][k]) for k, v in m.state_dict().items())
    assert loaded.predictor.constants.tolist() == cfg["train_majority"]


def test_test_labels_never_read_for_the_choice(runs, tiny_pairs, tmp_path):
    """Corrupting every test label changes nothing that is chosen: same validation figures,
    same best epoch, same weights."""
    base, res = runs
    root, pairs = tiny_pairs
    bad = tmp_path / "pairs"
    shutil.copytree(pairs, bad)
    table = pd.read_parquet(bad / qs.PAIRS_PARQUET)
    test = table["split"] == "test"
    assert test.any()
    for col in [c for c in table if c.endswith("ambient_class")] + ["label_size_class"]:
        table.loc[test, col] = (table.loc[test, col] + 1) % 3
    table.to_parquet(bad / qs.PAIRS_PARQUET)
    got = CuboidMethod.train(root, bad, tmp_path / "run", {**FAST, "epochs": 2})
    assert got["table"] and got["best_epoch"] == res["c"]["best_epoch"]
    assert (json.loads((tmp_path / "run" / "selection.json").read_text())["head_epochs"]
            == json.loads((base / "c" / "selection.json").read_text())["head_epochs"])
    h_bad = training.read_checkpoint(training.checkpoints(tmp_path / "run")[2])["history"]
    h_ok = training.read_checkpoint(training.checkpoints(base / "c")[2])["history"]
    assert [h["val_mean_accuracy"] for h in h_bad] == [h["val_mean_accuracy"] for h in h_ok]
    assert _weights(tmp_path / "run", got["best_epoch"]) == _weights(base / "c", got["best_epoch"])


# ---------------------------------------------------------------- per-head selection, pruning, recipe options
def _hist(correct, labelled, majority):
    """A history from per-epoch val_correct lists (epochs 1..)."""
    return [{"epoch": e + 1, "val_correct": c, "val_labelled": labelled, "val_majority_correct": majority,
             "val_mean_accuracy": float(np.mean([a / n for a, n in zip(c, labelled) if n]))}
            for e, c in enumerate(correct)]


def test_select_heads_known_answers():
    n = len(data.TASKS)
    labelled = [10] * n
    labelled[5] = 0                                  # a task no validation pair labels
    majority = [6] * n
    c1, c2, c3 = [6] * n, [6] * n, [6] * n           # every epoch ties the prior: the prior
    c1[0], c2[0], c3[0] = 7, 9, 9                     # task 0: epoch 2 (ties: the earliest)
    c1[1], c2[1], c3[1] = 5, 5, 8                     # task 1: epoch 3
    c1[2], c2[2], c3[2] = 4, 5, 5                     # task 2: worse than the prior: the prior
    h = _hist([c1, c2, c3], labelled, majority)
    sel = select_heads(h, "per_task", prior_heads=True)
    want = [0] * n
    want[0], want[1] = 2, 3
    assert sel["head_epochs"] == want and sel["best_epoch"] == 3
    accs = [a / 10 for j, a in enumerate([9, 8] + [6] * (n - 2)) if j != 5]
    assert sel["val_mean_accuracy"] == pytest.approx(np.mean(accs))
    # without prior heads epoch 0 does not compete: ties go to epoch 1, the unlabelled task to best_epoch
    sel = select_heads(h, "per_task", prior_heads=False)
    assert sel["head_epochs"][:3] == [2, 3, 2] and sel["head_epochs"][5] == 3 and sel["head_epochs"][4] == 1
    assert select_heads(h, "mean", True)["head_epochs"] == [3] * n
    assert select_heads([{"epoch": 1}, {"epoch": 2}], "per_task", True)["head_epochs"] == [2] * n  # no validation
    assert kept_epochs(h, "per_task", True) == {2, 3}


def test_pruning_as_training_goes_equals_pruning_at_the_end():
    """An epoch kept_epochs drops after some epoch is never kept again (what keep_checkpoints=selected needs)."""
    rng = np.random.default_rng(0)
    n = len(data.TASKS)
    for _ in range(50):
        labelled = list(rng.integers(0, 4, n))
        correct = [[int(rng.integers(0, k + 1)) for k in labelled] for _e in range(8)]
        h = _hist(correct, labelled, [int(rng.integers(0, k + 1)) for k in labelled])
        alive = set()
        for e in range(1, 9):
            alive = (alive | {e}) & (kept_epochs(h[:e], "per_task", True) | {e})
        assert kept_epochs(h, "per_task", True) <= alive


def test_keep_selected_checkpoints_resume_exact(runs, tiny_pairs, tmp_path):
    """keep_checkpoints=selected, 1 epoch then resumed to 2: the same weights and figures as run c
    (every checkpoint kept, 2 epochs straight), and only the last and the selected epochs kept."""
    base, res = runs
    root, pairs = tiny_pairs
    opts = {**FAST, "keep_checkpoints": "selected"}
    CuboidMethod.train(root, pairs, tmp_path / "r", {**opts, "epochs": 1})
    resumed = CuboidMethod.train(root, pairs, tmp_path / "r", {**opts, "epochs": 2})
    hist = training.read_checkpoint(training.checkpoints(base / "c")[2])["history"]
    assert set(training.checkpoints(tmp_path / "r")) == kept_epochs(hist, "per_task", True) | {2}
    assert _weights(tmp_path / "r") == _weights(base / "c")
    assert resumed["mean_accuracy"] == res["c"]["mean_accuracy"] and resumed["head_epochs"] == res["c"]["head_epochs"]
    CuboidMethod.load(tmp_path / "r")  # every selected epoch's weights are still there


def test_head_predictor_combines_epochs_and_constants():
    classes = {"size": 3, "ambient": 3, "light": 2, "strength": 3, "light_size": 3}
    n = len(data.TASKS)

    def constant_model(cls):  # predicts class cls for every head and image
        m = net.CuboidNet(classes)
        prior = [np.where(np.arange(2 if p == "light" else 3) == min(cls, 1 if p == "light" else 2), 0.0, -5.0)
                 for p, _f in data.TASKS]
        net.init_heads_to_prior(m, prior)
        return m

    heads = [1] * n
    heads[0], heads[3], heads[7] = 2, 0, 0
    consts = np.zeros(n, dtype=np.int64)
    consts[3], consts[7] = 2, 1
    pred = HeadPredictor({1: constant_model(1), 2: constant_model(2)}, heads, consts, None).classes(
        torch.zeros(2, 3, 64, 64, dtype=torch.uint8))
    want = np.ones(n, dtype=np.int64)
    want[0], want[3], want[7] = 2, 2, 1
    assert pred.shape == (2, n) and (pred == want).all()


def test_recipe_options_known_answers():
    x = torch.zeros(2, 3, 2, 2, dtype=torch.uint8)
    x[:, 1] = 255
    x[1, 2] = 51
    st = data.channel_stats(x)
    assert st["mean"] == pytest.approx([0.0, 1.0, 0.1]) and st["std"][0] == pytest.approx(1e-6)
    assert st["std"][2] == pytest.approx(float(torch.tensor([0.0] * 4 + [0.2] * 4, dtype=torch.float64).std()))
    z = data.normalise(x, st)
    assert z[:, 1].abs().max() == 0 and z[1, 2].mean() == pytest.approx(0.1 / st["std"][2])
    hdr = torch.full((1, 3, 2, 2), 0.5)
    assert torch.equal(data.normalise(hdr), hdr)  # HDR without stats: as is (the thesis's setup)
    img = torch.rand(3, 3, 16, 16, generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(1)
    assert torch.allclose(data.jitter_batch(img, 0.0, g), img, atol=1e-6)  # no zoom: the same image
    a = data.jitter_batch(img, 0.3, torch.Generator().manual_seed(2))
    assert torch.equal(a, data.jitter_batch(img, 0.3, torch.Generator().manual_seed(2))) and not torch.allclose(a, img)
    assert a.min() >= img.min() - 1e-6 and a.max() <= img.max() + 1e-6  # nothing from outside the crop
    flat = torch.full((1, 3, 8, 8), 0.25)
    assert torch.allclose(data.jitter_batch(flat, 0.5, g), flat)
    model = net.CuboidNet(classes={"size": 3, "ambient": 3, "light": 2, "strength": 3, "light_size": 3})
    opt = make_optimizer(model, check_options({"weight_decay": 0.05}))
    assert isinstance(opt, torch.optim.AdamW) and [g["weight_decay"] for g in opt.param_groups] == [0.05, 0.0]
    assert all(p.ndim <= 1 for p in opt.param_groups[1]["params"])  # biases (the priors) and norms: no decay
    assert type(make_optimizer(model, check_options({"weight_decay": 0}))) is torch.optim.Adam  # the thesis's
    with pytest.raises(UsageError, match="jitter"):
        check_options({"jitter": 0.9})
    with pytest.raises(UsageError, match="select"):
        check_options({"select": "best"})


def test_sweep_rows_resume_without_training_again(tiny_pairs, tmp_path, monkeypatch):
    from types import SimpleNamespace

    from cuboidmaps.baselines.cuboid import bench
    root, pairs = tiny_pairs
    monkeypatch.setenv("CUBOIDMAPS_SWEEP_DIR", str(tmp_path / "sweep"))
    args = SimpleNamespace(dataset=str(root), pairs=str(pairs), quick=True)
    first = bench.run_sweep(args)
    assert first["points"] == 2 and [r["epochs"] for r in first["table"]] == [1, 2]
    assert (tmp_path / "sweep" / "pareto.png").stat().st_size > 1000
    ck = training.checkpoints(tmp_path / "sweep" / "input64")
    stamps = {e: p.stat().st_mtime_ns for e, p in ck.items()}
    again = bench.run_sweep(args)  # a 2-epoch run would refuse a 1-epoch request: the rows are reused
    assert again["table"] == first["table"]
    assert {e: p.stat().st_mtime_ns for e, p in training.checkpoints(tmp_path / "sweep" / "input64").items()} == stamps
