"""baselines.training: same seed same bytes, resume equals a straight run, refusals name keys."""
import json

import pytest
import torch

from cuboidmaps.baselines import training
from cuboidmaps.errors import CuboidmapsError

X = torch.linspace(-1, 1, 64).reshape(32, 2)
Y = (X[:, 0] > X[:, 1]).long()


def build(cfg):
    model = torch.nn.Sequential(torch.nn.Linear(2, 8), torch.nn.ReLU(), torch.nn.Dropout(0.2), torch.nn.Linear(8, 2))
    opt = torch.optim.Adam(model.parameters(), lr=cfg["lr"])
    return model, opt, torch.optim.lr_scheduler.StepLR(opt, step_size=1, gamma=0.5)


def train_epoch(model, opt, epoch, gen):
    order = torch.randperm(len(X), generator=gen)
    total = 0.0
    for i in range(0, len(X), 8):
        idx = order[i:i + 8]
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(model(X[idx]), Y[idx])  # dropout draws the global RNG
        loss.backward()
        opt.step()
        total += loss.item()
    return {"loss": total}


def weights(run_dir):
    ck = torch.load(training.checkpoints(run_dir)[max(training.checkpoints(run_dir))], weights_only=True)
    return b"".join(v.numpy().tobytes() for v in ck["model"].values())


def test_same_seed_same_bytes_and_other_seed_differs(tmp_path):
    a = training.run_training(tmp_path / "a", {"lr": 0.01}, build, train_epoch, epochs=2, seed=3, progress=False)
    training.run_training(tmp_path / "b", {"lr": 0.01}, build, train_epoch, epochs=2, seed=3, progress=False)
    training.run_training(tmp_path / "c", {"lr": 0.01}, build, train_epoch, epochs=2, seed=4, progress=False)
    assert weights(tmp_path / "a") == weights(tmp_path / "b")
    assert weights(tmp_path / "a") != weights(tmp_path / "c")
    assert a["epochs"] == 2 and len(a["history"]) == 2 and a["train_seconds"] > 0
    assert [h["lr"] for h in a["history"]] == [0.01, 0.005]  # the scheduler stepped once per epoch
    cfg = json.loads((tmp_path / "a" / "config.json").read_text())
    assert cfg["seed"] == 3 and cfg["lr"] == 0.01 and cfg["epochs"] == 2 and "code_version" in cfg


def test_resume_equals_straight_run(tmp_path):
    training.run_training(tmp_path / "straight", {"lr": 0.01}, build, train_epoch, epochs=3, seed=0, progress=False)
    training.run_training(tmp_path / "resumed", {"lr": 0.01}, build, train_epoch, epochs=1, seed=0, progress=False)
    # a kill between epochs leaves whole checkpoints only; the global RNG is now elsewhere
    torch.rand(100)
    res = training.run_training(tmp_path / "resumed", {"lr": 0.01}, build, train_epoch, epochs=3, seed=0,
                                progress=False)
    assert weights(tmp_path / "straight") == weights(tmp_path / "resumed")
    assert [h["epoch"] for h in res["history"]] == [1, 2, 3]
    # asking again for what is done trains nothing and keeps the bytes
    training.run_training(tmp_path / "resumed", {"lr": 0.01}, build, train_epoch, epochs=3, seed=0, progress=False)
    assert weights(tmp_path / "straight") == weights(tmp_path / "resumed")


def test_other_config_refused_naming_keys(tmp_path):
    training.run_training(tmp_path / "r", {"lr": 0.01, "opt": {"beta": 1}}, build, train_epoch, epochs=1, seed=0,
                          progress=False)
    before = (tmp_path / "r" / "config.json").read_bytes()
    with pytest.raises(CuboidmapsError) as e:
        training.run_training(tmp_path / "r", {"lr": 0.02, "opt": {"beta": 2}}, build, train_epoch, epochs=1,
                              seed=0, progress=False)
    assert "lr" in str(e.value) and "opt.beta" in str(e.value) and "config.json" in str(e.value)
    with pytest.raises(CuboidmapsError, match="seed"):
        training.run_training(tmp_path / "r", {"lr": 0.01, "opt": {"beta": 1}}, build, train_epoch, epochs=1,
                              seed=1, progress=False)
    assert (tmp_path / "r" / "config.json").read_bytes() == before


def test_truncated_checkpoint_named(tmp_path):
    training.run_training(tmp_path / "r", {"lr": 0.01}, build, train_epoch, epochs=1, seed=0, progress=False)
    ck = training.checkpoint_path(tmp_path / "r", 1)
    ck.write_bytes(ck.read_bytes()[: ck.stat().st_size // 2])
    with pytest.raises(CuboidmapsError) as e:
        training.run_training(tmp_path / "r", {"lr": 0.01}, build, train_epoch, epochs=2, seed=0, progress=False)
    assert str(ck) in str(e.value) and "truncated" in str(e.value)
    model, _, _ = build({"lr": 0.01})
    with pytest.raises(CuboidmapsError, match="truncated"):
        training.load_weights(tmp_path / "r", model)
    assert not training.checkpoint_path(tmp_path / "r", 2).exists()


def test_fewer_epochs_than_done_refused_and_load_weights_by_epoch(tmp_path):
    training.run_training(tmp_path / "r", {"lr": 0.01}, build, train_epoch, epochs=2, seed=0, progress=False)
    with pytest.raises(CuboidmapsError, match="already holds 2 epochs"):
        training.run_training(tmp_path / "r", {"lr": 0.01}, build, train_epoch, epochs=1, seed=0, progress=False)
    m1, _, _ = build({"lr": 0.01})
    m2, _, _ = build({"lr": 0.01})
    assert training.load_weights(tmp_path / "r", m1, epoch=1)["epoch"] == 1
    assert training.load_weights(tmp_path / "r", m2)["epoch"] == 2
    assert not torch.equal(m1[0].weight, m2[0].weight)
    with pytest.raises(CuboidmapsError, match="do not fit"):
        training.load_weights(tmp_path / "r", torch.nn.Linear(3, 3))
    # the deterministic settings are restored after training
    assert not torch.are_deterministic_algorithms_enabled()


def test_keep_prunes_to_the_wanted_and_last_checkpoints_and_resume_stays_exact(tmp_path):
    def keep(history):  # the epoch of the lowest loss so far (ties: the earliest), as a selection would
        return {min(history, key=lambda h: (h["loss"], h["epoch"]))["epoch"]}

    straight = training.run_training(tmp_path / "s", {"lr": 0.01}, build, train_epoch, epochs=4, seed=0,
                                     progress=False, keep=keep)
    best = keep(straight["history"]).pop()
    assert set(training.checkpoints(tmp_path / "s")) == {best, 4}
    training.run_training(tmp_path / "r", {"lr": 0.01}, build, train_epoch, epochs=2, seed=0, progress=False, keep=keep)
    assert max(training.checkpoints(tmp_path / "r")) == 2
    training.run_training(tmp_path / "r", {"lr": 0.01}, build, train_epoch, epochs=4, seed=0, progress=False, keep=keep)
    assert weights(tmp_path / "r") == weights(tmp_path / "s")
    assert set(training.checkpoints(tmp_path / "r")) == {best, 4}
    ck = training.read_checkpoint(training.checkpoints(tmp_path / "r")[best])
    assert ck["epoch"] == best and [h["epoch"] for h in ck["history"]] == list(range(1, best + 1))
    assert training.prune_checkpoints(tmp_path / "r", {4}) == ([best] if best != 4 else [])
