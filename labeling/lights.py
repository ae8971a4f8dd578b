"""Light detection and ambient per face (thesis §3.1.2.2-3.1.2.3; docs/labels.md).

The thesis's detection, read as implemented here (every decision is argued in docs/labels.md):

1. Take the maximum M of the region's scalar values (luminance by default). If M > light_min,
   search for a light at the first pixel (row-major) holding M.
2. The patch starts as the 3x3 square centred on that pixel. While the patch holds at least one
   value >= t = grow_fraction * M (t rounded to float32), the values of the patch above t are
   taken into the light, the whole patch is set to 0 and the patch grows: with the default
   ``growth="centred"`` by one pixel on every side (3x3, 5x5, 7x7, ...); with
   ``growth="literal"`` by one row and one column (3x3, 4x4, 5x5, ...; an even patch reaches one
   further down and to the right than up and to the left).
3. The candidate is a light if it holds at least min_light_fraction of the region's pixels.
4. Repeat on what is left (zeroed patches stay zero) until the maximum no longer exceeds
   light_min: several lights per region, each with its own M and t.

Columns wrap around the equirect seam (a patch that crosses the left edge continues at the right
edge, so a light across the seam is one light); rows are clipped at the poles.

Two implementations return identical candidates, pixel for pixel:

- `method="reference"` is the text transcribed: global argmax over the working image, patches
  checked and zeroed whole, step by step.
- `method="fast"` (default) thresholds the image once at f32(grow_fraction * light_min), the
  lowest t any seed can have, and works on that sparse "bright set" only: pixels below it can
  never be above a seed's t, so they never join a light, never keep a patch growing and never
  seed. The next seed is an argmax over the live seed values (ties: the smaller flat index, as
  numpy's argmax on the whole image). A patch's growth is decided in one step per band of rows
  around the seed: each bright pixel of the band gets its ring index (the patch size at which it
  first enters the patch), a bincount of the live above-t pixels' rings gives the first empty
  ring, and that is exactly where the step-by-step growth stops, because the patch's earlier
  rings are zero when a ring is checked. The band doubles until every pixel that could lie in
  that ring has been seen. Zeroing a patch marks its bright pixels dead.

Inputs are (H, W, 3) scene-linear RGB in the dataset's HDR units. Non-finite pixels (NaN or inf
in any channel) are left out of everything (not light, not ambient, not counted in the face);
negative channel values are clamped to 0. Both are reported (count and first pixel).
"""
from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field, replace

import cv2
import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.schema import THESIS_THRESHOLDS, Thresholds

# ---------------------------------------------------------------- definitions
#: Rec. 709 / sRGB linear-light luminance weights, used for the scalar test by default. A grey
#: pixel (r = g = b = v) has luminance v, so the thesis's grey HDR thresholds keep their meaning.
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)
SCALARS = ("luminance", "max")
GROWTHS = ("centred", "literal")
METHODS = ("fast", "reference")

#: The profile for panoramas of unknown scale: light_min and ambient_max are multiples of the
#: panorama's reference level (the median of its positive finite scalar values). The thesis's
#: 15000 is 12x a typical ambient of 1250 (its middle ambient bin), hence 12.
RELATIVE_THRESHOLDS = Thresholds(name="relative", light_min=12.0, grow_fraction=0.8,
                                 min_light_fraction=0.015, ambient_max=12.0, relative=True)
#: Named threshold profiles (`--profile NAME`); datasets carry theirs in dataset.json.
PROFILES: dict[str, Thresholds] = {"thesis": THESIS_THRESHOLDS, "relative": RELATIVE_THRESHOLDS}
#: The relative profile's reference level is taken on a regular subsample of at most this many
#: pixels (every k-th pixel in row-major order): deterministic, and a median needs no more.
RELATIVE_SAMPLE = 1 << 20
#: A region is reported as saturated when at least this fraction of its pixels share the
#: maximum value (a clipping plateau).
SATURATION_WARN_FRACTION = 0.10


def get_profile(name: str) -> Thresholds:
    """The named thresholds profile (one of PROFILES); CuboidmapsError naming the choices."""
    if name not in PROFILES:
        raise CuboidmapsError(None, "profile", f"unknown thresholds profile {name!r}; expected one of "
                                               f"{', '.join(sorted(PROFILES))}")
    return PROFILES[name]


def check_thresholds(th: Thresholds) -> None:
    """Raise CuboidmapsError (field thresholds.<name>) for values detection cannot use."""
    def bad(f, msg):
        raise CuboidmapsError(None, f"thresholds.{f}", msg)

    for f in ("light_min", "ambient_max", "grow_fraction", "min_light_fraction"):
        v = getattr(th, f)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            bad(f, f"expected a finite number, got {v!r}")
    if th.light_min <= 0:
        bad("light_min", f"must be > 0, got {th.light_min}")
    if th.ambient_max <= 0:
        bad("ambient_max", f"must be > 0, got {th.ambient_max}")
    if not 0 < th.grow_fraction < 1:
        bad("grow_fraction", f"must be in (0, 1), got {th.grow_fraction}")
    if not 0 < th.min_light_fraction <= 1:
        bad("min_light_fraction", f"must be in (0, 1], got {th.min_light_fraction}")
    if not th.relative and not _grow_threshold(th.grow_fraction, th.light_min) > 0:
        bad("light_min", f"grow_fraction * light_min must be a positive float32, got {th.light_min:g}")


# ---------------------------------------------------------------- stray pixels and preparation
@dataclass(frozen=True)
class StrayKind:
    """Pixels of one kind of stray value: how many and the first one (row, col), row-major."""

    count: int
    first: tuple[int, int]

    def to_json(self) -> dict:
        return {"count": self.count, "first": list(self.first)}


@dataclass(frozen=True)
class StrayReport:
    """Stray pixels of a panorama: `kinds` {nan, posinf, neginf, negative: StrayKind} (a pixel
    counts once for each kind it shows in any channel); `excluded`: pixels left out of
    everything (non-finite in any channel), with the first one; negative finite channel values
    are clamped to 0 and the pixel kept."""

    kinds: dict = field(default_factory=dict)
    excluded: StrayKind | None = None

    @property
    def any(self) -> bool:
        return bool(self.kinds)

    def to_json(self) -> dict:
        d = {k: v.to_json() for k, v in self.kinds.items()}
        if self.excluded is not None:
            d["excluded"] = self.excluded.to_json()
        return d

    def messages(self) -> list[str]:
        names = {"nan": "NaN", "posinf": "+inf", "neginf": "-inf", "negative": "negative"}
        out = []
        for k in ("nan", "posinf", "neginf", "negative"):
            if k in self.kinds:
                s = self.kinds[k]
                what = "clamped to 0" if k == "negative" else "left out of lights, ambient and face size"
                out.append(f"{s.count} pixels with {names[k]} values, first at pixel (row {s.first[0]}, "
                           f"col {s.first[1]}): {what}")
        return out


def _first(mask2d: np.ndarray) -> tuple[int, int]:
    i = int(np.argmax(mask2d.ravel()))
    return divmod(i, mask2d.shape[1])


