"""The one method interface: a query in, an HDR environment map at its point out.

A *query* is a pair (a source panorama with depth and pose, the crop through the passageway, the
passageway) and a 3D point in the destination space (world metres, z up). A *method* answers it
with an environment map at that point: (H, W, 3) float32, linear radiance >= 0 in the dataset's
stored HDR units, in the kernel's equirect convention (cuboidmaps.conventions), world-aligned
(column 0.5 W looks along world +x, the top row along +z), whatever the method's own frame.

Methods are found by name through `REGISTRY` ("module:Class", imported only when asked for), so
`cuboidmaps methods`, `train`, `predict`, `evaluate`, the leaderboard and the demo loop over the
registry, never over hard-coded names. Each method class declares a `MethodInfo`: its inputs
(which of `INPUTS`), whether it trains, its output size, and whether it reads the truth (only
references may: `cuboid-gt`, `ground-truth`).

A trainable method implements `train(dataset, pairs, run_dir, options) -> dict` (writes the run
folder, resumes an interrupted one) and `load(run_dir) -> Method`; every method implements
`predict(query) -> (H, W, 3) float32`. Methods that do not train are built with `create(options)`.
"""
from __future__ import annotations

import difflib
import importlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar, Mapping

import numpy as np

from cuboidmaps import hdrio, schema
from cuboidmaps.errors import CuboidmapsError, UsageError

#: What a method may read from a query. "labels" is the destination's labels row (label_*
#: columns of pairs.parquet); "truth" is the synthetic generator's truth (true maps, scenes).
INPUTS = ("ldr_crop", "hdr_crop", "panorama", "depth", "pose", "passageway", "point", "labels", "truth")
TRUTH_INPUTS = ("labels", "truth")


@dataclass(frozen=True)
class MethodInfo:
    """What a method is and what it needs.

    inputs: subset of INPUTS it reads; trains: whether `train` must run before `predict`;
    output: (H, W) of the maps it returns (the harness resizes nothing it did not declare);
    reads_truth: True only for references that read labels or the generator's truth;
    description: one line for `cuboidmaps methods`; reference: the paper or source it follows.
    """
    inputs: tuple[str, ...]
    trains: bool
    output: tuple[int, int] = (128, 256)
    reads_truth: bool = False
    description: str = ""
    reference: str = ""
    kind: str = "baseline"  # "model" (ours), "baseline", "adapter" or "reference"

    def __post_init__(self):
        bad = [i for i in self.inputs if i not in INPUTS]
        if bad:
            raise ValueError(f"MethodInfo.inputs: unknown {bad}; expected a subset of {INPUTS}")
        if any(i in TRUTH_INPUTS for i in self.inputs) and not self.reads_truth:
            raise ValueError("MethodInfo: a method that reads labels or truth must say reads_truth=True")

    def to_json(self) -> dict:
        return {"inputs": list(self.inputs), "trains": self.trains, "output": list(self.output),
                "reads_truth": self.reads_truth, "description": self.description,
                "reference": self.reference, "kind": self.kind}


@dataclass(frozen=True)
class Query:
    """One query: a pairs.parquet row and a point in the destination space.

    query_id: unique id (str); dataset: the dataset root; pairs_dir: the folder holding
    pairs.parquet (crop paths in the row are relative to it); pair: the row as a dict (its
    label_* columns are reachable only through `labels()`); point: (3,) float64 world metres.
    Images load lazily and are cached on the query object.
    """
    query_id: str
    dataset: Path
    pairs_dir: Path
    pair: Mapping[str, Any]
    point: tuple[float, float, float]
    extra: Mapping[str, Any] = field(default_factory=dict)  # the queries.parquet row, when there is one

    @property
    def home(self) -> str:
        return str(self.pair["home"])

    @property
    def point_array(self) -> np.ndarray:
        return np.asarray(self.point, dtype=np.float64)

    @property
    def difficulty(self) -> str:
        return str(self.pair.get("difficulty", ""))

    @property
    def source_dir(self) -> Path:
        return self.dataset / schema.HOMES_DIR / self.home / schema.PANOS_DIR / str(self.pair["source"])

    @cached_property
    def crop_ldr(self) -> np.ndarray:
        """(S, S, 3) uint8 RGB, the LDR crop centred on the passageway (docs/pairs.md)."""
        import cv2
        path = self.pairs_dir / str(self.pair["crop_ldr"])
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise CuboidmapsError(path, "crop_ldr", "missing or not a readable PNG")
        return np.ascontiguousarray(img[..., ::-1])

    @cached_property
    def crop_hdr(self) -> np.ndarray:
        """(S, S, 3) float32 linear HDR crop."""
        return hdrio.read_rgb(self.pairs_dir / str(self.pair["crop_hdr"]))

    @cached_property
    def panorama(self) -> np.ndarray:
        """(H, W, 3) float32 the source panorama, linear HDR."""
        return hdrio.read_rgb(self.source_dir / schema.RGB_EXR, allow_nonfinite=True)

    @cached_property
    def depth(self) -> np.ndarray:
        """(H, W) float32 metres along each ray of the source panorama (inf: no hit)."""
        return hdrio.read_depth(self.source_dir / schema.DEPTH_EXR, allow_nonfinite=True)

    @cached_property
    def pose(self) -> np.ndarray:
        """(4, 4) float64 camera-to-world of the source panorama."""
        return schema.load_pose(self.source_dir)

    @cached_property
    def home_plan(self) -> schema.Home:
        return schema.load_home(self.dataset / schema.HOMES_DIR / self.home)

    @cached_property
    def passageway(self):
        """The schema.Passageway the pair looks through."""
        for f in self.home_plan.floors:
            for p in f.passageways:
                if p.id == self.pair["passageway"]:
                    return p
        raise CuboidmapsError(self.dataset / schema.HOMES_DIR / self.home / schema.HOME_JSON, "passageways",
                              f"no passageway {self.pair['passageway']!r}")

    @property
    def anchor(self) -> np.ndarray:
        """(3,) world metres: the passageway's base under its centre (docs/pairs.md)."""
        return np.array([float(self.pair[f"anchor_{c}"]) for c in "xyz"])

    def labels(self) -> dict:
        """The destination's labels row seen through this passageway (label_* columns, prefix
        removed). Only methods whose MethodInfo says reads_truth may call this."""
        return {k[len("label_"):]: v for k, v in self.pair.items() if k.startswith("label_")}


