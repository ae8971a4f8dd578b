"""The one training loop of the project: a run folder that resumes and gives the same bytes.

`run_training(run_dir, config, build, train_epoch, epochs=..., seed=...)` owns everything a
trainable method shares: the run folder's `config.json`, seeding, deterministic algorithms and
a fixed thread count, one checkpoint per epoch and resuming from the last one. The method owns
the model (`build(config) -> (model, optimizer, scheduler)`) and one epoch of it
(`train_epoch(model, optimizer, epoch, generator) -> dict of figures`).

Run folder
    config.json: the caller's config plus "seed", "threads", "epochs" (the last request) and
        "code_version". A rerun with a config whose keys differ (other than VOLATILE_KEYS:
        "epochs", "code_version" and "paths", which may change between runs of one folder) is
        refused, naming the differing keys (dotted for nested dicts).
    checkpoints/epoch_NNNN.pt: {"epoch", "model", "optimizer", "scheduler", "rng",
        "generator", "history", "config_digest"}, written atomically (a temporary name in the
        same folder, then rename), loadable with `torch.load(weights_only=True)`.

Same seed, same bytes
    Before `build`, Python's, NumPy's and torch's global generators are seeded from `seed`,
    `torch.use_deterministic_algorithms(True)` is on and torch uses `threads` intra-op threads
    (config "threads", default 2: CPU reductions may split differently on another thread count,
    so it is part of the compared config). Each epoch gets its own `torch.Generator` seeded from
    (seed, epoch), for shuffling and augmentation; after each epoch the global generators' states
    are checkpointed and restored on resume. So epochs 1..N in one go and epochs 1..k then
    k+1..N in two give identical weights (tests/test_training.py).
"""
from __future__ import annotations

import os
import random
import re
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np
import torch

from cuboidmaps import durable
from cuboidmaps import provenance
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.schema import read_json, write_json

CONFIG_JSON = "config.json"
CHECKPOINT_DIR = "checkpoints"
#: config.json keys that may differ between runs of one folder (not part of its identity):
#: the last epoch count asked for, the code version, and "paths" (where the inputs were read:
#: a dataset may move; its identity belongs in the compared keys).
VOLATILE_KEYS = ("epochs", "code_version", "paths")
DEFAULT_THREADS = 2
_CKPT_RE = re.compile(r"^epoch_(\d{4,})\.pt$")


def checkpoint_path(run_dir: str | os.PathLike, epoch: int) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR / f"epoch_{epoch:04d}.pt"


def checkpoints(run_dir: str | os.PathLike) -> dict[int, Path]:
    """{epoch: path} of the run's checkpoint files (by name; contents are not read)."""
    d = Path(run_dir) / CHECKPOINT_DIR
    out = {}
    if d.is_dir():
        for p in d.iterdir():
            m = _CKPT_RE.match(p.name)
            if m:
                out[int(m.group(1))] = p
    return dict(sorted(out.items()))


