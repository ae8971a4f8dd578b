"""The cuboid model's data: label layout, pairs.parquet rows as class vectors, crops as tensors.

Tasks (thesis §3.3.2, Table 4.1), in `TASKS` order, each one entry of a pair's label vector
(int64, -1 = no label: the loss and the scorer skip it):
    size                          label_size_class                         k classes
    ambient  x 6 faces            label_<face>_ambient_class               k classes
    light    x 5 (no floor)       label_<face>_light (bool)                2 classes (no, yes)
    strength x 5                  label_<face>_light_strength_class        k classes, only where lit
    light_size x 5                label_<face>_light_size_class            k classes, only where lit
with faces viewer-relative (floor, ceiling, front, back, left, right; pairs.parquet's label_*
columns) and k the bins' class count (bins.json "k", 3 in the thesis).

Images: the LDR crop (uint8 PNG, as in the thesis) or, with input="hdr", the HDR crop (EXR)
as log1p(hdr / HDR_SCALE), both resized once to the input size (area filter) and kept in memory:
the demo's 214 training crops at 224 px are 32 MB as uint8 (the thesis's 11750 would be 1.8 GB).
A horizontal flip mirrors the image and swaps the left and right labels (`FLIP_PERMUTATION`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from cuboidmaps import hdrio
from cuboidmaps.labeling.classes_to_cuboid import Bins
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.labeling import bins as lbins

from ..queries import PAIRS_PARQUET, pair_id, read_pairs

FACES = ("front", "back", "left", "right", "ceiling", "floor")  # Table 4.1's column order
LIGHT_FACES = ("front", "back", "left", "right", "ceiling")
#: (parameter, face) per label-vector entry; parameter in PARAMETERS.
TASKS: tuple[tuple[str, str], ...] = (
    (("size", "size"),)
    + tuple(("ambient", f) for f in FACES)
    + tuple(("light", f) for f in LIGHT_FACES)
    + tuple(("strength", f) for f in LIGHT_FACES)
    + tuple(("light_size", f) for f in LIGHT_FACES))
PARAMETERS = ("size", "light", "strength", "light_size", "ambient")
#: Table 4.1's row names.
PARAMETER_TITLES = {"size": "Cuboid Size", "light": "Presence of Light", "strength": "Light Strength",
                    "light_size": "Light Size", "ambient": "Ambient"}
#: Parameters whose label exists only where the face holds a light (masked loss and scoring).
MASKED = ("strength", "light_size")
#: HDR input scaling: log1p(hdr / HDR_SCALE); 1000 HDR units puts the thesis's ambient bins
#: (250 .. 3500) at 0.2 .. 1.5 and its light strengths (14000 .. 42500) at 2.7 .. 3.8.
HDR_SCALE = 1000.0
#: ImageNet statistics (torchvision checkpoints are trained on them; harmless from scratch).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def task_index(parameter: str, face: str) -> int:
    return TASKS.index((parameter, face))


def _flip_permutation() -> np.ndarray:
    swap = {"left": "right", "right": "left"}
    return np.array([task_index(p, swap.get(f, f)) for p, f in TASKS], dtype=np.int64)


#: label vector of the mirrored image = label[FLIP_PERMUTATION].
FLIP_PERMUTATION = _flip_permutation()


def label_column(parameter: str, face: str) -> str:
    if parameter == "size":
        return "label_size_class"
    suffix = {"ambient": "ambient_class", "light": "light", "strength": "light_strength_class",
              "light_size": "light_size_class"}[parameter]
    return f"label_{face}_{suffix}"


@dataclass(frozen=True)
class LabelSpace:
    """Class counts per parameter and the bins that turn classes into values.

    classes: {parameter: number of classes}; bins: labeling.classes_to_cuboid.Bins
    (cuboid_from_classes);
    bins_json: the labelling stage's bins.json as read (recorded in the run config);
    path: where bins.json was read."""
    classes: dict
    bins: Bins
    bins_json: dict
    path: str

    def n_classes(self, parameter: str) -> int:
        return self.classes[parameter]


def default_labels_dir(dataset: str | Path, pairs_dir: str | Path) -> Path:
    """The labels folder that goes with a pairs folder: the one beside it holding bins.json
    (DATASET/derived/labels beside DATASET/derived/pairs; the demo's out/labels beside
    out/pairs), else DATASET/derived/labels."""
    beside = Path(pairs_dir).parent / "labels"
    if (beside / lbins.BINS_JSON).is_file():
        return beside
    return Path(dataset) / "derived" / "labels"


def load_label_space(labels_dir: str | Path) -> LabelSpace:
    """bins.json of a labels folder (labeling.bins parses and checks it;
    labeling.classes_to_cuboid.Bins takes the values); CuboidmapsError naming the file and
    field for a bad one."""
    path = Path(labels_dir) / lbins.BINS_JSON
    binset = lbins.load_bins(path)
    need = ("cuboid_dimension", "ambient", "light_strength", "wall_light_size", "ceiling_light_size")
    missing = [n for n in need if n not in binset.parameters]
    if missing:
        raise CuboidmapsError(path, f"parameters.{missing[0]}", "missing: the model needs bins for every parameter")
    k = {n: len(binset[n].values) for n in need}
    # one light-size head serves walls and ceiling; load_bins already refuses a parameter without
    # exactly k values, so the two counts agree for any bins.json it accepts
    assert k["wall_light_size"] == k["ceiling_light_size"], k
    j = binset.to_json()
    classes = {"size": k["cuboid_dimension"], "ambient": k["ambient"], "light": 2,
               "strength": k["light_strength"], "light_size": k["wall_light_size"]}
    return LabelSpace(classes=classes, bins=Bins.from_json(j, str(path)), bins_json=j, path=str(path))


def label_matrix(pairs: pd.DataFrame, space: LabelSpace, path: str | Path) -> np.ndarray:
    """(N, len(TASKS)) int64 class labels of the pairs (-1: no label); CuboidmapsError naming
    pairs.parquet, the column and the pair for a missing column or a class outside the bins."""
    out = np.full((len(pairs), len(TASKS)), -1, dtype=np.int64)
    ids = [pair_id(r) for r in pairs[["home", "source", "passageway", "dest_room"]].to_dict("records")]
    for j, (prm, face) in enumerate(TASKS):
        col = label_column(prm, face)
        if col not in pairs:
            raise CuboidmapsError(path, col, "missing column: pairs.parquet has no labels of this face")
        raw = pairs[col]
        if prm == "light":
            vals = pd.to_numeric(raw.map(lambda v: None if v is None else float(bool(v))), errors="coerce")
        else:
            vals = pd.to_numeric(raw, errors="coerce")
        v = vals.to_numpy(dtype=np.float64)
        bad_type = raw.notna().to_numpy() & ~np.isfinite(v)
        if bad_type.any():
            i = int(np.argmax(bad_type))
            raise CuboidmapsError(path, col, f"pair {ids[i]}: {raw.iloc[i]!r} is not a class index")
        if prm in MASKED:  # a label only where the face is lit
            lit = pairs[label_column("light", face)].fillna(False).astype(bool).to_numpy()
            v = np.where(lit, v, np.nan)
        ok = np.isfinite(v)
        n = space.n_classes(prm)
        bad = ok & ((v < 0) | (v >= n) | (v != np.round(v)))
        if bad.any():
            i = int(np.argmax(bad))
            raise CuboidmapsError(path, col, f"pair {ids[i]}: class {v[i]:g} outside the bins' 0..{n - 1} "
                                             f"(bins.json of another labelling?)")
        if prm in ("size", "ambient", "light") and not ok.all():
            i = int(np.argmax(~ok))
            raise CuboidmapsError(path, col, f"pair {ids[i]}: no class (every pair needs one)")
        out[ok, j] = v[ok].astype(np.int64)
    return out


def read_crop(pairs_dir: Path, rel: str, kind: str, size: int) -> np.ndarray:
    """(3, size, size) uint8 (ldr) or float32 log1p(hdr / HDR_SCALE) (hdr), area-resized;
    CuboidmapsError naming the crop file for a missing or unreadable one."""
    import cv2
    path = Path(pairs_dir) / rel
    field = "crop_ldr" if kind == "ldr" else "crop_hdr"
    if kind == "ldr":
        img = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
        if img is None:
            raise CuboidmapsError(path, field, "missing or not a readable PNG")
        img = np.ascontiguousarray(img[..., ::-1])
    else:
        if not path.is_file():
            raise CuboidmapsError(path, field, "missing crop")
        img = hdrio.read_rgb(path)
        if (img < 0).any():
            raise CuboidmapsError(path, field, "negative radiance")
    if img.shape[0] != size or img.shape[1] != size:
        img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    if kind == "hdr":
        img = np.log1p(img.astype(np.float32) / HDR_SCALE)
    return np.ascontiguousarray(img.transpose(2, 0, 1))


def as_float(batch: torch.Tensor) -> torch.Tensor:
    """(B, 3, S, S) uint8 LDR -> float32 in [0, 1]; float32 (HDR, already log) as is."""
    return batch.float() / 255.0 if batch.dtype == torch.uint8 else batch.float()


def normalise(batch: torch.Tensor, stats: dict | None = None) -> torch.Tensor:
    """(B, 3, S, S) crops -> float32 network input: `as_float`, then per channel (x - mean) / std
    with stats {"mean": (3,), "std": (3,)} (`channel_stats` of the fitting crops, recorded in the
    run's config) or, without stats, ImageNet's for LDR and nothing for HDR (the thesis's setup)."""
    x = as_float(batch)
    if stats is None:
        if batch.dtype != torch.uint8:
            return x
        stats = {"mean": IMAGENET_MEAN, "std": IMAGENET_STD}
    mean = torch.tensor(stats["mean"], dtype=torch.float32).view(1, 3, 1, 1)
    std = torch.tensor(stats["std"], dtype=torch.float32).view(1, 3, 1, 1)
    return (x - mean) / std


def channel_stats(images: torch.Tensor) -> dict:
    """{"mean": [3 floats], "std": [3 floats]} per channel over (N, 3, S, S) crops (uint8 LDR as
    [0, 1], HDR as its log values), float64 sums; std floored at 1e-6 (a flat channel)."""
    x = as_float(images).double()
    mean = x.mean(dim=(0, 2, 3))
    std = x.std(dim=(0, 2, 3)).clamp_min(1e-6)
    return {"mean": [float(v) for v in mean], "std": [float(v) for v in std]}


def jitter_batch(x: torch.Tensor, amount: float, gen: torch.Generator) -> torch.Tensor:
    """Random zoom-in crops of a float (B, 3, S, S) batch, resized back to S (bilinear): per
    image a square of side s * S, s uniform in [1 - amount, 1], at a uniform position inside
    the crop. The labels stay right: the crop stays centred on the passageway within
    (1 - s) / 2 of its width and nothing outside the original crop comes in (no flip, no rotation:
    left / right, ceiling / floor keep their places)."""
    import torch.nn.functional as F
    b = x.shape[0]
    s = 1.0 - amount * torch.rand(b, generator=gen)
    t = (torch.rand(b, 2, generator=gen) * 2.0 - 1.0) * (1.0 - s)[:, None]
    theta = torch.zeros(b, 2, 3)
    theta[:, 0, 0] = s
    theta[:, 1, 1] = s
    theta[:, :, 2] = t
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)


class PairsDataset(torch.utils.data.Dataset):
    """Pairs of one split: item i -> (image (3, S, S) uint8 or float32, labels (len(TASKS),) int64).

    Every crop is read and checked when the dataset is built (a bad crop stops training before
    the run folder is written), resized to `size` and kept in memory."""

    def __init__(self, pairs_dir: str | Path, space: LabelSpace, *, split: str | None, size: int,
                 input_kind: str = "ldr", progress: bool = False):
        from tqdm import tqdm
        self.pairs_dir = Path(pairs_dir)
        table = read_pairs(self.pairs_dir)
        if split is not None:
            table = table[table["split"] == split]
        # a fixed order whatever the parquet's row order: same data, same batches
        table = table.assign(_id=[pair_id(r) for r in table.to_dict("records")]).sort_values("_id")
        self.table = table.reset_index(drop=True)
        self.ids = list(self.table["_id"])
        self.labels = torch.from_numpy(label_matrix(self.table, space, self.pairs_dir / PAIRS_PARQUET))
        col = "crop_ldr" if input_kind == "ldr" else "crop_hdr"
        imgs = [read_crop(self.pairs_dir, str(r), input_kind, size)
                for r in tqdm(self.table[col], desc=f"crops {split}", unit="crop", disable=not progress)]
        dtype = np.uint8 if input_kind == "ldr" else np.float32
        self.images = torch.from_numpy(np.stack(imgs).astype(dtype)) if imgs else torch.zeros((0, 3, size, size))
        self.difficulty = list(self.table["difficulty"].astype(str))

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, i: int):
        return self.images[i], self.labels[i]