class Method:
    """Base class of every method. Subclasses set `name` and `info` and implement `predict`."""
    name: ClassVar[str] = ""
    info: ClassVar[MethodInfo]
    #: preset ("tiny", "demo") -> the options the demo uses (`train` options for a method that
    #: trains, `create` options for one that does not), so the whole demo keeps its time budget.
    demo_options: ClassVar[dict[str, dict]] = {}

    @classmethod
    def create(cls, options: Mapping[str, Any] | None = None) -> "Method":
        """A ready method that needs no training (adapters, references)."""
        if cls.info.trains:
            raise UsageError(None, "--method", f"{cls.name} trains: run `cuboidmaps train DATASET --method "
                                               f"{cls.name} --out RUN`, then `cuboidmaps predict RUN DATASET`")
        return cls(**dict(options or {}))

    @classmethod
    def train(cls, dataset: Path, pairs_dir: Path, run_dir: Path, options: Mapping[str, Any]) -> dict:
        """Train on the training split of pairs_dir/pairs.parquet into run_dir (config.json,
        checkpoints); rerunning resumes. Returns the summary the CLI prints."""
        raise UsageError(None, "--method", f"{cls.name} does not train")

    @classmethod
    def load(cls, run_dir: Path) -> "Method":
        raise UsageError(run_dir, "RUN", f"{cls.name} has no run folder to load (it does not train): predict "
                                         f"with `cuboidmaps predict --method {cls.name} DATASET --out PRED`")

    def predict(self, query: Query) -> np.ndarray:  # pragma: no cover - interface
        """(H, W, 3) float32, linear radiance >= 0, world-aligned equirect at query.point."""
        raise NotImplementedError

    def prepare(self, queries: list[Query]) -> None:
        """Called once with all the queries before `predict` is called on each: a method whose
        answers are cheaper in a batch (the ground-truth reference renders a home's true maps in
        one Blender job) does that work here. Nothing by default."""

    def representation(self, query: Query) -> dict | None:
        """A JSON-able form of what the method predicted for the query's pair, when it has one
        (the cuboid model: its CuboidMap JSON placed at the anchor); `predict` writes it beside
        the map. None by default."""
        return None


#: name -> "module:Class". Each method module's issue adds its line.
REGISTRY: dict[str, str] = {
    "cuboid": "cuboidmaps.baselines.cuboid.method:CuboidMethod",
    "ni++": "cuboidmaps.baselines.ni.method:NIPlusPlus",
    "source-panorama": "cuboidmaps.baselines.references:SourcePanorama",
    "cuboid-gt": "cuboidmaps.baselines.references:CuboidGT",
    "ground-truth": "cuboidmaps.baselines.references:GroundTruth",
    "constant-ambient": "cuboidmaps.baselines.references:ConstantAmbient",
    "equirect-folder": "cuboidmaps.baselines.adapters:EquirectFolder",
    "lighthouse": "cuboidmaps.baselines.adapters:Lighthouse",
    "li2020": "cuboidmaps.baselines.adapters:Li2020",
    "parametric-lights": "cuboidmaps.baselines.parametric.method:ParametricLights",
    "local-sh": "cuboidmaps.baselines.sh.method:LocalSH",
}


def register(name: str, target: str) -> None:
    if name in REGISTRY and REGISTRY[name] != target:
        raise ValueError(f"method {name!r} registered twice ({REGISTRY[name]} and {target})")
    REGISTRY[name] = target


def names() -> list[str]:
    return sorted(REGISTRY)


def nearest(name: str, choices) -> list[str]:
    return difflib.get_close_matches(name, list(choices), n=3, cutoff=0.4)


def get(name: str) -> type[Method]:
    """The method class registered as `name`; an unknown name is a usage error naming the
    nearest registered names."""
    if name not in REGISTRY:
        near = nearest(name, REGISTRY)
        hint = f"; did you mean {', '.join(near)}?" if near else f"; known: {', '.join(names())}"
        raise UsageError(None, "--method", f"unknown method {name!r}{hint}")
    mod, cls = REGISTRY[name].split(":")
    return getattr(importlib.import_module(mod), cls)


def check_map(m: np.ndarray, info: MethodInfo, name: str, query_id: str) -> np.ndarray:
    """Checks a method's output against its declaration: (H, W, 3) float32, finite, >= 0."""
    where = f"method {name}"
    if not isinstance(m, np.ndarray) or m.shape != (*info.output, 3):
        raise CuboidmapsError(None, where, f"query {query_id}: expected a map of shape {(*info.output, 3)}, "
                                           f"got {getattr(m, 'shape', type(m).__name__)}")
    m = np.asarray(m, dtype=np.float32)
    if not np.isfinite(m).all() or (m < 0).any():
        bad = int((~np.isfinite(m)).sum() + (m < 0).sum())
        raise CuboidmapsError(None, where, f"query {query_id}: {bad} values not finite or negative")
    return m