def _flatten(d: Mapping, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def differing_keys(a: Mapping, b: Mapping, ignore=VOLATILE_KEYS) -> list[str]:
    """Dotted keys whose values differ between two configs (missing on one side counts)."""
    fa = {k: v for k, v in _flatten(a).items() if k.split(".")[0] not in ignore}
    fb = {k: v for k, v in _flatten(b).items() if k.split(".")[0] not in ignore}
    return sorted(k for k in set(fa) | set(fb) if fa.get(k, object()) != fb.get(k, object()))


def _identity(config: Mapping) -> dict:
    return {k: v for k, v in config.items() if k not in VOLATILE_KEYS}


def full_config(config: Mapping, *, seed: int) -> dict:
    """The config as config.json stores it (without the volatile keys): the caller's keys plus
    seed and threads. JSON round trip, so what is compared is what is stored."""
    import json
    if "seed" in config and config["seed"] != seed:
        raise CuboidmapsError(None, "seed", f"config says seed {config['seed']!r} but seed={seed!r} was passed")
    cfg = dict(config)
    cfg["seed"] = int(seed)
    cfg.setdefault("threads", DEFAULT_THREADS)
    try:
        return json.loads(json.dumps(cfg))
    except (TypeError, ValueError) as e:
        raise CuboidmapsError(None, "config", f"must be JSON-able ({e})") from None


def check_run_dir(run_dir: str | os.PathLike, config: Mapping, *, seed: int) -> dict:
    """Refuses a run folder made with another config (CuboidmapsError naming the differing
    keys); returns the full config. Writes nothing."""
    run_dir = Path(run_dir)
    cfg = full_config(config, seed=seed)
    path = run_dir / CONFIG_JSON
    if path.exists():
        old, probs = read_json(path)
        if probs:
            raise CuboidmapsError.from_problems(probs)
        if not isinstance(old, dict):
            raise CuboidmapsError(path, "", "expected a JSON object")
        diff = differing_keys(old, cfg)
        if diff:
            shown = ", ".join(f"{k} ({_short(_flatten(old).get(k))} here, {_short(_flatten(cfg).get(k))} asked)"
                              for k in diff[:6])
            more = f" and {len(diff) - 6} more" if len(diff) > 6 else ""
            raise CuboidmapsError(path, diff[0], f"this run was made with another config; differing keys: "
                                                 f"{shown}{more}; use another RUN folder")
    elif run_dir.exists() and checkpoints(run_dir):
        raise CuboidmapsError(path, "", "run folder has checkpoints but no config.json; use another RUN folder")
    return cfg


def _short(v) -> str:
    s = repr(v)
    return s if len(s) <= 40 else s[:37] + "..."


def _rng_state() -> dict:
    """The global generators' states as tensors / lists (loadable with weights_only=True)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    py = random.getstate()
    return {"torch": torch.get_rng_state(),
            "numpy": {"keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)), "pos": int(pos),
                      "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
            "python": {"version": py[0], "state": list(py[1]), "gauss": py[2]}}


def _set_rng_state(s: Mapping) -> None:
    torch.set_rng_state(s["torch"])
    n = s["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = s["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))


def _seed_all(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2 ** 32)
    torch.manual_seed(seed)


def epoch_generator(seed: int, epoch: int) -> torch.Generator:
    """The torch.Generator epoch `epoch` (1-based) shuffles and augments with: a function of
    (seed, epoch) only, so a resumed run draws the same batches."""
    g = torch.Generator()
    g.manual_seed((int(seed) * 1_000_003 + int(epoch)) % (2 ** 63))
    return g


def read_checkpoint(path: str | os.PathLike) -> dict:
    """torch.load(weights_only=True) of a checkpoint; CuboidmapsError naming the file for a
    truncated or foreign one."""
    path = Path(path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CuboidmapsError(path, "", "checkpoint not found") from None
    except Exception as e:  # noqa: BLE001 - torch raises many kinds for a damaged zip / pickle
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise CuboidmapsError(path, "checkpoint", f"truncated or not a checkpoint ({msg[:120]}); delete it to "
                                                  f"resume from the epoch before") from None
    for key in ("epoch", "model", "optimizer", "rng", "history", "config_digest"):
        if not isinstance(ck, dict) or key not in ck:
            raise CuboidmapsError(path, key, "missing from the checkpoint (not written by baselines.training)")
    return ck


def _atomic_save(obj, path: Path) -> None:
    with durable.atomic_path(path) as tmp:  # fsynced before and after the rename; removed on failure
        with open(tmp, "wb") as f:
            torch.save(obj, f)


class _TorchSettings:
    """Deterministic algorithms and a fixed thread count for the block; restored after."""

    def __init__(self, threads: int):
        self.threads = int(threads)

    def __enter__(self):
        self._old = (torch.get_num_threads(), torch.are_deterministic_algorithms_enabled())
        torch.set_num_threads(self.threads)
        torch.use_deterministic_algorithms(True)
        return self

    def __exit__(self, *exc):
        torch.set_num_threads(self._old[0])
        torch.use_deterministic_algorithms(self._old[1])
        return False


def run_training(run_dir: str | os.PathLike, config: dict,
                 build: Callable[[dict], tuple[Any, Any, Any]],
                 train_epoch: Callable[[Any, Any, int, torch.Generator], dict],
                 *, epochs: int, seed: int, progress: bool = True,
                 keep: Callable[[list[dict]], Iterable[int]] | None = None) -> dict:
    """Train `epochs` epochs into run_dir, resuming from its last checkpoint.

    config: JSON-able dict, the run's identity (method, options, dataset identity, bins ...);
    build(full_config) -> (torch.nn.Module, torch.optim.Optimizer, lr scheduler or None), called
    after seeding; train_epoch(model, optimizer, epoch (1-based), generator) -> dict of
    JSON-able figures (e.g. {"loss": float}); the scheduler steps once after each epoch.
    keep: None keeps every epoch's checkpoint; else keep(history) -> the epochs whose
    checkpoints to keep besides the last one (which resuming needs): after each epoch's
    checkpoint is saved, every other checkpoint not in keep(history) is deleted (a checkpoint is
    135 MB for the cuboid model). keep must never want back an epoch it dropped; resuming is
    exact either way (it reads only the last checkpoint).
    Returns {"epochs", "train_seconds" (sum of the epochs' wall seconds, earlier sessions
    included), "history" (one dict per epoch: epoch, seconds, lr and train_epoch's figures),
    "checkpoint" (path of the last one), "config" (as stored)}. Raises CuboidmapsError for a
    run folder of another config, a damaged checkpoint, or fewer epochs than already trained.
    """
    from tqdm import tqdm

    run_dir = Path(run_dir)
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise CuboidmapsError(None, "epochs", f"expected an integer >= 1, got {epochs!r}")
    cfg = check_run_dir(run_dir, config, seed=seed)
    digest = provenance.config_digest(_identity(cfg))
    done = checkpoints(run_dir)
    last = max(done) if done else 0
    if last > epochs:
        raise CuboidmapsError(run_dir / CONFIG_JSON, "epochs", f"this run already holds {last} epochs; ask for "
                                                               f"at least {last} or use another RUN folder")
    ck = None
    if last:
        ck = read_checkpoint(done[last])
        if ck["config_digest"] != digest:
            raise CuboidmapsError(done[last], "config_digest", "checkpoint of another config than config.json")
    write_json(run_dir / CONFIG_JSON, {**cfg, "epochs": epochs, "code_version": provenance.code_version()})
    for stale in (run_dir / CHECKPOINT_DIR).glob(".epoch_*.tmp"):  # a save killed half-way
        stale.unlink()
    with _TorchSettings(cfg["threads"]):
        _seed_all(seed)
        model, optimizer, scheduler = build(cfg)
        history: list[dict] = []
        if ck is not None:
            model.load_state_dict(ck["model"])
            optimizer.load_state_dict(ck["optimizer"])
            if scheduler is not None and ck.get("scheduler") is not None:
                scheduler.load_state_dict(ck["scheduler"])
            _set_rng_state(ck["rng"])
            history = list(ck["history"])
        bar = tqdm(range(last + 1, epochs + 1), desc=f"train {run_dir.name}", unit="epoch",
                   disable=not progress or last >= epochs, initial=last, total=epochs)
        for epoch in bar:
            gen = epoch_generator(seed, epoch)
            lr = float(optimizer.param_groups[0]["lr"])
            model.train()
            t0 = time.perf_counter()
            figures = dict(train_epoch(model, optimizer, epoch, gen) or {})
            if scheduler is not None:
                scheduler.step()
            rec = {"epoch": epoch, "seconds": time.perf_counter() - t0, "lr": lr, **figures}
            history.append(rec)
            _atomic_save({"epoch": epoch, "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                          "scheduler": None if scheduler is None else scheduler.state_dict(),
                          "rng": _rng_state(), "generator": gen.get_state(), "history": history,
                          "config_digest": digest}, checkpoint_path(run_dir, epoch))
            if keep is not None:
                prune_checkpoints(run_dir, set(keep(history)) | {epoch})
            if progress:
                bar.set_postfix({k: f"{v:.4g}" for k, v in figures.items() if isinstance(v, float)})
        bar.close()
    return {"epochs": epochs, "train_seconds": float(sum(h["seconds"] for h in history)), "history": history,
            "checkpoint": str(checkpoint_path(run_dir, epochs)), "config": cfg}


def prune_checkpoints(run_dir: str | os.PathLike, wanted: set[int]) -> list[int]:
    """Deletes the run's checkpoints whose epoch is not in `wanted`; returns the epochs deleted."""
    gone = []
    for e, p in checkpoints(run_dir).items():
        if e not in wanted:
            p.unlink()
            gone.append(e)
    return gone


def read_config(run_dir: str | os.PathLike, method: str | None = None) -> dict:
    """A run folder's config.json as a dict; CuboidmapsError naming the file for a missing or
    broken one, or (with `method`) one that another method made."""
    path = Path(run_dir) / CONFIG_JSON
    cfg, probs = read_json(path)
    if probs:
        raise CuboidmapsError.from_problems(probs)
    if not isinstance(cfg, dict):
        raise CuboidmapsError(path, "", "expected a JSON object")
    if method is not None and cfg.get("method") != method:
        raise CuboidmapsError(path, "method", f"not a {method} run (made by {cfg.get('method')!r})")
    return cfg


def load_weights(run_dir: str | os.PathLike, model, epoch: int | None = None) -> dict:
    """Loads the run's checkpoint (the last one, or `epoch`) into `model` (strict); returns the
    checkpoint dict. CuboidmapsError naming the file for no checkpoint, a damaged one, or one
    whose weights do not fit the model."""
    run_dir = Path(run_dir)
    done = checkpoints(run_dir)
    if not done:
        raise CuboidmapsError(run_dir / CHECKPOINT_DIR, "", "no checkpoint in this run folder (train first)")
    if epoch is None:
        epoch = max(done)
    if epoch not in done:
        raise CuboidmapsError(run_dir / CHECKPOINT_DIR, "epoch", f"no checkpoint of epoch {epoch}; have "
                                                                 f"{', '.join(map(str, done))}")
    ck = read_checkpoint(done[epoch])
    try:
        model.load_state_dict(ck["model"])
    except RuntimeError as e:
        raise CuboidmapsError(done[epoch], "model", f"weights do not fit this model "
                                                    f"({str(e).splitlines()[0][:160]})") from None
    return ck