@dataclass
class Prepared:
    """A panorama ready for detection.

    rgb: (H, W, 3) float32, finite, >= 0 (the input itself when it was clean, else a cleaned
    copy with left-out pixels set to 0); scalar: (H, W) float32, the scalar test value
    (luminance or max channel; 0 at left-out pixels); valid: (H, W) bool of the pixels that are
    not left out, or None when all are; stray: what was found; path: for messages.
    """

    rgb: np.ndarray
    scalar: np.ndarray
    valid: np.ndarray | None
    stray: StrayReport
    scalar_mode: str = "luminance"
    path: str = ""
    rgb_sum: np.ndarray | None = None  # (3,) float64 channel sums, filled by channel_sums()
    row_sums: np.ndarray | None = None  # (H,) float64 sums of `scalar` per row (emitter energies)
    scalar_max: float | None = None  # the largest scalar value, when preparation found it
    _reference_level: float | None = field(default=None, repr=False)
    _reference_done: bool = field(default=False, repr=False)
    _bright: dict = field(default_factory=dict, repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        return self.scalar.shape

    def bright(self, floor: np.float32):
        """Pixels of the whole panorama with scalar >= floor (> 0, so never a left-out pixel):
        (flat indices (n,) int64 ascending, values (n,) float32); cached per floor, so that the
        faces of one panorama threshold it once."""
        key = float(floor)
        if key not in self._bright:
            self._bright[key] = _bright_set(self.scalar, None, np.float32(floor))
        return self._bright[key]

    def channel_sums(self) -> np.ndarray:
        """(3,) float64 sums of the R, G, B channels over the whole panorama (cached)."""
        if self.rgb_sum is None:
            tot = np.zeros(3)
            for i in range(0, self.rgb.shape[0], _CHUNK_ROWS):  # by chunks, as the preparation pass
                tot += cv2.sumElems(self.rgb[i:i + _CHUNK_ROWS])[:3]
            self.rgb_sum = tot
        return self.rgb_sum

    def reference_level(self) -> float | None:
        """Median of the positive finite scalar values over a regular subsample of at most
        RELATIVE_SAMPLE pixels (whole panorama); None if no pixel is positive."""
        if not self._reference_done:
            flat = self.scalar.ravel()
            step = max(1, -(-flat.size // RELATIVE_SAMPLE))
            sample = flat[::step]
            sample = sample[sample > 0]
            self._reference_level = float(np.median(sample)) if sample.size else None
            self._reference_done = True
        return self._reference_level


_TO_DIFF = np.array([[1, -1, 0], [0, 1, 0], [0, -1, 1]], np.float32)
_FROM_DIFF = np.array([[LUMINANCE_WEIGHTS[0], 1.0, LUMINANCE_WEIGHTS[2]]], np.float32)
_CHUNK_ROWS = 32


def _scalar(rgb: np.ndarray, mode: str) -> tuple[np.ndarray, float, float, np.ndarray]:
    """One pass over (H, W, 3) float32 RGB, by row chunks that stay in cache: (scalar (H, W)
    float32, the smallest channel value (NaN if any value is NaN), the largest scalar value
    (NaN or +inf if any channel is non-finite: +inf in one channel makes the scalar +inf or,
    with another infinite channel, NaN), the scalar's row sums (H,) float64).

    Luminance is evaluated as g + wr (r - g) + wb (b - g) (the same linear map, since the
    weights sum to 1), so that a grey pixel r = g = b = v gives exactly v in float32 and the
    thesis's grey thresholds apply unchanged (two cv2.transform passes per chunk). The channel
    sums are not taken here (`Prepared.channel_sums`, when the whole panorama's ambient needs
    them), so that emitter detection does not pay for them."""
    h = rgb.shape[0]
    out = np.empty(rgb.shape[:2], np.float32)
    lo = np.float32(np.inf)
    hi = -math.inf
    rows = np.empty(h)
    for i in range(0, h, _CHUNK_ROWS):
        chunk = rgb[i:i + _CHUNK_ROWS]
        o = out[i:i + _CHUNK_ROWS]
        if mode == "max":
            np.maximum(np.maximum(chunk[..., 0], chunk[..., 1]), chunk[..., 2], out=o)
        else:
            cv2.transform(cv2.transform(chunk, _TO_DIFF), _FROM_DIFF, dst=o)
        lo = np.minimum(lo, chunk.min())
        m = float(o.max())  # numpy's max keeps a NaN, so a non-finite chunk is never missed
        hi = max(hi, m) if math.isfinite(m) and not math.isnan(hi) else math.nan
        rows[i:i + _CHUNK_ROWS] = cv2.reduce(o, 1, cv2.REDUCE_SUM, dtype=cv2.CV_64F).ravel()
    return out, float(lo), hi, rows


def prepare(rgb, *, scalar: str = "luminance", path: str | None = None) -> Prepared:
    """Check and clean a panorama once, for any number of region detections.

    rgb: (H, W, 3) array of any float dtype (converted to float32), scene-linear, HDR units.
    scalar: "luminance" (LUMINANCE_WEIGHTS) or "max" (largest channel) for the scalar test.
    Raises CuboidmapsError for a wrong shape or dtype; stray values are reported, never raised.
    """
    where = "" if path is None else str(path)
    if scalar not in SCALARS:
        raise CuboidmapsError(where, "scalar", f"expected one of {', '.join(SCALARS)}, got {scalar!r}")
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] < 1 or a.shape[1] < 1:
        raise CuboidmapsError(where, "rgb", f"expected an (H, W, 3) colour image, got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.floating):
        raise CuboidmapsError(where, "rgb", f"expected floating-point HDR values, got dtype {a.dtype}")
    a = np.ascontiguousarray(a, dtype=np.float32)
    s, lo, hi, rows = _scalar(a, scalar)
    if lo >= 0 and math.isfinite(hi):
        return Prepared(rgb=a, scalar=s, valid=None, stray=StrayReport(), scalar_mode=scalar, path=where,
                        row_sums=rows, scalar_max=hi)
    # the slow path, only for panoramas that hold stray values
    kinds: dict[str, StrayKind] = {}
    finite = np.isfinite(a)
    for name, m in (("nan", np.isnan(a)), ("posinf", np.isposinf(a)), ("neginf", np.isneginf(a)),
                    ("negative", finite & (a < 0))):
        px = m.any(axis=2)
        n = int(np.count_nonzero(px))
        if n:
            kinds[name] = StrayKind(n, _first(px))
    valid = finite.all(axis=2)
    n_bad = int(valid.size - np.count_nonzero(valid))
    excluded = StrayKind(n_bad, _first(~valid)) if n_bad else None
    clean = np.zeros_like(a)
    np.maximum(a, np.float32(0), where=finite, out=clean)
    del finite
    clean[~valid] = 0  # a left-out pixel is 0 in every channel, so its scalar is 0 too
    s, _, hi, rows = _scalar(clean, scalar)
    return Prepared(rgb=clean, scalar=s, valid=valid if n_bad else None, stray=StrayReport(kinds, excluded),
                    scalar_mode=scalar, path=where, row_sums=rows, scalar_max=hi)


# ---------------------------------------------------------------- thresholds resolution
@dataclass(frozen=True)
class Resolved:
    """Absolute thresholds for one panorama: `thresholds` (relative=False) or None when they
    cannot be defined (a relative profile on an all-black panorama); `reference_level` is the
    median used by a relative profile (None for an absolute one)."""

    thresholds: Thresholds | None
    reference_level: float | None
    message: str | None = None


def resolve_thresholds(th: Thresholds, prep: Prepared) -> Resolved:
    """Turn a profile into absolute thresholds for this panorama (relative: multiples of the
    panorama's reference level, see Prepared.reference_level)."""
    check_thresholds(th)
    if not th.relative:
        return Resolved(th, None)
    level = prep.reference_level()
    if level is None:
        return Resolved(None, None, "no pixel is brighter than 0: a relative profile has no reference "
                                    "level, so no light is searched")
    lm = th.light_min * level
    if not np.float32(th.grow_fraction * lm) > 0 or not math.isfinite(lm):
        return Resolved(None, level, f"reference level {level:g} is too small for float32 thresholds")
    return Resolved(replace(th, light_min=lm, ambient_max=th.ambient_max * level, relative=False,
                            name=f"{th.name} (x{level:.6g})"), level)


# ---------------------------------------------------------------- results
@dataclass(frozen=True)
class Light:
    """One detected light (or rejected candidate) on a region.

    bbox: (x0, y0, x1, y1) pixels, ends exclusive; x1 > W means the box wraps across the seam
      (columns x0..x1-1 taken modulo W); the shortest such column interval is used.
    rows, cols: (n,) int32 pixel coordinates, sorted row-major; pixels = n.
    seed: (row, col) of the maximum that started it; peak: that maximum (scalar); threshold: t.
    strength: mean RGB of the light pixels; strength_scalar: mean scalar value (the thesis's
      strength); colour: strength / strength_scalar (so colour * strength_scalar = strength).
    size_pct: 100 * bbox area / region pixels, at most 100 (thesis: % of the face);
    fraction: pixels / region pixels (the acceptance test); aspect: bbox width / height (pixels).
    centroid: (x, y) continuous pixel coordinates (pixel centres at k + 0.5), x in [0, W).
    position: (u, v) of the centroid within the region's bounding box, in [0, 1].
    """

    bbox: tuple[int, int, int, int]
    rows: np.ndarray
    cols: np.ndarray
    seed: tuple[int, int]
    peak: float
    threshold: float
    strength: tuple[float, float, float]
    strength_scalar: float
    colour: tuple[float, float, float]
    size_pct: float
    fraction: float
    aspect: float
    centroid: tuple[float, float]
    position: tuple[float, float]

    @property
    def pixels(self) -> int:
        return int(self.rows.size)

    def mask(self, shape: tuple[int, int]) -> np.ndarray:
        """(H, W) bool mask of the light's pixels."""
        m = np.zeros(shape, dtype=bool)
        m[self.rows, self.cols] = True
        return m

    def flat(self, width: int) -> np.ndarray:
        """(n,) int64 flat indices row * W + col, ascending."""
        return self.rows.astype(np.int64) * width + self.cols

    def to_json(self) -> dict:
        return {
            "bbox": list(self.bbox), "pixels": self.pixels,
            "strength": [round(float(v), 4) for v in self.strength],
            "strength_scalar": round(self.strength_scalar, 4),
            "colour": [round(float(v), 6) for v in self.colour],
            "size_pct": round(self.size_pct, 6), "fraction": round(self.fraction, 8),
            "aspect": round(self.aspect, 6),
            "centroid": [round(v, 4) for v in self.centroid],
            "position": [round(v, 6) for v in self.position],
            "seed": list(self.seed), "peak": round(self.peak, 4), "threshold": round(self.threshold, 4),
        }


@dataclass(frozen=True)
class Ambient:
    """Mean of a region's pixels after dropping values above ambient_max and light pixels:
    rgb (3 floats) and scalar, over `pixels` pixels (> 0; a region with none has ambient None)."""

    rgb: tuple[float, float, float]
    scalar: float
    pixels: int

    def to_json(self) -> dict:
        return {"rgb": [round(float(v), 4) for v in self.rgb], "scalar": round(self.scalar, 4),
                "pixels": self.pixels}


@dataclass
class Detection:
    """Lights and ambient of one region of one panorama.

    lights: accepted lights in detection order (brightest seed first); rejected: candidates
    that held too few pixels; shape (H, W); region_pixels: pixels of the region counted for the
    fractions (non-finite ones excluded); region_bbox as Light.bbox; thresholds: the absolute
    values used (None if none could be defined); ambient: Ambient or None (no pixel left).
    """

    shape: tuple[int, int]
    lights: list[Light]
    rejected: list[Light]
    profile: Thresholds
    thresholds: Thresholds | None
    reference_level: float | None
    region_pixels: int
    region_bbox: tuple[int, int, int, int]
    ambient: Ambient | None
    stray: StrayReport
    warnings: list[str]
    notes: list[str]
    method: str
    growth: str
    scalar_mode: str

    @property
    def candidates(self) -> int:
        return len(self.lights) + len(self.rejected)

    def label_image(self) -> np.ndarray:
        """(H, W) int32: 0 where no light, k + 1 on the pixels of lights[k]."""
        out = np.zeros(self.shape, dtype=np.int32)
        for k, lt in enumerate(self.lights):
            out[lt.rows, lt.cols] = k + 1
        return out

    def summary(self) -> dict:
        return face_summary(self)

    def to_json(self) -> dict:
        th = self.thresholds
        return {
            "image": {"height": self.shape[0], "width": self.shape[1]},
            "lights": [lt.to_json() for lt in self.lights],
            "rejected_candidates": len(self.rejected),
            "ambient": None if self.ambient is None else self.ambient.to_json(),
            "region_pixels": self.region_pixels,
            "profile": asdict(self.profile),
            "thresholds": None if th is None else asdict(th),
            "reference_level": self.reference_level,
            "method": self.method, "growth": self.growth, "scalar": self.scalar_mode,
            "stray_pixels": self.stray.to_json(),
            "warnings": list(self.warnings), "notes": list(self.notes),
            "summary": face_summary(self),
        }


def face_summary(det: Detection) -> dict:
    """One light per face, as the cuboid labels need (docs/labels.md, several lights):
    present; count; strength = mean over the pixels of all lights (RGB and scalar); size_pct =
    sum of the lights' bounding-box areas as % of the face (at most 100); position = pixel-
    weighted mean of the lights' positions; dominant = index of the light with most pixels."""
    if not det.lights:
        return {"present": False, "count": 0}
    n = np.array([lt.pixels for lt in det.lights], dtype=np.float64)
    w = n / n.sum()
    rgb = np.array([lt.strength for lt in det.lights]).T @ w
    sc = float(np.array([lt.strength_scalar for lt in det.lights]) @ w)
    area = sum((lt.bbox[2] - lt.bbox[0]) * (lt.bbox[3] - lt.bbox[1]) for lt in det.lights)
    pos = np.array([lt.position for lt in det.lights]).T @ w
    return {
        "present": True, "count": len(det.lights), "pixels": int(n.sum()),
        "strength": [round(float(v), 4) for v in rgb], "strength_scalar": round(sc, 4),
        "size_pct": round(min(100.0, 100.0 * area / max(det.region_pixels, 1)), 6),
        "position": [round(float(v), 6) for v in pos], "dominant": int(np.argmax(n)),
    }


# ---------------------------------------------------------------- shared helpers
def _grow_threshold(g: float, m: float) -> np.float32:
    """t = grow_fraction * M, rounded to float32 (the dtype it is compared in)."""
    return np.float32(g * float(m))


def _f32_above(x: float) -> np.float32:
    """The smallest float32 v with v > x, so that (float32 array >= it) == (array > x) exactly."""
    c = np.float32(x)
    if float(c) <= x:
        c = np.nextafter(c, np.float32(np.inf))
    return c


def _circular_span(occupied: np.ndarray) -> tuple[int, int]:
    """Shortest column interval [x0, x1) (x1 may exceed W: wraps) covering the True entries of
    a (W,) bool array; ties go to the interval that does not wrap, then to the smaller x0."""
    w = occupied.size
    idx = np.flatnonzero(occupied)
    if idx.size == 0:
        return 0, 0
    if idx.size == w:
        return 0, w
    wrap_gap = int(idx[0] + w - idx[-1] - 1)
    if idx.size > 1:
        gaps = np.diff(idx) - 1
        k = int(np.argmax(gaps))
        if int(gaps[k]) > wrap_gap:
            return int(idx[k + 1]), int(idx[k] + 1 + w)
    return int(idx[0]), int(idx[-1] + 1)


def _bbox(rows: np.ndarray, cols: np.ndarray, width: int) -> tuple[int, int, int, int]:
    occ = np.zeros(width, dtype=bool)
    occ[cols] = True
    x0, x1 = _circular_span(occ)
    return x0, int(rows[0]), x1, int(rows[-1]) + 1  # rows are sorted (row-major)


def _rgb_sum(rgbf: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Sum of rgbf[flat] ((N, 3) float32 rows), accumulated in float64: (3,) float64."""
    if flat.size == 0:
        return np.zeros(3)
    g = np.take(rgbf, flat, axis=0).reshape(-1, 1, 3)
    return np.array(cv2.sumElems(g)[:3], dtype=np.float64)


def _measure(prep: Prepared, flat: np.ndarray, vals: np.ndarray, seed: int, peak: float, t: float,
             n_region: int, rbox: tuple[int, int, int, int]) -> Light:
    h, w = prep.shape
    rows = (flat // w).astype(np.int32)
    cols = (flat - rows * np.int64(w)).astype(np.int32)
    x0, y0, x1, y1 = _bbox(rows, cols, w)
    rgb = _rgb_sum(prep.rgb.reshape(-1, 3), flat) / flat.size
    sc = float(np.mean(vals, dtype=np.float64))
    colour = tuple(float(v) / sc for v in rgb) if sc > 0 else (0.0, 0.0, 0.0)
    ucols = cols - np.int32(x0)
    ucols[ucols < 0] += w
    cxu = x0 + float(ucols.mean(dtype=np.float64)) + 0.5
    cy = float(rows.mean(dtype=np.float64)) + 0.5
    fx0, fy0, fx1, fy1 = rbox
    cx_face = fx0 + ((cxu - fx0) % w)
    u = (cx_face - fx0) / max(fx1 - fx0, 1)
    v = (cy - fy0) / max(fy1 - fy0, 1)
    area = (x1 - x0) * (y1 - y0)
    return Light(
        bbox=(x0, y0, x1, y1), rows=rows, cols=cols, seed=divmod(int(seed), w), peak=float(peak),
        threshold=float(t), strength=tuple(float(v) for v in rgb), strength_scalar=sc, colour=colour,
        size_pct=min(100.0, 100.0 * area / n_region), fraction=rows.size / n_region,
        aspect=(x1 - x0) / (y1 - y0), centroid=(cxu % w, cy),
        position=(min(max(u, 0.0), 1.0), min(max(v, 0.0), 1.0)))


def _region_bbox(allowed: np.ndarray | None, shape) -> tuple[int, int, int, int]:
    h, w = shape
    if allowed is None:
        return 0, 0, w, h
    rows = np.flatnonzero(allowed.any(axis=1))
    if rows.size == 0:
        return 0, 0, 0, 0
    x0, x1 = _circular_span(allowed.any(axis=0))
    return x0, int(rows[0]), x1, int(rows[-1]) + 1


def _is_light(count: int, n_region: int, frac: float) -> bool:
    return count >= frac * n_region


# ---------------------------------------------------------------- the reference
def _patch(r: int, c: int, s: int, h: int, w: int, growth: str) -> tuple[np.ndarray, np.ndarray]:
    """Rows (clipped at the poles) and columns (modulo W, no repeats) of the size-s patch."""
    if growth == "centred":
        lo, hi = (s - 1) // 2, (s - 1) // 2
    else:
        lo, hi = (s - 1) // 2, s // 2
    rows = np.arange(max(0, r - lo), min(h, r + hi + 1))
    if s >= w:
        cols = np.arange(w)
    else:
        cols = np.mod(np.arange(c - lo, c + hi + 1), w)
    return rows, cols


def _detect_reference(s_map: np.ndarray, allowed: np.ndarray | None, th: Thresholds, growth: str):
    """The thesis's text, step by step. Returns candidates [(seed flat, M, t, flat (n,) int64
    ascending, values (n,) float32)] in detection order."""
    h, w = s_map.shape
    a = s_map.copy()
    if allowed is not None:
        a[~allowed] = 0
    step = 2 if growth == "centred" else 1
    out = []
    while True:
        idx = int(np.argmax(a))
        m = float(a.flat[idx])
        if not m > th.light_min:
            break
        t = _grow_threshold(th.grow_fraction, m)
        r, c = divmod(idx, w)
        got_r, got_c, got_v = [], [], []
        s = 3
        while True:
            rows, cols = _patch(r, c, s, h, w, growth)
            p = a[np.ix_(rows, cols)]
            hit = p >= t
            if not hit.any():
                break
            ii, jj = np.nonzero(hit)
            got_r.append(rows[ii])
            got_c.append(cols[jj])
            got_v.append(p[ii, jj])
            a[np.ix_(rows, cols)] = 0
            s += step
        flat = np.concatenate(got_r).astype(np.int64) * w + np.concatenate(got_c)
        vals = np.concatenate(got_v)
        order = np.argsort(flat, kind="stable")
        out.append((idx, m, float(t), flat[order], vals[order]))
    return out


# ---------------------------------------------------------------- the fast one
def _rings(dr: np.ndarray, dx: np.ndarray, w: int, growth: str) -> np.ndarray:
    """Ring index of pixels at row offset dr and column offset dx (int32, dx in (-W, W)) from the
    seed: the patch size parameter at which the pixel first enters the patch (centred: half-width
    d >= 1, patch 2d + 1; literal: side s >= 3)."""
    f = dx
    f[f < 0] += w                              # columns to the right, modulo W (dx is a temporary)
    if growth == "centred":
        ring = np.minimum(f, w - f)            # circular column distance
        np.maximum(ring, np.abs(dr), out=ring)
        return np.maximum(ring, 1, out=ring)
    b = w - f                                  # columns to the left, modulo W
    b[f == 0] = 0
    s_row = np.where(dr >= 0, 2 * dr, 1 - 2 * dr)
    s_col = np.minimum(2 * f, 1 + 2 * b)
    return np.maximum(np.maximum(s_row, s_col), 3)


def _row_ring(dr: int, growth: str) -> int:
    """The smallest ring index a pixel at row offset dr can have."""
    if growth == "centred":
        return max(abs(dr), 1)
    return max(2 * dr if dr >= 0 else 1 - 2 * dr, 3)


def _bright_set(s_map: np.ndarray, allowed: np.ndarray | None, floor: np.float32):
    """The region's pixels with scalar >= floor: (flat indices (n,) int64 ascending, values (n,)
    float32)."""
    m = s_map >= floor
    if allowed is not None:
        m &= allowed
    flat = np.flatnonzero(m)
    return flat, s_map.ravel()[flat]


def _detect_fast(s_map: np.ndarray, allowed: np.ndarray | None, th: Thresholds, growth: str, bright=None):
    """Same candidates as _detect_reference (see the module docstring for why). `bright`: the
    result of _bright_set at f32(grow_fraction * light_min) when the caller has it."""
    h, w = s_map.shape
    g = th.grow_fraction
    floor_t = _grow_threshold(g, th.light_min)   # no seed's t is lower
    flat, vals = bright if bright is not None else _bright_set(s_map, allowed, floor_t)
    rows = (flat // w).astype(np.int32)
    cols = (flat - rows * np.int64(w)).astype(np.int32)
    dead = np.zeros(flat.size, dtype=bool)
    seed_pos = np.flatnonzero(vals >= _f32_above(th.light_min))
    live_v = vals[seed_pos]
    inv = np.full(flat.size, -1, dtype=np.int64)
    inv[seed_pos] = np.arange(seed_pos.size)
    n_dead = 0
    first = 1 if growth == "centred" else 3
    out = []
    while live_v.size:
        j = int(np.argmax(live_v))
        m = float(live_v[j])
        if m < 0:
            break
        p = int(seed_pos[j])
        r, c = int(rows[p]), int(cols[p])
        t = _grow_threshold(g, m)
        half = 4
        while True:
            lo = int(rows.searchsorted(np.int32(max(r - half, 0)), "left"))
            hi = int(rows.searchsorted(np.int32(min(r + half, h)), "right"))
            hit = vals[lo:hi] >= t
            hit &= ~dead[lo:hi]
            hit_i = np.flatnonzero(hit)
            cnt = np.bincount(_rings(rows[lo + hit_i] - r, cols[lo + hit_i] - c, w, growth))
            z = np.flatnonzero(cnt[first + 1:] == 0)
            stop = first + 1 + int(z[0]) if z.size else cnt.size
            # rings below the nearest bright pixel outside the band are complete: every pixel
            # that could fall in them has been looked at
            out_dr = []
            if lo > 0:
                out_dr.append(int(rows[lo - 1]) - r)
            if hi < rows.size:
                out_dr.append(int(rows[hi]) - r)
            complete = min((_row_ring(d, growth) for d in out_dr), default=math.inf) - 1
            if stop <= complete:
                break
            half *= 2
        inside = _rings(rows[lo:hi] - r, cols[lo:hi] - c, w, growth) < stop
        sel = hit & inside
        kill = inside & ~dead[lo:hi]
        killed = lo + np.flatnonzero(kill)
        dead[killed] = True
        kv = inv[killed]
        kv = kv[kv >= 0]
        live_v[kv] = -1.0
        n_dead += kv.size
        out.append((int(flat[p]), m, float(t), flat[lo:hi][sel], vals[lo:hi][sel]))
        if n_dead > live_v.size // 2:
            keep = live_v >= 0
            live_v, seed_pos = live_v[keep], seed_pos[keep]
            inv[:] = -1
            inv[seed_pos] = np.arange(seed_pos.size)
            n_dead = 0
    return out


# ---------------------------------------------------------------- ambient
def _ambient(prep: Prepared, allowed: np.ndarray | None, n_region: int, amax: float,
             lights: list[Light], bright=None, floor=None, rows: tuple[int, int] | None = None) -> Ambient | None:
    """Mean over the region's pixels with scalar <= ambient_max that are not light pixels.
    Sums over the whole region once, then subtracts the few pixels above ambient_max (taken from
    the bright set when it holds them all) and the light pixels not above it. rows: [r0, r1),
    the rows that hold every pixel of `allowed` (its region box), where the caller has them.

    The region's sums are cv2.mean's over the rows [r0, r1) only: a face of a panorama spans a
    band of its rows (the floor the bottom third, a wall the middle), and the rows outside add
    nothing to a masked sum, which OpenCV accumulates pixel by pixel in row-major order in
    float64; so the sums are the same bits and six faces cost about one pass over the panorama's
    400 MB (8K), not six. Whole rows keep the band contiguous (OpenCV's fast path)."""
    if n_region == 0:
        return None
    s = prep.scalar
    w = s.shape[1]
    if allowed is None:
        tot = prep.channel_sums().copy()
        tot_s = float(cv2.sumElems(s)[0])
    else:
        r0, r1 = (0, s.shape[0]) if rows is None else rows
        m8 = allowed[r0:r1].view(np.uint8)
        tot = np.array(cv2.mean(prep.rgb[r0:r1], mask=m8)[:3], dtype=np.float64) * n_region
        tot_s = float(cv2.mean(s[r0:r1], mask=m8)[0]) * n_region
    above = _f32_above(amax)
    if bright is not None and floor is not None and above >= floor:
        keep = bright[1] >= above
        over, over_v = bright[0][keep], bright[1][keep]
    else:
        over, over_v = _bright_set(s, allowed, above)
    rgbf = prep.rgb.reshape(-1, 3)
    n = n_region - over.size
    if over.size:
        tot -= _rgb_sum(rgbf, over)
        tot_s -= float(over_v.sum(dtype=np.float64))
    for lt in lights:
        flat = lt.flat(w)
        sv = s.ravel()[flat]
        keep = sv < above
        if keep.any():
            tot -= _rgb_sum(rgbf, flat[keep])
            tot_s -= float(sv[keep].sum(dtype=np.float64))
            n -= int(np.count_nonzero(keep))
    if n <= 0:
        return None
    mean = np.maximum(tot / n, 0.0)  # cancellation can leave -1e-12 where the true mean is 0
    return Ambient(rgb=tuple(float(v) for v in mean), scalar=max(tot_s / n, 0.0), pixels=int(n))


# ---------------------------------------------------------------- the entry point
def _allowed_mask(prep: Prepared, region) -> np.ndarray | None:
    h, w = prep.shape
    if region is None:
        return prep.valid
    r = np.asarray(region)
    if r.shape != (h, w):
        raise CuboidmapsError(prep.path, "region", f"expected a boolean mask of shape ({h}, {w}) "
                                                   f"(the panorama's), got shape {r.shape}")
    if r.dtype != bool:
        raise CuboidmapsError(prep.path, "region", f"expected a boolean mask, got dtype {r.dtype}")
    return r & prep.valid if prep.valid is not None else np.ascontiguousarray(r)


def detect_lights(image, region=None, thresholds: Thresholds = THESIS_THRESHOLDS, *,
                  method: str = "fast", growth: str = "centred", scalar: str = "luminance",
                  path: str | None = None, resolved: Resolved | None = None) -> Detection:
    """Detect the lights of a region of an HDR equirect panorama and its ambient.

    image: (H, W, 3) float RGB (HDR units) or a Prepared panorama (to detect several regions of
    one panorama without preparing it again). region: (H, W) bool face segment, or None for the
    whole panorama. thresholds: a profile (schema.Thresholds; PROFILES; a dataset's
    dataset.json); a relative one is resolved on the whole panorama (or pass `resolved`).
    method: "fast" or "reference" (identical results, see the module docstring); growth:
    "centred" or "literal"; scalar: "luminance" or "max". Never returns NaN; bad arguments raise
    CuboidmapsError naming the field.
    """
    if method not in METHODS:
        raise CuboidmapsError(path, "method", f"expected one of {', '.join(METHODS)}, got {method!r}")
    if growth not in GROWTHS:
        raise CuboidmapsError(path, "growth", f"expected one of {', '.join(GROWTHS)}, got {growth!r}")
    prep = image if isinstance(image, Prepared) else prepare(image, scalar=scalar, path=path)
    res = resolved if resolved is not None else resolve_thresholds(thresholds, prep)
    allowed = _allowed_mask(prep, region)
    h, w = prep.shape
    n_region = h * w if allowed is None else int(np.count_nonzero(allowed))
    warnings = prep.stray.messages()
    notes: list[str] = []
    rbox = _region_bbox(allowed, prep.shape)
    where = "region" if region is not None else "panorama"
    lights: list[Light] = []
    rejected: list[Light] = []
    amb = None
    th = res.thresholds
    if res.message:
        warnings.append(res.message)
    if n_region == 0:
        warnings.append(f"the {where} has no pixels (after leaving out non-finite ones): "
                        f"no lights, ambient undefined")
    else:
        s = prep.scalar
        bright = floor = None
        if th is not None:
            floor = _grow_threshold(th.grow_fraction, th.light_min)
            bright = prep.bright(floor)
            if region is not None:
                keep = allowed.ravel()[bright[0]]
                bright = bright[0][keep], bright[1][keep]
        if bright is not None and bright[0].size:
            peak = float(bright[1].max())
            at_peak = int(np.count_nonzero(bright[1] == np.float32(peak)))
        else:
            peak = float(s.max()) if allowed is None else float(s.max(where=allowed, initial=0.0))
            eq = s == np.float32(peak)
            at_peak = int(np.count_nonzero(eq if allowed is None else eq & allowed))
            del eq
        th_search = th
        if peak <= 0:
            warnings.append(f"the {where} is all black (no value above 0): no lights")
            th_search = None
        elif at_peak == n_region:
            warnings.append(f"every pixel of the {where} has the same value {peak:g}: saturated or "
                            f"flat, no light can be told from ambient; no lights searched")
            th_search = None
        elif at_peak >= SATURATION_WARN_FRACTION * n_region:
            warnings.append(f"the {where} looks saturated: {100 * at_peak / n_region:.1f} % of its "
                            f"pixels share the maximum value {peak:g}; light and ambient labels "
                            f"may be unreliable")
        if th_search is not None:
            if not peak > th_search.light_min:
                notes.append(f"the maximum {peak:g} does not exceed light_min {th_search.light_min:g} "
                             f"(profile {thresholds.name}): no light searched; for a panorama in "
                             f"another HDR scale try the relative profile")
            else:
                if method == "fast":
                    cands = _detect_fast(s, allowed, th_search, growth, bright=bright)
                else:
                    cands = _detect_reference(s, allowed, th_search, growth)
                for seed, m, t, flat, vals in cands:
                    lt = _measure(prep, flat, vals, seed, m, t, n_region, rbox)
                    (lights if _is_light(flat.size, n_region, th_search.min_light_fraction)
                     else rejected).append(lt)
        amb = _ambient(prep, allowed, n_region, th.ambient_max if th is not None else math.inf, lights,
                       bright=bright, floor=floor, rows=(rbox[1], rbox[3]))
        if amb is None:
            warnings.append(f"no pixel of the {where} is left for the ambient (all above ambient_max or "
                            f"light): ambient undefined")
    return Detection(shape=prep.shape, lights=lights, rejected=rejected, profile=thresholds, thresholds=th,
                     reference_level=res.reference_level, region_pixels=n_region, region_bbox=rbox,
                     ambient=amb, stray=prep.stray, warnings=warnings, notes=notes, method=method,
                     growth=growth, scalar_mode=prep.scalar_mode)


def detect_faces(image, faces: dict, thresholds: Thresholds = THESIS_THRESHOLDS, **kw) -> dict:
    """detect_lights on each face segment of one panorama: {name: (H, W) bool} -> {name:
    Detection}. The panorama is prepared once and a relative profile resolved once on the whole
    panorama (not per face, where a uniformly lit face would always hold a "light")."""
    scalar = kw.pop("scalar", "luminance")
    prep = image if isinstance(image, Prepared) else prepare(image, scalar=scalar, path=kw.get("path"))
    res = resolve_thresholds(thresholds, prep)
    return {name: detect_lights(prep, mask, thresholds, resolved=res, **kw) for name, mask in faces.items()}


def same_candidates(a: Detection, b: Detection) -> bool:
    """True when two detections found the same candidates (lights and rejected), pixel for pixel,
    in the same order, with the same seeds and thresholds."""
    w = a.shape[1]

    def key(d):
        return [(lt.seed, lt.threshold, lt.flat(w)) for lt in d.lights], \
               [(lt.seed, lt.threshold, lt.flat(w)) for lt in d.rejected]

    if a.shape != b.shape:
        return False
    for xs, ys in zip(key(a), key(b)):
        if len(xs) != len(ys):
            return False
        for (s1, t1, f1), (s2, t2, f2) in zip(xs, ys):
            if s1 != s2 or t1 != t2 or not np.array_equal(f1, f2):
                return False
    return True


# ================================================================ emitter detection (issue 13)
# Detection of every emitter, separate from the thesis's labelling rule above: the labelling
# profile (15000 / 80 % / 1.5 % of the face) decides which lights count for the model's labels;
# this finds the lights themselves, whatever their size in pixels, on panoramas of any scale.
@dataclass(frozen=True)
class EmitterProfile:
    """Scale-free emitter detection (docs/labels.md, "Emitter detection").

    contrast: a pixel is bright when its luminance is >= contrast x the panorama's reference
      level (median of the positive luminances), capped at cap_of_peak x the peak (so that an
      LDR or clipped capture whose plateau sits below contrast x median still has its lights);
      never below min_contrast x the reference level. This is the threshold tau.
    extent_fraction: hysteresis: a light is seeded by pixels >= tau and extends over the
      pixels >= extent_fraction x tau (never below min_contrast x the reference level) that
      touch it, so a window whose sky sits just below tau is one region with its sunlit
      reveal, and a shaded lamp one region with its shade; 1 turns the extent off.
    merge_deg: bright pixels closer than this (degrees of arc, along rows and columns) are one
      light: a window's panes, a panel's ringing, a lamp and its halo are one region.
    min_share: a region is a light when it holds at least this fraction of the radiant energy
      over the sphere (sum of luminance x pixel solid angle).
    diffuse_albedo: a region is a light only when its mean radiance exceeds diffuse_albedo x
      E / pi, E the largest irradiance the rest of the panorama gives any plane at the camera:
      what a diffuse surface of that albedo lit by the visible light could send back (1: the
      whitest surface; 0 turns the test off). The same test decides whether a region split at
      its valleys leaves a base that is an emitter (`_split_at_valley`).
    """

    name: str = "energy"
    contrast: float = 10.0
    min_contrast: float = 3.0
    cap_of_peak: float = 0.5
    extent_fraction: float = 0.5
    merge_deg: float = 2.0
    min_share: float = 0.001
    diffuse_albedo: float = 1.0


ENERGY_PROFILE = EmitterProfile()


@dataclass(frozen=True)
class Emitter:
    """One detected emitter on an equirect panorama of shape (H, W).

    rows, cols: (n,) int32 pixels (row-major); bbox as Light.bbox (wraps when x1 > W);
    centroid: (x, y) continuous pixel coordinates of the energy-weighted centre (x in [0, W));
    direction: (3,) unit vector of the centroid (cuboidmaps.conventions, camera frame);
    solid_angle_sr: sum of the pixels' solid angles; energy: sum of luminance x solid angle
    (HDR units x sr); energy_share: energy / the panorama's; rgb: solid-angle-weighted mean RGB
    radiance; luminance: its luminance; peak: the largest luminance.
    rim_share: the light's energy uncertainty from the pixel grid: the energy above the
    reference level of the pixels that touch the light but stayed below its threshold (a
    partly covered edge pixel), over the light's energy. A light a few pixels across whose
    level is near the threshold has a large one: its energy may differ by about that much at
    another resolution (docs/labels.md, "resolution").
    """

    rows: np.ndarray
    cols: np.ndarray
    bbox: tuple[int, int, int, int]
    centroid: tuple[float, float]
    direction: tuple[float, float, float]
    solid_angle_sr: float
    energy: float
    energy_share: float
    rgb: tuple[float, float, float]
    luminance: float
    peak: float
    rim_share: float = 0.0

    @property
    def pixels(self) -> int:
        return int(self.rows.size)

    def to_json(self) -> dict:
        return {"bbox": list(self.bbox), "pixels": self.pixels, "centroid": [round(v, 4) for v in self.centroid],
                "direction": [round(v, 6) for v in self.direction],
                "solid_angle_sr": round(self.solid_angle_sr, 9), "energy_share": round(self.energy_share, 6),
                "rgb": [round(v, 4) for v in self.rgb], "luminance": round(self.luminance, 4),
                "peak": round(self.peak, 4), "rim_share": round(self.rim_share, 6)}


@dataclass
class EmitterDetection:
    """Emitters of one panorama, largest energy first; threshold: the luminance a pixel needed;
    reference_level: the median it is relative to; total_energy: sum of luminance x solid angle
    over the sphere; relative_units: True for an LDR input (strengths are relative then)."""

    shape: tuple[int, int]
    emitters: list[Emitter]
    profile: EmitterProfile
    threshold: float | None
    reference_level: float | None
    total_energy: float
    stray: StrayReport
    warnings: list[str]
    relative_units: bool = False
    off_surface: list[Emitter] = field(default_factory=list)
    lit_surface: list[Emitter] = field(default_factory=list)

    def label_image(self) -> np.ndarray:
        """(H, W) int32: 0 where no emitter, k + 1 on the pixels of emitters[k]."""
        out = np.zeros(self.shape, dtype=np.int32)
        for k, e in enumerate(self.emitters):
            out[e.rows, e.cols] = k + 1
        return out

    def to_json(self) -> dict:
        return {"image": {"height": self.shape[0], "width": self.shape[1]},
                "emitters": [e.to_json() for e in self.emitters], "profile": asdict(self.profile),
                "threshold": self.threshold, "reference_level": self.reference_level,
                "total_energy": self.total_energy, "relative_units": self.relative_units,
                "off_surface": [e.to_json() for e in self.off_surface],
                "lit_surface": [e.to_json() for e in self.lit_surface],
                "stray_pixels": self.stray.to_json(), "warnings": list(self.warnings)}


def seam_union(labels: np.ndarray, n: int, diagonal: bool = False) -> np.ndarray:
    """Map (n,) of component ids after joining components that touch across the equirect seam
    (column W-1 next to column 0; 0 is the background and stays 0): a tiny union-find over the
    pairs found there, each joined to the smaller id. `diagonal`: also right[r] with left[r +- 1]
    (8-connected across the seam); else the same row only. Apply as seam_union(labels, n)[labels]."""
    parent = np.arange(n)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    h = labels.shape[0]
    touches = set()
    for dr in ((-1, 0, 1) if diagonal else (0,)):  # left[r] touches right[r + dr]
        a, b = labels[max(0, -dr):h - max(0, dr), 0], labels[max(0, dr):h - max(0, -dr), -1]
        both = (a > 0) & (b > 0)
        touches.update(zip(a[both].tolist(), b[both].tolist()))
    for x, y in touches:
        rx, ry = root(x), root(y)
        if rx != ry:
            parent[max(rx, ry)] = min(rx, ry)
    return np.array([root(i) for i in range(n)])


def _cell_max(lum: np.ndarray, c: int) -> np.ndarray:
    """(gh, gw) float32: the largest value of each c x c cell of an (H, W) float32 map (the last
    row and column of cells may be narrower). Rows first, as one reduction over a (gh, c, W)
    view (contiguous along W), then columns on the small result."""
    h, w = lum.shape
    full = h // c
    parts = [lum[:full * c].reshape(full, c, w).max(axis=1)] if full else []
    if h > full * c:
        parts.append(lum[full * c:].max(axis=0, keepdims=True))
    rows = parts[0] if len(parts) == 1 else np.vstack(parts)
    return np.maximum.reduceat(rows, np.arange(0, w, c), axis=1)


def _cell_components(seed_cells: np.ndarray, extent_cells: np.ndarray):
    """Regions on the cell grid: seed cells (holding a pixel >= tau) are dilated by one cell
    (3x3), so gaps up to about two cells close (merge_deg at any width); extent cells join
    without dilation (they extend a light, they do not bridge a gap); 8-connected; regions wrap
    across the seam. seed_cells, extent_cells: (gh, gw) bool. Returns ((gh, gw) int labels,
    0 = none, number of labels including 0)."""
    gh, gw = seed_cells.shape
    grid = np.zeros((gh, gw + 2), np.uint8)
    grid[:, 1:gw + 1] = seed_cells
    grid[:, 0], grid[:, -1] = grid[:, gw], grid[:, 1]         # the seam: wrap the margin columns
    grown = cv2.dilate(grid, np.ones((3, 3), np.uint8))[:, 1:gw + 1]
    grown = np.ascontiguousarray(grown | extent_cells)
    n, labels = cv2.connectedComponents(grown, connectivity=8, ltype=cv2.CV_32S)
    return seam_union(labels, n)[labels], n


def _rim_energy(lum: np.ndarray, rows: np.ndarray, cols: np.ndarray, bbox, omega_rows: np.ndarray,
                level: float) -> float:
    """Energy above `level` (luminance - level, x solid angle) of the pixels 8-adjacent to a
    light's pixels (rows, cols; bbox as Light.bbox) that are not its own: the light that a
    partly covered edge pixel holds but the threshold left out. Rows stop at the poles,
    columns wrap."""
    h, w = lum.shape
    x0, y0, x1, y1 = bbox
    local = np.zeros((y1 - y0 + 2, x1 - x0 + 2), np.uint8)
    ucols = cols - np.int32(x0)
    ucols[ucols < 0] += w
    local[rows - y0 + 1, ucols + 1] = 1
    ring = cv2.dilate(local, np.ones((3, 3), np.uint8)) > local
    rr, cc = np.nonzero(ring)
    rr = rr + (y0 - 1)
    keep = (rr >= 0) & (rr < h)
    rr, cc = rr[keep], (cc[keep] + (x0 - 1)) % w
    above = lum[rr, cc].astype(np.float64) - level
    return float(np.clip(above, 0, None) @ omega_rows[rr])


def _measure_region(prep: Prepared, cells: np.ndarray, cell_thr: np.ndarray, cell_max: np.ndarray, c: int,
                    omega_rows: np.ndarray, total: float, need: float, off_mask: np.ndarray | None, level: float,
                    rim_scalar: np.ndarray | None = None):
    """One region of detect_emitters at full resolution: its pixels are those of its cells
    ((gh, gw) bool) at or above their cell's threshold (cell_thr (gh, gw) float32; cell_max: the
    cells' largest values). Works on the
    region's box only (a view, or a copy when it wraps across the seam), with OpenCV masked
    reductions and one weighted sum per row. Returns (Emitter, mostly in off_mask) or None when
    its energy (luminance x solid angle, HDR units x sr) is below `need`."""
    h, w = prep.shape
    gh, gw = cells.shape
    crow, ccol = np.nonzero(cells)
    cx0, cy0, cx1, cy1 = _bbox(crow, ccol, gw)
    y0, y1 = cy0 * c, min(cy1 * c, h)
    thr_cells = np.where(cells, cell_thr, np.float32(np.inf))
    if cx1 <= gw:
        pcols = np.arange(cx0 * c, min(cx1 * c, w))
        thr_cells, box_max = thr_cells[cy0:cy1, cx0:cx1], cell_max[cy0:cy1, cx0:cx1]
        sub = prep.scalar[y0:y1, pcols[0]:pcols[-1] + 1]
    else:  # across the seam: the columns from the box's start to the edge, then from 0
        pcols = np.concatenate([np.arange(cx0 * c, w), np.arange(0, min((cx1 - gw) * c, w))])
        ccols = np.concatenate([np.arange(cx0, gw), np.arange(0, cx1 - gw)])
        thr_cells, box_max = thr_cells[cy0:cy1][:, ccols], cell_max[cy0:cy1][:, ccols]
        sub = prep.scalar[y0:y1][:, pcols]
    ny, nx = sub.shape
    lit = np.isfinite(thr_cells)
    t_k = np.float32(thr_cells[lit].min())
    if thr_cells[lit].max() == t_k and not np.any(~lit & (box_max >= t_k)):
        # one threshold for the whole box and no other cell in it reaches it (the usual case):
        # one OpenCV pass; "> the float32 just below t_k" is ">= t_k"
        masked = cv2.threshold(sub, float(np.nextafter(t_k, np.float32(0))), 0, cv2.THRESH_TOZERO)[1]
        mask = masked > 0
    else:
        # the cells' thresholds at full resolution (a pixel column's cell is pcols // c)
        first = np.concatenate([[0], np.flatnonzero(np.diff(pcols // c)) + 1])
        thr = np.repeat(np.repeat(thr_cells, c, axis=0)[:ny], np.diff(np.append(first, nx)), axis=1)
        mask = sub >= thr
        masked = np.where(mask, sub, np.float32(0))
    m8 = mask.view(np.uint8)
    omega = omega_rows[y0:y1]
    row_e = cv2.reduce(masked, 1, cv2.REDUCE_SUM, dtype=cv2.CV_64F).ravel() * omega   # (ny,) energy per row
    energy = float(row_e.sum())
    if not energy >= need or energy <= 0:
        return None
    col_e = omega.astype(np.float32) @ masked                                       # (nx,) energy per column
    ri, ci = np.nonzero(mask)
    rows = (ri + y0).astype(np.int32)
    cols = pcols[ci].astype(np.int32)
    if cx1 > gw:  # wrapped: back to row-major order
        order = np.argsort(rows.astype(np.int64) * w + cols, kind="stable")
        rows, cols = rows[order], cols[order]
    occ = np.zeros(w, dtype=bool)
    occ[pcols[mask.any(axis=0)]] = True
    x0, x1 = _circular_span(occ)
    ucols = pcols - x0
    ucols[ucols < 0] += w
    cx = (x0 + float(ucols @ col_e) / energy + 0.5) % w
    cy = y0 + float(np.arange(ny) @ row_e) / energy + 0.5
    d = cv.pixel_to_direction(np.array([cx]), np.array([cy]), h, w)[0]
    n_row = cv2.reduce(m8, 1, cv2.REDUCE_SUM, dtype=cv2.CV_64F).ravel()
    sa = float(n_row @ omega)
    px_rgb = np.take(prep.rgb.reshape(-1, 3), rows.astype(np.int64) * w + cols, axis=0)   # (n, 3)
    rgb = (omega_rows[rows] @ px_rgb.astype(np.float64)) / sa
    peak = float(cv2.minMaxLoc(masked)[1])
    bbox = (x0, int(rows[0]), x1, int(rows[-1]) + 1)
    e = Emitter(rows=rows, cols=cols, bbox=bbox, centroid=(cx, cy),
                direction=tuple(float(v) for v in d), solid_angle_sr=sa, energy=energy, energy_share=energy / total,
                rgb=tuple(float(v) for v in rgb), luminance=float(np.asarray(rgb) @ LUMINANCE_WEIGHTS), peak=peak,
                rim_share=_rim_energy(prep.scalar if rim_scalar is None else rim_scalar, rows, cols, bbox, omega_rows,
                                      level) / energy)
    on_off = False
    if off_mask is not None:
        off_sub = off_mask[y0:y1, pcols[0]:pcols[-1] + 1] if cx1 <= gw else off_mask[y0:y1][:, pcols]
        on_e = float((cv2.reduce(np.where(off_sub, masked, np.float32(0)), 1, cv2.REDUCE_SUM,
                                 dtype=cv2.CV_64F).ravel() * omega).sum())
        # off by energy or by pixels: face assignment (label.face_emitters) goes by pixels, so
        # an emitter with most of its pixels on the floor must not be kept by its energy alone
        on_px = int(np.count_nonzero(off_sub & mask))
        on_off = 2 * on_e > energy or 2 * on_px > rows.size
    return e, on_off


def detect_emitters(image, profile: EmitterProfile = ENERGY_PROFILE, *, no_emitter_mask: np.ndarray | None = None,
                    path: str | None = None, relative_units: bool = False) -> EmitterDetection:
    """Every emitter of an equirect panorama, one region each (module section "emitter detection").

    image: (H, W, 3) float RGB, scene-linear, any scale, or a Prepared one (negatives clamped to
    0, non-finite pixels left out, as `prepare`). no_emitter_mask: optional (H, W) bool of the
    pixels where no emitter can be (labelling passes the floor: every emitter of the cuboid
    model is on a wall or the ceiling, while the sun through a window and glossy reflections of
    lamps land on the floor); a region with more than half of its energy there is not an
    emitter and is listed in `EmitterDetection.off_surface` instead.

    Coarse to fine, so that the cost follows the lights, not the resolution: the luminance's
    maximum per cell of half merge_deg (`_cell_max`, one pass) gives the seed cells (a pixel
    >= tau) and extent cells (a pixel >= the extent threshold); regions are formed on that grid
    (`_cell_components`), then again after each region's extent is cut at extent_fraction x its
    own peak; each region that holds a seed cell and may hold min_share of the energy (its cells'
    maxima bound it) is measured at full resolution in its box: its pixels are those of its cells
    at or above their cell's threshold, its energy the sum of luminance x solid angle over them.
    A region whose peak is contrast x its own median or more is split at its radiance valleys
    (`_split_at_valley`); a region no brighter than a white diffuse surface lit by the rest of
    the panorama could be (`_IrradianceBound`) is listed in `EmitterDetection.lit_surface`.
    """
    prep = image if isinstance(image, Prepared) else prepare(image, path=path)
    h, w = prep.shape
    if no_emitter_mask is not None and np.shape(no_emitter_mask) != (h, w):
        raise CuboidmapsError(path, "no_emitter_mask", f"expected shape {(h, w)}, got {np.shape(no_emitter_mask)}")
    lum = prep.scalar
    warnings = prep.stray.messages()
    omega_rows = cv.solid_angles(h, w)                       # (H,) sr per pixel of each row
    row_sums = prep.row_sums if prep.row_sums is not None else \
        cv2.reduce(lum, 1, cv2.REDUCE_SUM, dtype=cv2.CV_64F).ravel()
    total = float(row_sums @ omega_rows)
    level = prep.reference_level()
    empty = EmitterDetection(prep.shape, [], profile, None, level, total, prep.stray, warnings, relative_units)
    if level is None or not total > 0:
        warnings.append("no pixel is brighter than 0: no emitters")
        return empty
    off_mask = None if no_emitter_mask is None else np.asarray(no_emitter_mask, bool)
    ctx = _EmitterContext(prep, profile, omega_rows, total, profile.min_share * total, off_mask)
    tau, found, off_surface = _detect(prep, ctx, level, 0)
    empty.threshold = tau
    kept, lit = [], []
    for e in found:
        # a lit diffuse surface is not an emitter: its radiance is at most albedo x E / pi, E the
        # irradiance it gets; E is bounded by the largest irradiance that the rest of the
        # panorama gives any plane at the camera (the region itself cannot light itself). No
        # plane gets more than the sphere's energy: a region brighter than total / pi passes
        # without the bound being built
        if e.luminance > profile.diffuse_albedo * total / math.pi:
            kept.append(e)
            continue
        e_max = ctx.bound().max_irradiance(e.rows, e.cols, lum[e.rows, e.cols])
        (kept if e.luminance > profile.diffuse_albedo * e_max / math.pi else lit).append(e)
    order = (lambda e: (-e.energy, e.bbox))
    empty.emitters = sorted(kept, key=order)
    empty.off_surface = sorted(off_surface, key=order)
    empty.lit_surface = sorted(lit, key=order)
    return empty


#: A region split at its valleys is split again at most this many times (a lamp in its halo in a
#: lit room: three levels; each level needs a contrast of EmitterProfile.contrast).
MAX_SPLIT_DEPTH = 4


@dataclass
class _EmitterContext:
    """What every level of one detect_emitters call shares: the panorama, the profile, the
    rows' solid angles (H,), the sphere's energy, the energy a light needs, the floor mask, and
    the irradiance bound (built on first use)."""

    prep: Prepared
    profile: EmitterProfile
    omega_rows: np.ndarray
    total: float
    need: float
    off_mask: np.ndarray | None
    _bound: "_IrradianceBound | None" = None

    def bound(self) -> "_IrradianceBound":
        if self._bound is None:
            self._bound = _IrradianceBound(self.prep.scalar, self.omega_rows)
        return self._bound


def _detect(prep: Prepared, ctx: _EmitterContext, level: float, depth: int):
    """One level of detect_emitters on `prep` (the panorama, or at depth > 0 one region of it
    with every other pixel 0) whose reference level is `level`. Returns (tau, emitters, emitters
    mostly on the floor mask); energies and shares are the whole panorama's (ctx.total)."""
    profile = ctx.profile
    h, w = prep.shape
    lum = prep.scalar
    peak = prep.scalar_max if prep.scalar_max is not None else float(cv2.minMaxLoc(lum)[1])
    tau = max(profile.min_contrast * level, min(profile.contrast * level, profile.cap_of_peak * peak))
    tau32 = np.float32(tau)
    low = np.float32(min(tau, max(profile.min_contrast * level, profile.extent_fraction * tau)))
    # cells of at least half merge_deg (rounded up: rounded to nearest, a 512-wide panorama got
    # 0.7-degree cells and closed gaps a third narrower than at 1024, splitting a window's pane
    # from the rest of it at 512 and not at 1024)
    c = max(1, math.ceil(profile.merge_deg / 2 / 360.0 * w - 1e-9))
    cmax = _cell_max(lum, c)
    seed = cmax >= tau32
    if not seed.any():
        return tau, [], []
    first, n = _cell_components(seed, cmax >= low)
    labels = first
    # the extent is relative to each light's own peak (the half-maximum for 0.5): a cell keeps
    # the pixels >= extent_fraction x the peak of the region it joined, and the regions are
    # formed again, so the glow between two spots does not make them one light
    region_peak = np.zeros(n, np.float32)
    np.maximum.at(region_peak, labels.ravel(), cmax.ravel())
    cell_thr = np.minimum(tau32, np.maximum(low, np.float32(profile.extent_fraction) * region_peak[labels]))
    extent = cmax >= cell_thr
    labels, n = _cell_components(seed, extent)
    cell_thr = np.where(extent, cell_thr, np.float32(np.inf))  # a cell only dilated into holds no pixel
    seeded = np.zeros(n, bool)
    seeded[labels[seed]] = True
    seeded[0] = False
    # an upper bound of each region's energy (every pixel of its cells at the cell's maximum):
    # regions that cannot reach min_share are not measured
    gh, gw = cmax.shape
    cell_rows = np.minimum(np.arange(gh + 1) * c, h)
    cell_omega = np.add.reduceat(ctx.omega_rows, cell_rows[:-1])   # (gh,) sr of one column of a cell row
    col_w = np.diff(np.minimum(np.arange(gw + 1) * c, w)).astype(np.float64)
    bound = np.bincount(labels.ravel(), weights=(np.where(extent, cmax, 0) * cell_omega[:, None] * col_w).ravel(),
                        minlength=n)
    # (Emitter, mostly on the floor mask, the lowest threshold of its cells, its first-pass region)
    measured = []
    for k in np.flatnonzero(seeded & (bound >= ctx.need)):
        r = _measure_region(prep, labels == k, cell_thr, cmax, c, ctx.omega_rows, ctx.total, ctx.need, ctx.off_mask,
                            level, rim_scalar=ctx.prep.scalar)
        if r is not None:
            measured.append((r[0], r[1], float(cell_thr[labels == k].min()), int(first[labels == k][0])))
    measured = _bridge_coverage_gaps(prep, ctx, measured, float(low), level)
    found, off_surface = [], []
    for e, on_off, t_min, _ in measured:
        # every pixel of the region is at or above its cell's threshold, so its median is too:
        # a region whose peak is below contrast x its lowest threshold cannot split
        parts = None if e.peak < profile.contrast * t_min else _split_at_valley(prep, ctx, e, depth)
        if parts is None:
            (off_surface if on_off else found).append(e)
        else:
            found += parts[0]
            off_surface += parts[1]
    return tau, found, off_surface


def _bridge_coverage_gaps(prep: Prepared, ctx: _EmitterContext, measured: list, low: float, level: float) -> list:
    """Join two regions cut apart by the half maximum where the cut is only partial pixel
    coverage: a strip a pixel thick seen at a slant crosses from one pixel row to the next, and
    where it does each of the two pixels holds part of it (here 7000 + 7700 of a 16000 strip),
    both below half its peak, though the strip never dims. The regions must come from one
    region of the first pass (joined at the extent level), be one plateau (each peak at least
    extent_fraction x the other's), and be joined by a path of pixels at or above the threshold
    or in pairs of 4-neighbours that are both below it and above the first pass's extent level
    `low`, and sum to (1 + extent_fraction) / 2 = 0.75 of the lower peak or more (a genuine
    valley, the glow between two spots at 15-30 % of their peak, sums to less). The bridge's pixels
    join the light. measured: [(Emitter, on the floor mask, threshold, first-pass region)].
    Regions across the seam are left as they are."""
    h, w = prep.shape
    frac = ctx.profile.extent_fraction
    out = list(measured)
    joined = True
    while joined:
        joined = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if a[3] != b[3] or a[1] != b[1] or a[0].bbox[2] > w or b[0].bbox[2] > w:
                    continue
                if min(a[0].peak, b[0].peak) < frac * max(a[0].peak, b[0].peak):
                    continue
                e = _coverage_bridge(prep, ctx, a[0], b[0], min(a[2], b[2]), low, level)
                if e is not None:
                    out[i] = (e, a[1], min(a[2], b[2]), a[3])
                    del out[j]
                    joined = True
                    break
            if joined:
                break
    return out


def _coverage_bridge(prep: Prepared, ctx: _EmitterContext, a: Emitter, b: Emitter, t: float, low: float,
                     level: float):
    """The Emitter of a, b and the pixels that bridge them (see _bridge_coverage_gaps), or None
    when no such path joins them inside their common box (one pixel of margin)."""
    h, w = prep.shape
    x0 = max(min(a.bbox[0], b.bbox[0]) - 1, 0)
    y0 = max(min(a.bbox[1], b.bbox[1]) - 1, 0)
    x1 = min(max(a.bbox[2], b.bbox[2]) + 1, w)
    y1 = min(max(a.bbox[3], b.bbox[3]) + 1, h)
    sub = prep.scalar[y0:y1, x0:x1]
    t32 = np.float32(t)
    # the two parts of one thin emitter add up to nearly its radiance: at least halfway from its
    # half maximum to its peak (0.75 of the lower peak), each part above the extent level `low`
    t_pair = np.float32(max(t, (1.0 + ctx.profile.extent_fraction) / 2.0 * min(a.peak, b.peak)))
    below = (sub < t32) & (sub >= np.float32(low))
    pair = np.zeros_like(below)
    for axis in (0, 1):   # 4-neighbours: the next row, the next column
        lo = [slice(None), slice(None)]
        hi = [slice(None), slice(None)]
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        both = below[tuple(lo)] & below[tuple(hi)] & (sub[tuple(lo)] + sub[tuple(hi)] >= t_pair)
        pair[tuple(lo)] |= both
        pair[tuple(hi)] |= both
    path = ((sub >= t32) | pair).astype(np.uint8)
    _, comp = cv2.connectedComponents(path, connectivity=8)
    ca = np.unique(comp[a.rows - y0, a.cols - x0])
    cb = np.unique(comp[b.rows - y0, b.cols - x0])
    common = np.intersect1d(ca[ca > 0], cb[cb > 0])
    if common.size == 0:
        return None
    bridge = pair & np.isin(comp, common)
    br, bc = np.nonzero(bridge)
    flat = np.unique(np.concatenate([a.rows.astype(np.int64) * w + a.cols, b.rows.astype(np.int64) * w + b.cols,
                                     (br + y0).astype(np.int64) * w + bc + x0]))
    return _emitter_of_pixels(prep, (flat // w).astype(np.int32), (flat % w).astype(np.int32), ctx, level)


def _emitter_of_pixels(prep: Prepared, rows: np.ndarray, cols: np.ndarray, ctx: _EmitterContext,
                       level: float) -> Emitter:
    """An Emitter of the given pixels (n,) int32, row-major and distinct, measured as
    _measure_region measures a region: energy = sum of luminance x solid angle, energy-weighted
    centroid (columns unwrapped from the box's start), solid-angle-weighted RGB, peak, rim."""
    h, w = prep.shape
    vals = prep.scalar[rows, cols].astype(np.float64)
    om = ctx.omega_rows[rows]
    ev = vals * om
    energy = float(ev.sum())
    occ = np.zeros(w, dtype=bool)
    occ[cols] = True
    x0, x1 = _circular_span(occ)
    ucols = cols.astype(np.int64) - x0
    ucols[ucols < 0] += w
    cx = (x0 + float(ucols @ ev) / energy + 0.5) % w
    cy = float(rows @ ev) / energy + 0.5
    d = cv.pixel_to_direction(np.array([cx]), np.array([cy]), h, w)[0]
    sa = float(om.sum())
    rgb = (om @ prep.rgb[rows, cols].astype(np.float64)) / sa
    bbox = (x0, int(rows[0]), x1, int(rows[-1]) + 1)
    return Emitter(rows=rows, cols=cols, bbox=bbox, centroid=(cx, cy), direction=tuple(float(v) for v in d),
                   solid_angle_sr=sa, energy=energy, energy_share=energy / ctx.total, rgb=tuple(float(v) for v in rgb),
                   luminance=float(np.asarray(rgb) @ LUMINANCE_WEIGHTS), peak=float(vals.max()),
                   rim_share=_rim_energy(ctx.prep.scalar, rows, cols, bbox, ctx.omega_rows, level) / energy)


def _split_at_valley(prep: Prepared, ctx: _EmitterContext, e: Emitter, depth: int):
    """Split a region that holds lights far brighter than its own base (peak >= contrast x the
    median of its pixels: a globe lamp on the lit floor it touches, a spot and the lit backdrop
    under it, two fixtures joined by the wall they light) by detecting again inside it with its
    median as the reference level. The split is kept only when what it leaves, the base, is not
    an emitter itself: its mean radiance is at most what a white diffuse surface lit by the rest
    of the panorama (every pixel outside the region) could send (`_IrradianceBound`). A window's
    sky around the sun, a downlight's bright halo pass that test and stay one light with what
    they surround. Returns None (keep the region whole) or (emitters, emitters on the floor
    mask) of the parts."""
    h, w = prep.shape
    vals = prep.scalar[e.rows, e.cols]
    base_level = float(np.median(vals))
    if depth >= MAX_SPLIT_DEPTH or not e.peak >= ctx.profile.contrast * base_level or not base_level > 0:
        return None
    sub_scalar = np.zeros((h, w), np.float32)
    sub_scalar[e.rows, e.cols] = vals
    sub = Prepared(rgb=prep.rgb, scalar=sub_scalar, valid=None, stray=StrayReport(), scalar_mode=prep.scalar_mode,
                   path=prep.path, row_sums=np.bincount(e.rows, weights=vals, minlength=h).astype(np.float64),
                   scalar_max=e.peak, _reference_level=base_level, _reference_done=True)
    _, found, off = _detect(sub, ctx, base_level, depth + 1)
    parts = found + off
    if not parts:
        return None
    flat = e.rows.astype(np.int64) * w + e.cols
    in_part = np.isin(flat, np.concatenate([p.rows.astype(np.int64) * w + p.cols for p in parts]), assume_unique=True)
    base = ~in_part
    if not base.any():
        return found, off
    om = ctx.omega_rows[e.rows[base]]
    base_radiance = float(vals[base].astype(np.float64) @ om / om.sum())
    e_max = ctx.bound().max_irradiance(e.rows, e.cols, vals)
    if base_radiance > ctx.profile.diffuse_albedo * e_max / math.pi:
        return None
    return found, off


#: Coarse grid (rows, columns) of directions for the irradiance bound: 5.6 degrees, as fine as
#: a cosine lobe needs; and how many plane orientations are tried (Fibonacci sphere: about 13
#: degrees apart, a cosine within 3 % of its best).
IRRADIANCE_GRID = (32, 64)
IRRADIANCE_NORMALS = 256


@functools.lru_cache(maxsize=4)
def _cosine_kernel(gh: int, gw: int) -> np.ndarray:
    """(IRRADIANCE_NORMALS, gh * gw) float64: max(0, n . d) for Fibonacci-sphere normals n and
    the directions d of the centres of a gh x gw equirect grid (cuboidmaps.conventions)."""
    ys, xs = np.mgrid[0:gh, 0:gw]
    d = cv.pixel_to_direction(xs.ravel() + 0.5, ys.ravel() + 0.5, gh, gw)
    i = np.arange(IRRADIANCE_NORMALS) + 0.5
    z = 1.0 - 2.0 * i / IRRADIANCE_NORMALS
    r = np.sqrt(1.0 - z * z)
    phi = math.pi * (1.0 + math.sqrt(5.0)) * i
    n = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return np.clip(n @ np.asarray(d, np.float64).T, 0.0, None)


class _IrradianceBound:
    """The largest irradiance (HDR units x sr: sum of luminance x solid angle x cos) that the
    panorama, less one region, gives a plane at the camera, over every plane orientation. A
    diffuse surface of albedo a under irradiance E has radiance a E / pi, so a region no brighter
    than that could be a surface lit by the rest of the panorama (the studio's grey floor under
    its lamps, 0.14 against a bound of 1.4), not an emitter. The panorama's energy is summed on
    a coarse grid (IRRADIANCE_GRID, by area); the region's own is taken out pixel by pixel."""

    def __init__(self, lum: np.ndarray, omega_rows: np.ndarray):
        h, w = lum.shape
        self.shape = (h, w)
        self.gh, self.gw = min(h, IRRADIANCE_GRID[0]), min(w, IRRADIANCE_GRID[1])
        mean = cv2.resize(lum, (self.gw, self.gh), interpolation=cv2.INTER_AREA).astype(np.float64)
        self.energy = (mean * cv.solid_angles(self.gh, self.gw)[:, None]).ravel()   # (gh * gw,)
        self.kernel = _cosine_kernel(self.gh, self.gw)
        self.omega_rows = omega_rows

    def max_irradiance(self, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray) -> float:
        """Without the pixels (rows, cols) (n,) of luminances vals (n,)."""
        h, w = self.shape
        cell = (rows.astype(np.int64) * self.gh // h) * self.gw + cols.astype(np.int64) * self.gw // w
        own = np.bincount(cell, weights=vals.astype(np.float64) * self.omega_rows[rows], minlength=self.energy.size)
        return float((self.kernel @ np.clip(self.energy - own, 0.0, None)).max())
