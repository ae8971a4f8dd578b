"""`ni++`: Neural Illumination (Song & Funkhouser 2019) as the thesis retrained it (§4.1).

A query's map is the source panorama warped to the query point through its depth (warp.py: a
cleaned triangle mesh, z-buffered into the equirect at the point), with the pixels the source
never saw filled by a partial-convolution U-Net (net.py) in log-HDR. Seen pixels keep the warp's
colour at the output size; the network's fill (at `net_height` x 2 `net_height`, upsampled over
the sphere) goes into the holes.

Training targets are the training split's destination panoramas at their own camera centres
(`baselines.queries.training_queries` / `dest_pano_envmap`): the source is warped to the
destination camera, the network learns to fill what the warp misses there. The warps of the
training queries are cached in RUN/warps/<digest of the warp options>/<query id>.npz (each
written atomically, so a killed run resumes where it was); the epochs then read only memory.
Training runs through the project's one loop, `baselines.training.run_training`.
"""
from __future__ import annotations

import errno
import hashlib
import sys
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any, Mapping

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from cuboidmaps import durable
from cuboidmaps import conventions as cv
from cuboidmaps import provenance
from cuboidmaps.errors import CuboidmapsError, UsageError
from cuboidmaps import schema
from cuboidmaps.schema import read_json

from .. import training
from ..method import Method, MethodInfo, Query, nearest
from ..queries import PAIRS_PARQUET, dest_pano_envmap, training_queries
from . import net
from . import warp as wp

OUTPUT = (128, 256)
#: threads 1: on the shared 2-core machine a 2-thread step of this small network measured 5-7 s
#: against 0.4 s single-threaded (threads wait on each other when the cores are busy).
DEFAULTS: dict[str, Any] = {
    "epochs": 10, "seed": 0, "batch_size": 8, "lr": 1e-3, "hole_weight": 6.0, "net_height": 64,
    "channels": [16, 32, 64, 64, 64], "mesh_rows": 64, "mesh_cols": 128, "stretch": 8.0, "threads": 1,
}
#: Options that shape the warps (their digest names the warp cache folder).
WARP_KEYS = ("mesh_rows", "mesh_cols", "stretch", "net_height")
#: The held-out figure (RUN/eval/): true map | warp | ni++ for the first FIGURE_ROWS test pairs.
HELD_OUT_PNG = "held_out.png"
FIGURE_ROWS = 6
#: Sources kept in memory at prediction (mesh and downsampled panorama): a pair's queries share one.
SOURCE_CACHE = 8