def flip_batch(images: torch.Tensor, labels: torch.Tensor, flip: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mirror the images where flip (B,) bool is set and swap their left / right labels."""
    if not bool(flip.any()):
        return images, labels
    images = images.clone()
    labels = labels.clone()
    images[flip] = torch.flip(images[flip], dims=[3])
    labels[flip] = labels[flip][:, torch.from_numpy(FLIP_PERMUTATION)]
    return images, labels


def class_weights(labels: torch.Tensor, space: LabelSpace) -> list[torch.Tensor]:
    """Per task, (k,) float32 weights n / (k * (count + 1)) from the training labels
    ("balanced" class weighting; +1 keeps an unseen class finite)."""
    out = []
    for j, (prm, _face) in enumerate(TASKS):
        k = space.n_classes(prm)
        y = labels[:, j]
        y = y[y >= 0]
        counts = torch.bincount(y, minlength=k).float()
        n = float(max(len(y), 1))
        out.append(n / (k * (counts + 1.0)))
    return out


def majority_classes(labels: torch.Tensor | np.ndarray, space: LabelSpace) -> np.ndarray:
    """(len(TASKS),) int64: per task the most frequent training class (ties: the lower class)."""
    y = np.asarray(labels)
    out = np.zeros(len(TASKS), dtype=np.int64)
    for j, (prm, _f) in enumerate(TASKS):
        v = y[:, j]
        v = v[v >= 0]
        if v.size:
            out[j] = int(np.argmax(np.bincount(v, minlength=space.n_classes(prm))))
    return out


def view_direction(passageway_segment, source_position) -> np.ndarray:
    """(2,) world unit vector: the passageway's horizontal normal pointing away from the source
    camera, i.e. the direction the viewer looks into the destination (front wall = the
    passageway's wall)."""
    a, b = (np.asarray(p, dtype=np.float64)[:2] for p in passageway_segment)
    n = np.array([-(b - a)[1], (b - a)[0]])
    n /= math.hypot(*n)
    if n @ ((a + b) / 2 - np.asarray(source_position, dtype=np.float64)[:2]) < 0:
        n = -n
    return n


def subset(ds: PairsDataset, rows: np.ndarray) -> PairsDataset:
    """A PairsDataset of ds's rows `rows` ((n,) int64 indices, in the given order): the same
    in-memory crops, labels, ids and difficulties; nothing is read again."""
    rows = np.asarray(rows, dtype=np.int64)
    out = PairsDataset.__new__(PairsDataset)
    out.pairs_dir = ds.pairs_dir
    out.table = ds.table.iloc[rows].reset_index(drop=True)
    out.ids = [ds.ids[i] for i in rows]
    idx = torch.from_numpy(rows)
    out.labels = ds.labels[idx]
    out.images = ds.images[idx]
    out.difficulty = [ds.difficulty[i] for i in rows]
    return out


def validation_homes(homes, fraction: float, seed: int) -> list[str]:
    """The training homes held out for validation: round(fraction * n) of the n distinct homes
    (at least 1 when fraction > 0, at most n - 1), drawn by a NumPy generator seeded from
    `seed` over the sorted home names, so the same seed holds out the same homes. Returned
    sorted; [] when fraction is 0. By home, not by pair: pairs of one home share its rooms and
    lights, so a pair-level split would validate on near-copies of training pairs."""
    names = sorted({str(h) for h in homes})
    if fraction <= 0:
        return []
    n_val = min(max(1, int(round(fraction * len(names)))), len(names) - 1)
    if n_val < 1:
        return []
    rng = np.random.default_rng(int(seed))
    return sorted(names[i] for i in rng.permutation(len(names))[:n_val])


def log_prior(labels: torch.Tensor | np.ndarray, space: LabelSpace) -> list[np.ndarray]:
    """Per TASKS entry, (k,) float64 log class frequencies of the labelled entries with
    add-one smoothing: log((count + 1) / (n + k)). Its argmax is majority_classes's class
    (ties: the lower class in both)."""
    y = np.asarray(labels)
    out = []
    for j, (prm, _f) in enumerate(TASKS):
        k = space.n_classes(prm)
        v = y[:, j]
        v = v[v >= 0]
        counts = np.bincount(v, minlength=k).astype(np.float64)
        out.append(np.log((counts + 1.0) / (v.size + k)))
    return out
