"""References: the maps every method is measured against, bounds on what is possible.

- `source-panorama`: the source panorama as it is, rotated to world alignment (its pose) and
  area-filtered to 128 x 256. What "no method at all" gives: the light where the picture was
  taken, not where the object stands.
- `cuboid-gt`: the cuboid from ground-truth labels (the destination's labels row through the
  pair's passageway, `labeling.to_cuboidmap.cuboidmap_from_row`) rendered at the point: the
  representation's ceiling, the thesis's "cuboid maps from ground-truth labels". Reads the labels.
- `ground-truth`: the true map at the point, rendered by Cycles in the generator's own scene
  (`datasets.synthetic.truth_renders.true_envmaps`, in `prepare`, cached): a sanity zero for
  every map metric. Synthetic datasets made by `cuboidmaps synth` only; refused elsewhere.
- `constant-ambient`: one constant map, the training split's mean radiance (solid-angle weighted
  over the destination panoramas the training queries sit in, contract 2). It trains through the
  project's one training loop (`training.run_training`): a (3,) parameter and the weighted L2
  loss, whose minimiser (the mean) one SGD step of rate 1/2 reaches exactly.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import hdrio, provenance, schema
from cuboidmaps.cuboidmap import render_envmap
from cuboidmaps.envmap import panorama_as_map
from cuboidmaps.errors import CuboidmapsError, UsageError

from .method import Method, MethodInfo, Query

OUTPUT = (128, 256)
#: Where the ground-truth reference caches its renders, under the dataset (like derived/labels).
TRUTH_CACHE = Path("derived") / "truth_envmaps"


def _refuse_options(name: str, options: Mapping[str, Any], known: tuple[str, ...] = ()) -> None:
    unknown = sorted(set(options) - set(known))
    if unknown:
        hint = f"; known: {', '.join(known)}" if known else "; it takes none"
        raise UsageError(None, "--option", f"{name}: unknown option(s) {', '.join(unknown)}{hint}")


def _int_option(options: Mapping[str, Any], name: str, default: int, least: int | None) -> int:
    """options[name] (default `default`) as an int; UsageError naming `--option NAME` for a
    non-integer (true, 1.5, "abc") or one below `least`: refused before anything is written."""
    v = options.get(name, default)
    if isinstance(v, bool) or not isinstance(v, int) or (least is not None and v < least):
        raise UsageError(None, f"--option {name}", f"expected an integer{f' >= {least}' if least is not None else ''}, "
                                                   f"got {v!r}")
    return v


class SourcePanorama(Method):
    name = "source-panorama"
    info = MethodInfo(inputs=("panorama", "pose"), trains=False, output=OUTPUT, kind="reference",
                      description="the source panorama, unchanged but rotated to world alignment",
                      reference="thesis §4 (the panorama a method starts from)")

    def __init__(self, **options):
        _refuse_options(self.name, options)

    def predict(self, query: Query) -> np.ndarray:
        pano = query.panorama
        if not np.isfinite(pano).all():
            raise CuboidmapsError(query.source_dir / schema.RGB_EXR, "RGB",
                                  f"{int((~np.isfinite(pano)).sum())} non-finite values")
        return np.maximum(panorama_as_map(pano, query.pose, *self.info.output), 0.0)


def labels_cuboid(query: Query):
    """The CuboidMap of the query's destination labels (the pair's label_* columns: the labels row
    seen through this passageway, faces named front / back / left / right from its forward)."""
    from cuboidmaps.labeling.to_cuboidmap import cuboidmap_from_row

    row = dict(query.labels())
    row.setdefault("home", query.home)
    row.setdefault("room", str(query.pair.get("dest_room", "")))
    return cuboidmap_from_row(row)


class CuboidGT(Method):
    name = "cuboid-gt"
    info = MethodInfo(inputs=("labels", "point"), trains=False, output=OUTPUT, reads_truth=True, kind="reference",
                      description="the cuboid from ground-truth labels rendered at the point (the "
                                  "representation's ceiling)",
                      reference="thesis §4 (cuboid maps from ground-truth labels)")

    def __init__(self, **options):
        _refuse_options(self.name, options)

    def predict(self, query: Query) -> np.ndarray:
        return render_envmap(labels_cuboid(query), query.point_array, *self.info.output)

    def representation(self, query: Query) -> dict:
        return labels_cuboid(query).to_json()


# ---------------------------------------------------------------- ground truth
def has_generator_scene(dataset: Path) -> bool:
    """Whether the dataset was made by `cuboidmaps synth` (its dataset.json names the generator
    whose scenes the truth renders rebuild; the renderer checks its version too)."""
    meta = schema.load_dataset_meta(dataset)
    gen = meta.extra.get("generator")
    return meta.source == "synthetic" and isinstance(gen, Mapping) and gen.get("name") == "cuboidmaps synth"


class GroundTruth(Method):
    name = "ground-truth"
    info = MethodInfo(inputs=("truth", "point"), trains=False, output=OUTPUT, reads_truth=True, kind="reference",
                      description="the true map at the point, rendered by Cycles in the generator's scene "
                                  "(synthetic datasets only)",
                      reference="contract 6 (datasets/synthetic/truth_renders.py)")
    options_known = ("cache", "samples", "executor", "workers")
    # the demo's truth at fewer samples: its maps light objects rendered at 16 spp anyway
    demo_options = {"tiny": {"samples": 8}, "demo": {"samples": 32}}

    def __init__(self, **options):
        _refuse_options(self.name, options, self.options_known)
        self.cache = Path(options["cache"]) if options.get("cache") else None
        self.samples = int(options.get("samples", 64))
        self.executor = str(options.get("executor", "local"))
        self.workers = int(options.get("workers", 2))
        if self.samples < 1 or self.workers < 1:
            raise UsageError(None, "--option", f"{self.name}: samples and workers must be >= 1")
        self.paths: dict[str, Path] = {}
        self.progress = True

    def cache_dir(self, dataset: Path) -> Path:
        return self.cache if self.cache is not None else \
            Path(dataset) / TRUTH_CACHE / f"w{self.info.output[1]}-s{self.samples}"

    def prepare(self, queries: list[Query]) -> None:
        """Renders (or finds cached) every query's true map, all homes in one call."""
        by_dataset: dict[Path, list[Query]] = {}
        for q in queries:
            by_dataset.setdefault(Path(q.dataset), []).append(q)
        for dataset, qs in by_dataset.items():
            if not has_generator_scene(dataset):
                raise CuboidmapsError(dataset / schema.DATASET_JSON, "generator",
                                      "no generator scene: the true map exists only for synthetic datasets made "
                                      "by `cuboidmaps synth` (use cuboid-gt for the labels' ceiling)")
            try:
                from cuboidmaps.datasets.synthetic.truth_renders import true_envmaps
            except ImportError as e:  # the renderer is another stage's module (contract 6)
                raise CuboidmapsError(None, self.name, f"the truth renderer is not available ({e})") from None

            items = [{"id": q.query_id, "home": q.home, "point": [float(v) for v in q.point]} for q in qs]
            got = true_envmaps(dataset, items, self.cache_dir(dataset), width=self.info.output[1],
                               samples=self.samples, executor=self.executor, workers=self.workers,
                               progress=self.progress)
            self.paths.update({str(k): Path(v) for k, v in got.items()})

    def predict(self, query: Query) -> np.ndarray:
        if query.query_id not in self.paths:
            self.prepare([query])
        path = self.paths.get(query.query_id)
        if path is None:
            raise CuboidmapsError(self.cache_dir(query.dataset), query.query_id, "the truth renderer returned no map")
        m = hdrio.read_rgb(path)
        if m.shape[:2] != self.info.output:
            raise CuboidmapsError(path, "size", f"wrong size: {m.shape[0]}x{m.shape[1]}, expected "
                                                f"{self.info.output[0]}x{self.info.output[1]}")
        return np.maximum(m, 0.0)