def check_options(options: Mapping[str, Any]) -> dict:
    """DEFAULTS updated with options; UsageError naming the option for an unknown or bad one."""
    opts = dict(DEFAULTS)
    for k, v in options.items():
        if k not in opts:
            near = nearest(k, opts)
            raise UsageError(None, f"--option {k}", "unknown option of ni++"
                             + (f"; did you mean {', '.join(near)}?" if near else f"; known: {', '.join(sorted(opts))}"))
        opts[k] = v
    for name, lo in (("epochs", 1), ("seed", 0), ("batch_size", 1), ("net_height", 8), ("mesh_rows", 2),
                     ("mesh_cols", 3), ("threads", 1)):
        v = opts[name]
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise UsageError(None, f"--option {name}", f"expected an integer >= {lo}, got {v!r}")
    for name in ("lr", "hole_weight", "stretch"):
        v = opts[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise UsageError(None, f"--option {name}", f"expected a positive number, got {v!r}")
        opts[name] = float(v)
    ch = opts["channels"]
    if not isinstance(ch, list) or not ch or not all(isinstance(c, int) and not isinstance(c, bool) and c > 0 for c in ch):
        raise UsageError(None, "--option channels", f"expected a list of positive integers, got {ch!r}")
    factor = 2 ** len(ch)
    if opts["net_height"] % factor or OUTPUT[0] % opts["net_height"]:
        raise UsageError(None, "--option net_height", f"must divide {OUTPUT[0]} and be a multiple of "
                                                      f"2 ** len(channels) = {factor}, got {opts['net_height']}")
    return opts


def mesh_options(opts: Mapping[str, Any]) -> wp.MeshOptions:
    return wp.MeshOptions(rows=opts["mesh_rows"], cols=opts["mesh_cols"], stretch=opts["stretch"])


def colour_source(panorama: np.ndarray) -> np.ndarray:
    """The panorama the warp samples colours from: area-averaged to at most twice the output
    size (so a large panorama does not alias at the output's pixel spacing), non-finite -> 0."""
    p = wp.clean_panorama(panorama)
    h, w = 2 * OUTPUT[0], 2 * OUTPUT[1]
    if p.shape[0] > h or p.shape[1] > w:
        p = cv2.resize(p, (w, h), interpolation=cv2.INTER_AREA)
    return p


def pool_warp(w: wp.Warp, net_height: int) -> tuple[np.ndarray, np.ndarray]:
    """A warp at the output size -> the network's input size: each block's mean over its seen
    pixels (unseen pixels never enter) and whether it saw any. Returns (rgb (h, 2h, 3) float32,
    mask (h, 2h) bool)."""
    f = w.mask.shape[0] // net_height
    h, wd = w.mask.shape[0] // f, w.mask.shape[1] // f
    m = w.mask.astype(np.float64).reshape(h, f, wd, f).sum(axis=(1, 3))
    s = (w.rgb.astype(np.float64) * w.mask[..., None]).reshape(h, f, wd, f, 3).sum(axis=(1, 3))
    rgb = np.where(m[..., None] > 0, s / np.maximum(m, 1.0)[..., None], 0.0)
    return rgb.astype(np.float32), m > 0


def upsample_sphere(y: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(B, C, h, w) -> (B, C, *size), bilinear over the sphere (wrapping the seam and the poles)."""
    f = size[0] // y.shape[-2]
    if f == 1:
        return y
    padded = net.pad_sphere(y, 1)
    up = F.interpolate(padded, scale_factor=f, mode="bilinear", align_corners=False)
    return up[..., f:-f, f:-f]


class NIPlusPlus(Method):
    name = "ni++"
    info = MethodInfo(inputs=("panorama", "depth", "pose", "point"), trains=True, output=OUTPUT, kind="baseline",
                      description="the source panorama warped to the point through a cleaned depth mesh "
                                  "(z-buffered), its holes filled by a partial-convolution U-Net in log-HDR",
                      reference="Song & Funkhouser 2019 (Neural Illumination), as retrained in K. Joseph, "
                                "SFU 2021, §4.1 (Neural Illumination++)")
    #: Demo budgets (docs/ni.md): tiny is a smoke run; demo trains, warps included, within 2 minutes.
    demo_options = {"tiny": {"epochs": 1, "mesh_rows": 16, "mesh_cols": 32, "channels": [8, 16], "net_height": 32},
                    "demo": {"epochs": 12}}

    def __init__(self, model: net.MaskedUNet, options: Mapping[str, Any]):
        self.model = model.eval()
        self.options = dict(options)
        self._sources: OrderedDict[Path, tuple] = OrderedDict()

    # -------------------------------------------------- training
    @classmethod
    def train(cls, dataset: Path, pairs_dir: Path, run_dir: Path, options: Mapping[str, Any]) -> dict:
        progress = bool(options.get("progress", True))  # how it reports, not an option of the run
        opts = check_options({k: v for k, v in options.items() if k != "progress"})
        dataset, pairs_dir, run_dir = Path(dataset), Path(pairs_dir), Path(run_dir)
        queries = training_queries(dataset, pairs_dir, "train")
        if len(queries) < 1:
            raise CuboidmapsError(pairs_dir / PAIRS_PARQUET, "split", "no training pairs")
        epochs, seed = opts["epochs"], opts["seed"]
        recorded = {k: v for k, v in opts.items() if k not in ("epochs", "seed")}
        config = {"method": cls.name, "options": recorded, "output": list(OUTPUT),
                  "dataset": provenance.dataset_identity(dataset),
                  "pairs_digest": _file_digest(pairs_dir / PAIRS_PARQUET), "train_queries": len(queries),
                  "threads": opts["threads"], "paths": {"dataset": str(dataset), "pairs": str(pairs_dir)}}
        training.check_run_dir(run_dir, config, seed=seed)  # refuse another run's folder before caching
        t0 = time.perf_counter()
        xs, ms, ys, coverage = warp_cache(queries, run_dir, opts, progress=progress)
        warp_seconds = time.perf_counter() - t0
        weights = net.solid_angle_weights(ys.shape[2], ys.shape[3])

        def build(cfg):
            model = net.MaskedUNet(tuple(opts["channels"]))
            # start from the training maps' mean log colour: the net learns what differs from it
            # (from a zero output, i.e. black, 12 demo epochs did not reach a constant fill)
            with torch.no_grad():
                model.head.bias.copy_(ys.mean(dim=(0, 2, 3)))
            return model, torch.optim.Adam(model.parameters(), lr=opts["lr"]), None

        def train_epoch(model, optimizer, epoch, gen):
            perm = torch.randperm(len(xs), generator=gen)
            total, batches = 0.0, 0
            for i in range(0, len(perm), opts["batch_size"]):
                idx = perm[i:i + opts["batch_size"]]
                x, m, y = augment(xs[idx], ms[idx], ys[idx], gen)
                loss = masked_log_loss(model(x, m), y, m, weights, opts["hole_weight"])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                total += float(loss.detach())
                batches += 1
            return {"loss": total / max(batches, 1)}

        res = training.run_training(run_dir, config, build, train_epoch, epochs=epochs, seed=seed, progress=progress)
        # the training targets' mean colour in log space (the constant a log-L1 favours; a linear
        # mean is pulled up by the lights), for the held-out comparison below
        mean_rgb = net.decode(ys.mean(dim=(0, 2, 3))).numpy()
        held_out = held_out_log_l1(cls.load(run_dir), training_queries(dataset, pairs_dir, "test"), mean_rgb,
                                   figure=run_dir / "eval" / HELD_OUT_PNG,
                                   white=schema.load_dataset_meta(dataset).thresholds.light_min)
        return {"epochs": res["epochs"], "train_seconds": round(res["train_seconds"], 3),
                "warp_seconds": round(warp_seconds, 3), "train_queries": len(queries),
                "train_warp_coverage": round(float(np.mean(coverage)), 4),
                "loss_first": res["history"][0]["loss"], "loss_last": res["history"][-1]["loss"],
                **held_out, "run": str(run_dir)}

    # -------------------------------------------------- loading and predicting
    @classmethod
    def load(cls, run_dir: Path) -> "NIPlusPlus":
        run_dir = Path(run_dir)
        path = run_dir / training.CONFIG_JSON
        cfg, probs = read_json(path)
        if probs:
            raise CuboidmapsError.from_problems(probs)
        if not isinstance(cfg, dict) or cfg.get("method") != cls.name or not isinstance(cfg.get("options"), dict):
            raise CuboidmapsError(path, "method", f"not a {cls.name} run")
        try:
            opts = check_options(cfg["options"])
        except UsageError as e:
            raise CuboidmapsError(path, "options", e.message) from None
        model = net.MaskedUNet(tuple(opts["channels"]))
        training.load_weights(run_dir, model)
        return cls(model, opts)

    def source(self, query: Query) -> tuple:
        """(mesh, colour panorama) of the query's source panorama, cached for the pair's queries."""
        key = query.source_dir
        if key not in self._sources:
            mesh = wp.build_mesh(query.depth, query.pose, mesh_options(self.options))
            self._sources[key] = (mesh, colour_source(query.panorama))
            while len(self._sources) > SOURCE_CACHE:
                self._sources.popitem(last=False)
        self._sources.move_to_end(key)
        return self._sources[key]

    def warp(self, query: Query) -> wp.Warp:
        """The source panorama warped to the query point at the output size."""
        mesh, colours = self.source(query)
        return wp.mesh_warp(mesh, colours, query.pose, query.point_array, *OUTPUT)

    def predict(self, query: Query) -> np.ndarray:
        w = self.warp(query)
        rgb, mask = pool_warp(w, self.options["net_height"])
        x, m = net.network_input(torch.from_numpy(rgb)[None], torch.from_numpy(mask)[None])
        threads = torch.get_num_threads()
        torch.set_num_threads(self.options["threads"])  # the run's thread count (see DEFAULTS), then back
        try:
            with torch.no_grad():
                fill = net.decode(upsample_sphere(self.model(x, m), OUTPUT))[0].permute(1, 2, 0).numpy()
        finally:
            torch.set_num_threads(threads)
        return np.where(w.mask[..., None], w.rgb, fill).astype(np.float32)


# ---------------------------------------------------------------- training data
def _file_digest(path: Path) -> str:
    if not path.is_file():
        raise UsageError(path, "pairs", "no pairs.parquet here: run `cuboidmaps pair DATASET` first")
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def training_example(query: Query, opts: Mapping[str, Any], source: tuple | None = None) -> dict[str, np.ndarray]:
    """One training query's arrays at the network's size: x (h, 2h, 3) float32 pooled warp,
    mask (h, 2h) bool, target (h, 2h, 3) float32 (the destination panorama, world-aligned,
    area-filtered), coverage () float64 (solid-angle fraction the warp covers at the output).
    source: (mesh, colour panorama) of the query's source when already built."""
    mesh, colours = source or (wp.build_mesh(query.depth, query.pose, mesh_options(opts)),
                               colour_source(query.panorama))
    w = wp.mesh_warp(mesh, colours, query.pose, query.point_array, *OUTPUT)
    x, mask = pool_warp(w, opts["net_height"])
    h = opts["net_height"]
    target = dest_pano_envmap(query, h, 2 * h)
    return {"x": x, "mask": mask, "target": np.maximum(target, 0).astype(np.float32),
            "coverage": np.float64(w.coverage())}


def _save_npz(path: Path, arrays: dict) -> None:
    with durable.atomic_path(path) as tmp:  # fsynced, renamed; removed on failure
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def warp_cache(queries: list[Query], run_dir: Path, opts: Mapping[str, Any], *, progress: bool = True):
    """The training tensors, computed once per query into RUN/warps/<digest>/ (resumes):
    (x (N, 4, h, 2h), mask (N, 1, h, 2h), target (N, 3, h, 2h) in the network's log space,
    coverage list of N floats)."""
    from tqdm import tqdm

    digest = provenance.config_digest({k: opts[k] for k in WARP_KEYS} | {"output": list(OUTPUT)})
    folder = Path(run_dir) / "warps" / digest
    folder.mkdir(parents=True, exist_ok=True)
    xs, ms, ys, cov = [], [], [], []
    last: tuple = (None, None)  # (source folder, (mesh, colours)): a source's pairs come together
    for q in tqdm(queries, desc="ni++ warps", unit="query", disable=not progress, file=sys.stderr):
        path = folder / f"{q.query_id}.npz"
        ex = None
        if path.is_file():
            try:
                with np.load(path) as z:
                    ex = {k: z[k] for k in ("x", "mask", "target", "coverage")}
            except (OSError, ValueError, KeyError):  # a damaged cache file is recomputed
                ex = None
        if ex is None:
            if last[0] != q.source_dir:
                last = (q.source_dir, (wp.build_mesh(q.depth, q.pose, mesh_options(opts)), colour_source(q.panorama)))
            ex = training_example(q, opts, last[1])
            _save_npz(path, ex)
        xs.append(ex["x"])
        ms.append(ex["mask"])
        ys.append(ex["target"])
        cov.append(float(ex["coverage"]))
    x, m = net.network_input(torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ms)))
    y = net.encode(torch.from_numpy(np.stack(ys)).permute(0, 3, 1, 2))
    return x, m, y, cov


