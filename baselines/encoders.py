"""What the small trainable baselines share: the passageway frame, a query's network inputs, a
small CNN over the LDR crop, the training set of destination-camera targets, the losses (log map,
irradiance on six axis normals), mirroring a sample (`flip`), the train / load scaffolding
around the project's one training loop (`baselines.training.run_training`), and held-out
figures (`heldout_scores`).

Used by `parametric-lights` (baselines/parametric) and `local-sh` (baselines/sh).

Passageway frame (docs/parametric_sh.md)
    origin: the pair's anchor (the passageway's base under its centre, world metres);
    y: horizontal, normal to the passageway's wall, pointing away from the source camera (into
    the destination); z: world up; x = y cross z (to the right of a viewer looking along y).
    `PassagewayFrame.axes` holds x, y, z as the columns of a (3, 3) world rotation, so
    p_world = anchor + axes @ p_local. Positions the networks see or predict are local, so the
    problem they learn does not depend on where the home sits in the world or how it is turned.

Network inputs of a query
    crop: (3, S, S) float32 in [0, 1], the LDR crop area-resized to S x S; camera: (3,) the
    source camera centre in the frame (metres: from where the crop was seen); point: (3,) the
    query point in the frame (metres).

Training targets (contract 2): `baselines.queries.training_queries` (one query per training
pair at the destination panorama's camera centre) and `dest_pano_envmap` (that panorama,
world-aligned), area-filtered to the training map size.
"""
from __future__ import annotations

import contextlib
import hashlib
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar, Mapping

import numpy as np
import torch
from torch import nn

from cuboidmaps import conventions as cv
from cuboidmaps import provenance
from cuboidmaps.errors import CuboidmapsError, UsageError

from .method import Method, MethodInfo, Query


# ---------------------------------------------------------------- the passageway frame
@dataclass(frozen=True)
class PassagewayFrame:
    """anchor: (3,) float64 world metres; axes: (3, 3) float64, columns x, y, z (module doc)."""
    anchor: np.ndarray
    axes: np.ndarray

    def to_local(self, p) -> np.ndarray:
        """World points (..., 3) -> frame coordinates (..., 3), metres."""
        return cv.rotate(np.asarray(p, dtype=np.float64) - self.anchor, self.axes.T)

    def to_world(self, p) -> np.ndarray:
        """Frame coordinates (..., 3) -> world points (..., 3), metres."""
        return cv.rotate(p, self.axes) + self.anchor

    def to_json(self) -> dict:
        return {"anchor": self.anchor.tolist(), "x": self.axes[:, 0].tolist(), "y": self.axes[:, 1].tolist(),
                "z": self.axes[:, 2].tolist()}


def passageway_frame(segment, anchor, source_position) -> PassagewayFrame:
    """The frame of a passageway (segment ((x0, y0), (x1, y1)) world metres) at `anchor` (3,),
    its y pointing away from `source_position` (3,), the camera that looks through it."""
    a, b = np.asarray(segment[0], dtype=np.float64), np.asarray(segment[1], dtype=np.float64)
    along = b - a
    n = np.array([-along[1], along[0]]) / math.hypot(along[0], along[1])
    anchor = np.asarray(anchor, dtype=np.float64)
    if float(n[0] * (anchor[0] - source_position[0]) + n[1] * (anchor[1] - source_position[1])) < 0:
        n = -n
    y = np.array([n[0], n[1], 0.0])
    z = np.array([0.0, 0.0, 1.0])
    x = np.array([y[1], -y[0], 0.0])  # y cross z for a horizontal y
    return PassagewayFrame(anchor, np.stack([x, y, z], axis=1))


def query_frame(query: Query) -> PassagewayFrame:
    """The passageway frame of a query's pair (its anchor, its passageway, its source camera)."""
    return passageway_frame(query.passageway.segment, query.anchor, query.pose[:3, 3])