# ---------------------------------------------------------------- constant ambient
def map_mean(img: np.ndarray) -> np.ndarray:
    """Solid-angle weighted mean radiance (3,) float64 of an equirect image (H, W, 3): the
    constant map closest to it in the weighted L2 sense (rotation-invariant, so any frame)."""
    img = np.asarray(img, dtype=np.float64)
    w = cv.solid_angles(img.shape[0], img.shape[1])
    return (img.sum(axis=1) * w[:, None]).sum(axis=0) / (w.sum() * img.shape[1])


class ConstantAmbient(Method):
    name = "constant-ambient"
    info = MethodInfo(inputs=(), trains=True, output=OUTPUT, kind="reference",
                      description="one constant map: the training split's mean radiance",
                      reference="the usual lower bound of illumination estimation papers")
    demo_options = {"tiny": {"epochs": 1}, "demo": {"epochs": 1}}
    options_known = ("epochs", "seed", "threads", "progress")

    def __init__(self, mean_rgb, config: dict | None = None):
        self.mean_rgb = np.asarray(mean_rgb, dtype=np.float32).reshape(3)
        self.config = config or {}

    @classmethod
    def train(cls, dataset: Path, pairs_dir: Path, run_dir: Path, options: Mapping[str, Any]) -> dict:
        import torch

        from . import training
        from .queries import training_queries

        _refuse_options(cls.name, {k: v for k, v in options.items() if k not in ("labels", "weights")},
                        cls.options_known)
        dataset, pairs_dir, run_dir = Path(dataset), Path(pairs_dir), Path(run_dir)
        epochs, seed = _int_option(options, "epochs", 1, 1), _int_option(options, "seed", 0, None)
        threads = _int_option(options, "threads", training.DEFAULT_THREADS, 1)
        queries = training_queries(dataset, pairs_dir)
        if not queries:
            raise CuboidmapsError(Path(pairs_dir) / "pairs.parquet", "split", "no training pairs")
        means = {}
        for q in queries:  # one mean per distinct target panorama, read once
            t = q.extra["target"]
            if t not in means:
                pano = np.nan_to_num(hdrio.read_rgb(t, allow_nonfinite=True), nan=0.0, posinf=0.0, neginf=0.0)
                means[t] = map_mean(np.maximum(pano, 0.0))
        targets = torch.tensor(np.stack([means[q.extra["target"]] for q in queries]), dtype=torch.float64)
        config = {"method": cls.name, "dataset": provenance.dataset_identity(dataset),
                  "train_queries": len(queries), "threads": threads,
                  "paths": {"dataset": str(dataset), "pairs": str(pairs_dir)}}

        def build(cfg):
            model = torch.nn.Module()
            model.mean = torch.nn.Parameter(torch.zeros(3, dtype=torch.float64))
            # the loss is quadratic with Hessian 2 I: one step of rate 1/2 lands on its minimiser
            return model, torch.optim.SGD(model.parameters(), lr=0.5), None

        def train_epoch(model, optimizer, epoch, generator):
            optimizer.zero_grad()
            # per-target weighted L2 to a constant = |mean - m|^2 + the target's variance (no gradient)
            loss = ((targets - model.mean) ** 2).sum(dim=1).mean()
            loss.backward()
            optimizer.step()
            m = model.mean.detach()
            return {"loss": float(loss.detach()), "mean_r": float(m[0]), "mean_g": float(m[1]), "mean_b": float(m[2])}

        res = training.run_training(run_dir, config, build, train_epoch, epochs=epochs, seed=seed,
                                    progress=bool(options.get("progress", True)))
        loaded = cls.load(run_dir)
        return {"epochs": res["epochs"], "train_seconds": round(res["train_seconds"], 6),
                "mean_rgb": [round(float(v), 6) for v in loaded.mean_rgb], "train_queries": len(queries),
                "run": str(run_dir)}

    @classmethod
    def load(cls, run_dir: Path) -> "ConstantAmbient":
        import torch

        from . import training

        run_dir = Path(run_dir)
        cfg, probs = schema.read_json(run_dir / training.CONFIG_JSON)
        if probs:
            raise CuboidmapsError.from_problems(probs)
        if not isinstance(cfg, dict) or cfg.get("method") != cls.name:
            raise CuboidmapsError(run_dir / training.CONFIG_JSON, "method", f"not a {cls.name} run")
        model = torch.nn.Module()
        model.mean = torch.nn.Parameter(torch.zeros(3, dtype=torch.float64))
        training.load_weights(run_dir, model)
        mean = model.mean.detach().numpy()
        if not np.isfinite(mean).all() or (mean < 0).any():
            raise CuboidmapsError(run_dir, "mean", f"not a radiance: {mean.tolist()}")
        return cls(mean, cfg)

    def predict(self, query: Query) -> np.ndarray:
        return np.broadcast_to(self.mean_rgb, (*self.info.output, 3)).copy()

    def representation(self, query: Query) -> dict:
        return {"mean_rgb": [float(v) for v in self.mean_rgb]}