def log_l1(pred: np.ndarray, truth: np.ndarray) -> float:
    """Solid-angle-weighted mean |log1p(pred) - log1p(truth)| (mean over RGB) of two (H, W, 3)
    maps: the network's loss without the hole weighting, in natural-log units."""
    w = cv.solid_angles(*truth.shape[:2])[:, None]
    d = np.abs(np.log1p(np.maximum(pred, 0)) - np.log1p(np.maximum(truth, 0))).mean(axis=-1)
    return float((d * w).sum() / (w.sum() * truth.shape[1]))


def held_out_log_l1(model: "NIPlusPlus", queries: list[Query], mean_rgb: np.ndarray, *,
                    figure: Path | None = None, white: float = 1.0) -> dict:
    """At the test split's destination cameras (never used to train or choose anything): the
    mean log_l1 of ni++ against the true map, beside the same warp with its holes filled by a
    constant colour (what the network adds) and that colour alone. With
    `figure`, a PNG of the first FIGURE_ROWS queries (true map | warp, holes black | ni++),
    tone-mapped with the dataset's white point, whose path is returned under "files".
    Empty when the split has no pairs."""
    if not queries:
        return {}
    from cuboidmaps.labeling.model_inputs import tone_map

    scores = {"test_log_l1": [], "test_log_l1_warp_mean_fill": [], "test_log_l1_mean": []}
    rows = []
    for q in queries:
        truth = dest_pano_envmap(q, *OUTPUT)
        w = model.warp(q)
        pred = model.predict(q)
        scores["test_log_l1"].append(log_l1(pred, truth))
        scores["test_log_l1_warp_mean_fill"].append(log_l1(np.where(w.mask[..., None], w.rgb, mean_rgb), truth))
        scores["test_log_l1_mean"].append(log_l1(np.broadcast_to(mean_rgb, truth.shape), truth))
        if len(rows) < FIGURE_ROWS:
            rows.append(np.concatenate([tone_map(m, white) for m in (truth, w.rgb, pred)], axis=1))
    out = {k: round(float(np.mean(v)), 4) for k, v in scores.items()} | {"test_queries": len(queries)}
    if figure is not None:
        with durable.atomic_path(figure, suffix=".png") as tmp:  # fsynced, renamed; removed on failure
            if not cv2.imwrite(str(tmp), np.concatenate(rows, axis=0)[..., ::-1]):
                raise OSError(errno.EIO, "cannot write the PNG (full disk?)", str(figure))
        out["files"] = [str(figure)]
    return out


def augment(x, m, y, gen: torch.Generator):
    """A batch turned about the vertical by a random number of columns and mirrored with
    probability 1/2, per example, from the epoch's generator: the world-aligned maps' own
    symmetries (any heading, either handedness), the same for input, mask and target."""
    xs, mss, ys = [], [], []
    for i in range(len(x)):
        shift = int(torch.randint(0, x.shape[-1], (1,), generator=gen))
        flip = bool(torch.rand(1, generator=gen) < 0.5)
        parts = [torch.roll(t[i], shift, dims=-1) for t in (x, m, y)]
        if flip:
            parts = [t.flip(-1) for t in parts]
        xs.append(parts[0])
        mss.append(parts[1])
        ys.append(parts[2])
    return torch.stack(xs), torch.stack(mss), torch.stack(ys)


def masked_log_loss(pred, target, mask, weights, hole_weight: float):
    """L1 in log-HDR over the whole map, each pixel weighted by its solid angle and by
    hole_weight where the warp saw nothing (the pixels the network must invent; Liu et al.'s 6)."""
    w = weights * (mask + hole_weight * (1.0 - mask))
    return ((pred - target).abs() * w).sum() / (w.sum() * pred.shape[1])