# ---------------------------------------------------------------- network inputs
def crop_tensor(ldr: np.ndarray, size: int) -> np.ndarray:
    """(S0, S0, 3) uint8 RGB crop -> (3, size, size) float32 in [0, 1] (area resize)."""
    import cv2
    img = np.asarray(ldr)
    if img.shape[0] != size or img.shape[1] != size:
        img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)


@dataclass(frozen=True)
class QueryInputs:
    """crop (3, S, S) float32; camera, point: (3,) float32 frame metres; frame: PassagewayFrame."""
    crop: np.ndarray
    camera: np.ndarray
    point: np.ndarray
    frame: PassagewayFrame


def query_inputs(query: Query, crop_size: int) -> QueryInputs:
    frame = query_frame(query)
    return QueryInputs(crop_tensor(query.crop_ldr, crop_size),
                       frame.to_local(query.pose[:3, 3]).astype(np.float32),
                       frame.to_local(query.point_array).astype(np.float32), frame)


# ---------------------------------------------------------------- the CNN
class CropNet(nn.Module):
    """Four strided 3x3 / 5x5 convolutions over the crop (channels w, 2w, 4w, 4w; a 64 x 64 crop
    becomes 4 x 4, kept as a 4 x 4 grid so where a light is in the crop survives), then a
    two-layer MLP on those features and `extra_dim` numbers (frame coordinates / 3 m).

    forward(crop (B, 3, S, S) float32 [0, 1], extra (B, extra_dim) float32) -> (B, out_dim)."""

    def __init__(self, out_dim: int, extra_dim: int, width: int = 16, hidden: int = 128):
        super().__init__()
        w = int(width)
        self.features = nn.Sequential(
            nn.Conv2d(3, w, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(w, 2 * w, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(2 * w, 4 * w, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(4 * w, 4 * w, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(4), nn.Flatten())
        self.head = nn.Sequential(nn.Linear(4 * w * 16 + extra_dim, hidden), nn.ReLU(), nn.Linear(hidden, out_dim))

    def forward(self, crop: torch.Tensor, extra: torch.Tensor) -> torch.Tensor:
        f = self.features(crop - 0.5)
        return self.head(torch.cat([f, extra / 3.0], dim=1))


# ---------------------------------------------------------------- the training set
@dataclass
class TrainingSet:
    """N training queries, their inputs and targets.

    ids: N query ids; crops: (N, 3, S, S) float32; cameras, points: (N, 3) float32 (frame
    metres); axes: (N, 3, 3) float64 frame rotations; targets: (N, h, w, 3) float32 true maps at
    the points, world-aligned, in the dataset's HDR units."""
    ids: list[str]
    crops: np.ndarray
    cameras: np.ndarray
    points: np.ndarray
    axes: np.ndarray
    targets: np.ndarray

    def digest(self) -> str:
        """Of the ids: which pairs trained the run (config.json)."""
        return hashlib.sha256("\n".join(self.ids).encode()).hexdigest()[:16]


def load_training_set(dataset: Path, pairs_dir: Path, crop_size: int, height: int, width: int,
                      *, progress: bool = True) -> TrainingSet:
    """The training split's queries (contract 2) with their inputs and (height, width) targets."""
    from tqdm import tqdm

    from .queries import PAIRS_PARQUET, dest_pano_envmap, training_queries

    queries = training_queries(dataset, pairs_dir, split="train")
    if not queries:
        raise CuboidmapsError(Path(pairs_dir) / PAIRS_PARQUET, "split", "no training pairs (split == 'train')")
    ins, targets = [], []
    for q in tqdm(queries, desc="training targets", unit="pair", disable=not progress):
        ins.append(query_inputs(q, crop_size))
        targets.append(dest_pano_envmap(q, height, width))
    return TrainingSet([q.query_id for q in queries], np.stack([i.crop for i in ins]),
                       np.stack([i.camera for i in ins]), np.stack([i.point for i in ins]),
                       np.stack([i.frame.axes for i in ins]), np.stack(targets).astype(np.float32))


def mirror_map(envmap: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """A world-aligned map (H, W, 3) of the scene mirrored about the vertical plane of a
    passageway frame's y and z (axes (3, 3), columns x, y, z): out(w) = envmap(M w) with
    M = I - 2 x x^T (bilinear). float32."""
    from cuboidmaps import geometry
    x = np.asarray(axes, dtype=np.float64)[:, 0]
    m = np.eye(3) - 2.0 * np.outer(x, x)
    d = cv.rotate(cv.equirect_directions(envmap.shape[0], envmap.shape[1], dtype=np.float64), m)
    return geometry.sample_directions(np.asarray(envmap, dtype=np.float32), d).astype(np.float32)


def radiance_scale(targets: np.ndarray) -> float:
    """The median over maps of each map's mean radiance (solid-angle weighted, channels
    averaged): the unit the networks' outputs and the log-space losses are expressed in."""
    sa = cv.solid_angles(targets.shape[1], targets.shape[2])
    means = (targets.mean(axis=3) * sa[None, :, None]).sum(axis=(1, 2)) / sa.sum() / targets.shape[2]
    s = float(np.median(means))
    return s if s > 0 and math.isfinite(s) else 1.0


def log_map_loss(pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor, scale: float) -> torch.Tensor:
    """Solid-angle weighted L1 of log1p(map / scale): pred, target (B, P, 3), weights (P,)
    summing to 1. Log space so a light and the dim walls around it both count."""
    d = (torch.log1p(pred / scale) - torch.log1p(target / scale)).abs().mean(dim=2)
    return (d * weights).sum(dim=1).mean()


#: the six axis normals (world +-x, +-y, +-z) whose irradiance the losses compare
AXIS_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)


@lru_cache(maxsize=8)
def irradiance_matrix(height: int, width: int) -> torch.Tensor:
    """(6, H*W) float32: E(n) = matrix @ map.reshape(-1, 3) is the irradiance (HDR units x sr)
    on a surface facing each of AXIS_NORMALS under a world-aligned map, the exact clamped-cosine
    sum max(0, n . w) dw over the pixels."""
    d = cv.equirect_directions(height, width, dtype=np.float64).reshape(-1, 3)
    sa = np.repeat(cv.solid_angles(height, width), width)
    return torch.from_numpy((np.clip(AXIS_NORMALS @ d.T, 0.0, None) * sa).astype(np.float32))


def log_irradiance_loss(pred: torch.Tensor, target: torch.Tensor, matrix: torch.Tensor, scale: float) -> torch.Tensor:
    """L1 of log1p(E / (pi scale)) over the six axis normals: pred, target (B, P, 3) maps,
    matrix from `irradiance_matrix`. The map's log loss hardly sees a light's total power (a
    small bright light is few pixels); what it throws on a surface is this."""
    e_pred = torch.matmul(matrix, pred) / (torch.pi * scale)
    e_true = torch.matmul(matrix, target) / (torch.pi * scale)
    return (torch.log1p(e_pred) - torch.log1p(e_true)).abs().mean()


def grid_weights(height: int, width: int) -> torch.Tensor:
    """(H*W,) float32 pixel solid angles normalised to sum 1 (row-major like the maps)."""
    sa = np.repeat(cv.solid_angles(height, width), width)
    return torch.from_numpy((sa / sa.sum()).astype(np.float32))


# ---------------------------------------------------------------- train / load scaffolding
#: what both baselines read of a query (MethodInfo.inputs)
CROP_METHOD_INPUTS = ("ldr_crop", "pose", "passageway", "point")
#: options both share, with their defaults: epochs; crop_size (pixels, the CNN's input);
#: train_height / train_width (the target maps' size in training); batch; lr (Adam) halved every
#: lr_step epochs; width (the CNN's first channel count); threads (torch intra-op threads);
#: flip (each training sample mirrored with probability 1/2, `CropMethod.flip`)
COMMON_OPTIONS = {"epochs": 40, "crop_size": 64, "train_height": 32, "train_width": 64, "batch": 16, "lr": 1e-3,
                  "lr_step": 20, "width": 16, "threads": 1, "flip": False}


def crop_method_info(description: str, reference: str) -> MethodInfo:
    """The MethodInfo both baselines share: trainable, the crop-method inputs, 128 x 256 maps."""
    return MethodInfo(inputs=CROP_METHOD_INPUTS, trains=True, output=(128, 256), description=description,
                      reference=reference, kind="baseline")


#: the demo's budget (docs/parametric_sh.md: measured seconds per epoch at the demo preset)
COMMON_DEMO_OPTIONS = {"tiny": {"epochs": 2}, "demo": {"epochs": 40}}

class CropMethod(Method):
    """A method that trains a CropNet with `run_training`. Subclasses set `defaults` (every
    option and its default; other keys are refused), `extra_inputs` (which of "camera",
    "point" the net reads) and implement `make_model(cfg)`, `targets(tset, cfg)` (per-sample
    training tensors, dict of (N, ...) tensors), `loss(model, batch, cfg)` and `predict`."""
    defaults: ClassVar[dict[str, Any]] = {}
    extra_inputs: ClassVar[tuple[str, ...]] = ("camera",)
    #: options the CLI or demo may pass that these methods do not read
    ignored_options: ClassVar[tuple[str, ...]] = ("labels",)

    def __init__(self, model: nn.Module, config: Mapping[str, Any], run_dir: Path | None = None):
        self.model = model.eval()
        self.config = dict(config)
        self.run_dir = run_dir

    # ---- subclass hooks
    @classmethod
    def make_model(cls, cfg: Mapping[str, Any]) -> nn.Module:  # pragma: no cover - interface
        raise NotImplementedError

    @classmethod
    def targets(cls, tset: TrainingSet, cfg: Mapping[str, Any]) -> dict[str, torch.Tensor]:  # pragma: no cover
        raise NotImplementedError

    @classmethod
    def loss(cls, model: nn.Module, batch: dict[str, torch.Tensor], cfg: Mapping[str, Any]) -> torch.Tensor:
        raise NotImplementedError  # pragma: no cover - interface

    # ---- shared
    @classmethod
    def options(cls, options: Mapping[str, Any]) -> tuple[dict, int, int]:
        """(method options with defaults filled, epochs, seed); unknown keys are a usage error."""
        opts = dict(options)
        epochs = opts.pop("epochs", cls.defaults.get("epochs", 10))
        seed = opts.pop("seed", 0)
        for k in cls.ignored_options:
            opts.pop(k, None)
        known = {k for k in cls.defaults if k != "epochs"}
        bad = sorted(set(opts) - known)
        if bad:
            raise UsageError(None, "--option", f"{cls.name}: unknown option(s) {', '.join(bad)}; known: "
                                               f"{', '.join(sorted(known))}")
        out = {k: v for k, v in cls.defaults.items() if k != "epochs"}
        for k, v in opts.items():
            if type(v) is not type(out[k]) and not (isinstance(out[k], float) and isinstance(v, int)):
                raise UsageError(None, "--option", f"{cls.name}: {k} expects a {type(out[k]).__name__}, got {v!r}")
            out[k] = float(v) if isinstance(out[k], float) else v
        if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
            # the CLI refuses a bad --epochs itself: what reaches here came as --option epochs
            raise UsageError(None, "--option epochs", f"expected an integer >= 1, got {epochs!r}")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise UsageError(None, "--seed", f"expected an integer, got {seed!r}")
        return out, epochs, seed

    @classmethod
    def flip(cls, batch: dict[str, torch.Tensor], mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """The batch with the samples where mask (B,) bool is True mirrored about the passageway
        frame's y-z plane: the crop flipped left-right (the mirrored scene seen from the mirrored
        camera, whose up stays z), every frame x coordinate negated, and the targets mirrored by
        `flip_targets`."""
        out = dict(batch)
        out["crop"] = torch.where(mask[:, None, None, None], batch["crop"].flip(3), batch["crop"])
        sign = torch.ones_like(batch["extra"])
        sign[:, 0::3] = torch.where(mask, -1.0, 1.0)[:, None]  # x of each (x, y, z) in the extras
        out["extra"] = batch["extra"] * sign
        return cls.flip_targets(out, mask)

    @classmethod
    def flip_targets(cls, batch: dict[str, torch.Tensor], mask: torch.Tensor) -> dict[str, torch.Tensor]:
        raise NotImplementedError  # pragma: no cover - interface

    @classmethod
    def extras(cls, cameras: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        parts = {"camera": cameras, "point": points}
        return torch.cat([parts[k] for k in cls.extra_inputs], dim=1)

    @classmethod
    def train(cls, dataset: Path, pairs_dir: Path, run_dir: Path, options: Mapping[str, Any]) -> dict:
        from .training import run_training

        opts, epochs, seed = cls.options(options)
        tset = load_training_set(Path(dataset), Path(pairs_dir), opts["crop_size"], opts["train_height"],
                                 opts["train_width"])
        # one intra-op thread: measured on the shared 2-core machine, two threads made an epoch of
        # these small nets 10-30x slower in wall time (threads spin while the other core is busy)
        cfg = {"method": cls.name, "threads": opts.pop("threads"), "options": opts,
               "radiance_scale": radiance_scale(tset.targets),
               "dataset": provenance.dataset_identity(dataset), "training_pairs": len(tset.ids),
               "training_digest": tset.digest(),
               "paths": {"dataset": str(dataset), "pairs": str(pairs_dir)}}  # not compared on resume
        data = {"crop": torch.from_numpy(tset.crops),
                "extra": cls.extras(torch.from_numpy(tset.cameras), torch.from_numpy(tset.points)),
                **cls.targets(tset, cfg)}

        def build(full_cfg):
            model = cls.make_model(full_cfg)
            opt = torch.optim.Adam(model.parameters(), lr=full_cfg["options"]["lr"])
            sched = torch.optim.lr_scheduler.StepLR(opt, step_size=full_cfg["options"]["lr_step"], gamma=0.5)
            return model, opt, sched

        def train_epoch(model, optimizer, epoch, generator):
            n = len(tset.ids)
            order = torch.randperm(n, generator=generator)
            bs = int(cfg["options"]["batch"])
            total = 0.0
            for start in range(0, n, bs):
                idx = order[start:start + bs]
                batch = {k: v[idx] for k, v in data.items()}
                if cfg["options"]["flip"]:
                    batch = cls.flip(batch, torch.rand(len(idx), generator=generator) < 0.5)
                loss = cls.loss(model, batch, cfg)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                total += float(loss.detach()) * len(idx)
            return {"loss": total / n}

        res = run_training(run_dir, cfg, build, train_epoch, epochs=epochs, seed=seed)
        hist = res["history"]
        return {"method": cls.name, "run": str(run_dir), "epochs": res["epochs"],
                "train_seconds": round(res["train_seconds"], 3),
                "seconds_per_epoch": round(res["train_seconds"] / max(1, len(hist)), 4),
                "training_pairs": len(tset.ids), "first_loss": hist[0]["loss"], "final_loss": hist[-1]["loss"],
                "radiance_scale": cfg["radiance_scale"], "checkpoint": res["checkpoint"]}

    @classmethod
    def load(cls, run_dir: Path) -> "CropMethod":
        from .training import CONFIG_JSON, load_weights, read_config

        path = Path(run_dir) / CONFIG_JSON
        cfg = read_config(run_dir, cls.name)
        for key in ("options", "radiance_scale"):
            if key not in cfg:
                raise CuboidmapsError(path, key, f"missing from a {cls.name} run's config")
        model = cls.make_model(cfg)
        load_weights(run_dir, model)
        return cls(model, cfg, Path(run_dir))

    def net_outputs(self, query: Query) -> tuple[torch.Tensor, QueryInputs]:
        """(1, out_dim) network output for the query (no gradient) and its inputs."""
        qi = query_inputs(query, self.config["options"]["crop_size"])
        with torch.no_grad():
            extra = self.extras(torch.from_numpy(qi.camera)[None], torch.from_numpy(qi.point)[None])
            out = self.model(torch.from_numpy(qi.crop)[None], extra)
        return out, qi

    @contextlib.contextmanager
    def run_threads(self):
        """torch at the run's thread count for the block (see `train`: with more threads one
        small forward and render took 10-15x longer here); restored after."""
        threads = torch.get_num_threads()
        torch.set_num_threads(int(self.config.get("threads", 1)))
        try:
            yield
        finally:
            torch.set_num_threads(threads)

    def predict(self, query: Query) -> np.ndarray:
        with self.run_threads():
            return self.predict_map(query)

    def representation(self, query: Query) -> dict:
        with self.run_threads():
            return self.describe(query)

    def predict_map(self, query: Query) -> np.ndarray:  # pragma: no cover - interface
        """(H, W, 3) float32 world-aligned map at query.point (Method.predict)."""
        raise NotImplementedError

    def describe(self, query: Query) -> dict:  # pragma: no cover - interface
        """The JSON-able prediction (Method.representation)."""
        raise NotImplementedError


# ---------------------------------------------------------------- held-out figures
def heldout_scores(predict, dataset: Path, pairs_dir: Path, *, split: str, scale: float, height: int = 32,
                   width: int = 64, reference_split: str = "train") -> dict:
    """How close `predict(query) -> (H, W, 3) map` comes to the true maps of a split's
    destination-camera queries (`training_queries(split=...)`), beside a constant map (the mean
    radiance of the `reference_split`'s true maps), both at height x width (area-filtered):
    {"queries", "log_l1" (mean of the training loss `log_map_loss` at `scale`),
     "floor_irradiance_rel_err" (median |E - E_true| / E_true on a surface facing up),
     "constant_log_l1", "constant_floor_irradiance_rel_err", "ms_per_query" (predict only)}."""
    import time

    import cv2

    from .queries import dest_pano_envmap, training_queries

    queries = training_queries(dataset, pairs_dir, split=split)
    if not queries:
        raise CuboidmapsError(Path(pairs_dir) / "pairs.parquet", "split", f"no pairs of split {split!r}")
    ref = [dest_pano_envmap(q, height, width) for q in training_queries(dataset, pairs_dir, split=reference_split)]
    constant = np.broadcast_to(np.mean([m.reshape(-1, 3).mean(axis=0) for m in ref], axis=0), (height, width, 3))
    weights = grid_weights(height, width)
    up = irradiance_matrix(height, width)[4]  # the surface facing +z

    def figures(m, truth):
        a = torch.from_numpy(np.ascontiguousarray(m, dtype=np.float32).reshape(1, -1, 3))
        b = torch.from_numpy(truth.reshape(1, -1, 3))
        e, e_true = float(torch.matmul(up, a[0]).mean()), float(torch.matmul(up, b[0]).mean())
        return float(log_map_loss(a, b, weights, scale)), abs(e - e_true) / max(e_true, 1e-12)

    rows, const_rows, seconds = [], [], 0.0
    for q in queries:
        truth = dest_pano_envmap(q, height, width)
        t = time.perf_counter()
        m = predict(q)
        seconds += time.perf_counter() - t
        if m.shape[:2] != (height, width):
            m = cv2.resize(np.asarray(m, dtype=np.float32), (width, height), interpolation=cv2.INTER_AREA)
        rows.append(figures(m, truth))
        const_rows.append(figures(constant, truth))
    r, c = np.asarray(rows), np.asarray(const_rows)
    return {"queries": len(queries), "log_l1": float(r[:, 0].mean()), "floor_irradiance_rel_err": float(np.median(r[:, 1])),
            "constant_log_l1": float(c[:, 0].mean()), "constant_floor_irradiance_rel_err": float(np.median(c[:, 1])),
            "ms_per_query": 1000.0 * seconds / len(queries)}
