"""Image metrics: the registry every score in the benchmark comes from (docs/metrics.md).

Every metric takes numpy arrays and returns one float:

- kind "render": two renders of an inserted object, (H, W, 3) float32 linear, and for
  `object-mse` the object's mask (H, W) bool (thesis Table 4.2);
- kind "sphere": two renders made by one of the sphere protocols (`metrics.spheres`), the
  prediction's and the ground truth's. StyleLight's metrics take the protocol's mask, the
  prediction's alpha > 0 (pass an (H, W, 4) RGBA prediction, or the mask); Weber's take the
  whole image;
- kind "envmap": two environment maps, (H, W, 3) float32 linear radiance, world-aligned
  equirect (cuboidmaps.conventions), e.g. a method's prediction and the true map at the point.

The formulas are those of the published evaluation code (DiffusionLight-evaluation, which
wraps StyleLight's and Weber et al. 2022's scripts, and EnvMapNet's directional error); the
module's functions name the code they follow and where we depart from it (only where the code
divides by zero or drops pixels by floating-point accident). A metric's `version` changes
whenever its numbers would.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np
from scipy import ndimage

from cuboidmaps import conventions as cv
from cuboidmaps.baselines.method import nearest
from cuboidmaps.errors import CuboidmapsError, UsageError

KINDS = ("render", "envmap", "sphere")

#: How a metric uses a mask: "required" (object-mse), "alpha" (StyleLight: the prediction's
#: alpha > 0, or a given mask), "none" (the whole image; a given mask is refused).
MASK_USES = ("required", "alpha", "none")


@dataclass(frozen=True)
class Metric:
    """One registered metric.

    fn(pred, gt, mask) -> float, with pred and gt (H, W, 3) float64 and mask (H, W) bool or
    None (already resolved from the `mask` rule). `aggregate` is how a protocol summarises a
    method's per-image values ("mean" or "median"); `unit` is for tables.
    """

    name: str
    higher_is_better: bool
    version: int
    kind: str
    fn: Callable[[np.ndarray, np.ndarray, np.ndarray | None], float]
    description: str
    mask: str = "none"
    aggregate: str = "mean"
    unit: str = ""


# ---------------------------------------------------------------- render metrics (Table 4.2)
def object_mse(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> float:
    """Mean over the mask's pixels and the 3 channels of (pred - gt)^2; NaN for an empty mask."""
    n = int(mask.sum())
    if n == 0:
        return float("nan")
    d = pred[mask] - gt[mask]
    return float(np.sum(d * d) / (3 * n))


def full_mse(pred: np.ndarray, gt: np.ndarray, mask=None) -> float:
    """Mean over every pixel and channel of (pred - gt)^2."""
    d = pred - gt
    return float(np.mean(d * d))


# ---------------------------------------------------------------- StyleLight (fast_rmse.py)
def stylelight_rmse(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> float:
    """sqrt(sum over mask pixels and RGB of (p - g)^2 / N), N = number of mask pixels (not
    pixel-channels: sqrt(3) times a per-channel RMSE), as fast_rmse.py's `rmse`."""
    n = int(mask.sum())
    if n == 0:
        return float("nan")
    d = pred[mask] - gt[mask]
    return math.sqrt(float(np.sum(d * d)) / n)


def stylelight_si_rmse(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> float:
    """Scale-invariant RMSE, fast_rmse.py's closed form: a = sum p^2, b = -2 sum p g,
    c = sum g^2 over the mask and RGB; sqrt((4ac - b^2) / (4a) / N) = sqrt(min_s sum (s p - g)^2
    / N). Computed as c - b^2 / (4a), clipped at 0 (the difference of two equal sums can round
    below zero); a = 0 (a black prediction): every scale gives sum g^2, so sqrt(c / N) (the code
    divides by zero there)."""
    n = int(mask.sum())
    if n == 0:
        return float("nan")
    p, g = pred[mask], gt[mask]
    a, b, c = float(np.sum(p * p)), float(-2.0 * np.sum(p * g)), float(np.sum(g * g))
    best = c if a == 0 else max(0.0, c - b * b / (4.0 * a))
    return math.sqrt(best / n)


def stylelight_angular(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> float:
    """Mean over the mask of arccos(clip(<p, g> / (|p| |g|), 0, 1)) per pixel, in degrees, as
    fast_rmse.py's `angular`: a pixel where either vector is zero counts as 0 degrees but is
    still in N (the code's nan_to_num)."""
    n = int(mask.sum())
    if n == 0:
        return float("nan")
    p, g = pred[mask], gt[mask]
    denom = np.linalg.norm(p, axis=1) * np.linalg.norm(g, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sum(p * g, axis=1) / denom
    ang = np.nan_to_num(np.arccos(np.clip(cos, 0.0, 1.0)))
    return math.degrees(float(ang.sum()) / n)


# ---------------------------------------------------------------- Weber 2022 (res1_table.py)
def weber_rmse(pred: np.ndarray, gt: np.ndarray, mask=None) -> float:
    """sqrt(mean over every pixel and channel of (g - p)^2), res1_table.py's `wrmse`."""
    d = gt - pred
    return math.sqrt(float(np.mean(d * d)))


def weber_si_rmse(pred: np.ndarray, gt: np.ndarray, mask=None) -> float:
    """RMSE of s p against g with s = <g, p> / <p, p> over all values (`si_wrmse`); a black
    prediction (the code's 0 / 0) is scored with s = 0."""
    pp = float(np.sum(pred * pred))
    s = float(np.sum(gt * pred)) / pp if pp > 0 else 0.0
    return weber_rmse(s * pred, gt)


def weber_angular(pred: np.ndarray, gt: np.ndarray, mask=None) -> float:
    """Mean angle, in degrees, between chromaticity-normalised RGB vectors (each channel over
    R + G + B; the prediction's sum gets + 1e-8 as in the code), `angular_error`. Pixels whose
    angle is undefined (a black ground-truth or prediction pixel) are left out, as the code's
    NaN filter does; the cosine is clipped to [-1, 1] (the code leaves it, and a pixel whose
    cosine rounds to 1 + 1e-16 then drops out as NaN). NaN when no pixel is left."""
    with np.errstate(invalid="ignore", divide="ignore"):
        gn = gt / np.sum(gt, axis=2, keepdims=True)
        pn = pred / (np.sum(pred, axis=2, keepdims=True) + 1e-8)
        cos = np.sum(gn * pn, axis=2) / (np.linalg.norm(gn, axis=2) * np.linalg.norm(pn, axis=2))
    ang = np.arccos(np.clip(cos, -1.0, 1.0))
    ang = ang[np.isfinite(ang)]
    if ang.size == 0:
        return float("nan")
    return math.degrees(float(np.mean(ang)))


def weber_psnr(pred: np.ndarray, gt: np.ndarray, mask=None) -> float:
    """20 log10(max(max g, max p) / RMSE), 100 when the RMSE is 0 (res1_table.py's `psnr`)."""
    e = weber_rmse(pred, gt)
    if e == 0:
        return 100.0
    return 20.0 * math.log10(max(float(gt.max()), float(pred.max())) / e)


# ---------------------------------------------------------------- environment maps
def _check_equirect(a: np.ndarray, what: str) -> None:
    h, w = a.shape[:2]
    if w != 2 * h:
        raise CuboidmapsError(None, what, f"an equirect environment map is (H, 2H, 3), got {a.shape}")


def envmap_log_rmse(pred: np.ndarray, gt: np.ndarray, mask=None) -> float:
    """sqrt( sum_px,c Omega_px (log(1 + p) - log(1 + g))^2 / (3 sum_px Omega_px) ): the RMSE of
    log(1 + radiance) over the sphere of directions, each pixel weighted by its solid angle
    Omega (conventions.solid_angles), all three channels; natural log, radiance clipped at 0.
    Both maps must have the same (H, 2H) size."""
    _check_equirect(pred, "prediction")
    omega = cv.solid_angles(pred.shape[0], pred.shape[1])[:, None]
    d = np.log1p(np.maximum(pred, 0.0)) - np.log1p(np.maximum(gt, 0.0))
    return math.sqrt(float(np.sum(omega * np.sum(d * d, axis=2))) / (3.0 * float(omega.sum()) * pred.shape[1]))


@dataclass(frozen=True)
class Light:
    """A light found in an environment map: unit direction (panorama frame), energy (sum of
    luminance x solid angle over its pixels, W/m^2-like units of the map), pixel count."""

    direction: tuple[float, float, float]
    energy: float
    pixels: int


#: EnvMapNet's segmentation constants (ParametricLights.findLightBlobs).
LIGHT_ENERGY_RATIO = 0.3      # a blob: pixels within this ratio of its peak
LIGHT_MIN_ENERGY_LEFT = 0.2   # stop when less than this share of the energy is left
LIGHT_MIN_PIXELS_LEFT = 0.1   # stop when fewer than this share of the pixels is left
LIGHT_MAX_ROUNDS = 15
LIGHT_TOP_K = 5
LUMINANCE = (0.2126, 0.7152, 0.0722)  # Rec. 709, as EnvMapNet meant (its loop kept blue only)


def _label_wrapping(binary: np.ndarray) -> tuple[np.ndarray, int]:
    """8-connected components of an equirect mask, joined across the left/right seam (the
    reference's skimage labels stop at the seam, splitting a light there in two)."""
    lab, n = ndimage.label(binary, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return lab, 0
    parent = np.arange(n + 1)

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    h = binary.shape[0]
    for i in range(h):
        a = lab[i, -1]
        if not a:
            continue
        for di in (-1, 0, 1):
            if 0 <= i + di < h and lab[i + di, 0]:
                ra, rb = find(a), find(lab[i + di, 0])
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(n + 1)])
    uniq, dense = np.unique(roots, return_inverse=True)
    return dense.reshape(-1)[lab], len(uniq) - 1


def find_lights(envmap: np.ndarray) -> list[Light]:
    """Lights of an (H, 2H, 3) linear map, strongest first, by EnvMapNet's iterative blob
    segmentation on luminance: blur (odd kernel ~1 % of H), weight by sin(polar angle); take the
    peak of what is left, the connected pixels within 0.3 of it form a light; stop after 15
    rounds, or when < 10 % of the pixels or < 20 % of the energy is left; blobs over half the
    image or wider than 0.9 of it are background, not lights; touching blobs are merged.
    Differences from the reference code: luminance over all three channels (its loop kept only
    blue), components joined across the seam, each light's direction the energy-weighted mean
    of its pixels' directions (not a fitted ellipse's centre through an off-by-one pixel-to-
    angle map), and lights ranked by energy (the code keeps label order, so its "top 5" were
    the first five in raster order)."""
    _check_equirect(envmap, "environment map")
    h, w = envmap.shape[:2]
    lum = np.tensordot(np.maximum(envmap, 0.0), np.asarray(LUMINANCE), axes=([2], [0]))
    k = int(h * 0.01 / 2) * 2 + 1
    if k > 1:
        lum = cv2.GaussianBlur(lum, (k, k), 0)
    polar = (np.arange(h) + 0.5) / h * np.pi
    energy = lum * np.sin(polar)[:, None]
    total = float(energy.sum())
    if total <= 0:
        return []
    free = np.ones((h, w), dtype=bool)
    lights = np.zeros((h, w), dtype=bool)
    for _ in range(LIGHT_MAX_ROUNDS):
        left = np.where(free, energy, 0.0)
        seed = float(left.max())
        if seed <= 0:
            break
        lab, _n = _label_wrapping(left >= seed * LIGHT_ENERGY_RATIO)
        peak_labels = np.unique(lab[left >= seed])
        blob = np.isin(lab, peak_labels[peak_labels > 0])
        # the reference's heuristic: a blob over half the image or spanning 0.9 of its width
        # is the evenly lit background (ambient), not a light
        if not (blob.sum() > 0.5 * h * w or np.count_nonzero(blob.any(axis=0)) > 0.9 * w):
            lights |= blob
        free &= ~blob
        if free.sum() < LIGHT_MIN_PIXELS_LEFT * h * w or float(energy[free].sum()) < LIGHT_MIN_ENERGY_LEFT * total:
            break
    # dilation by a 2x2 square, as the reference merges nested or touching blobs
    merged = ndimage.binary_dilation(lights, structure=np.ones((2, 2), dtype=bool)) if lights.any() else lights
    lab, n = _label_wrapping(merged)
    dirs = cv.equirect_directions(h, w, dtype=np.float64)
    omega = cv.solid_angles(h, w)[:, None]
    out = []
    for i in range(1, n + 1):
        sel = lab == i
        e = (lum * omega)[sel]
        if float(e.sum()) <= 0:
            continue
        v = np.sum(dirs[sel] * e[:, None], axis=0)
        nv = float(np.linalg.norm(v))
        if nv == 0:
            continue
        out.append(Light(tuple(float(x) for x in v / nv), float(e.sum()), int(sel.sum())))
    out.sort(key=lambda l: -l.energy)
    return out


def angle_between(a, b) -> float:
    """Angle in radians between unit vectors, 2 asin(|a - b| / 2) (stable near 0 and pi)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return 2.0 * math.asin(min(1.0, 0.5 * float(np.linalg.norm(d))))


def dominant_light_error(pred: np.ndarray, gt: np.ndarray) -> tuple[float, str]:
    """EnvMapNet's directional error in degrees and a reason when undefined.

    With k = min(5, lights in pred, lights in gt), the strongest k lights of each map: the
    mean over the 2k lights of the angle to the nearest of the other map's k lights. A map
    without lights makes it undefined: (NaN, "no lights in the prediction" / "... ground
    truth"), skipped by the reference's average.
    """
    lp, lg = find_lights(pred), find_lights(gt)
    if not lg or not lp:
        which = " and ".join(w for w, l in (("the prediction", lp), ("the ground truth", lg)) if not l)
        return float("nan"), f"no lights found in {which}"
    k = min(LIGHT_TOP_K, len(lp), len(lg))
    P = [l.direction for l in lp[:k]]
    G = [l.direction for l in lg[:k]]
    err = sum(min(angle_between(a, b) for b in G) for a in P) + sum(min(angle_between(a, b) for b in P) for a in G)
    return math.degrees(err / (2 * k)), ""


def dominant_light_angular(pred: np.ndarray, gt: np.ndarray, mask=None) -> float:
    return dominant_light_error(pred, gt)[0]


# ---------------------------------------------------------------- StyleLight's tone map
STYLELIGHT_GAMMA = 2.4
STYLELIGHT_PERCENTILE = 50
STYLELIGHT_MAX_MAPPING = 0.5


def stylelight_tonemap(envmap: np.ndarray) -> tuple[np.ndarray, float]:
    """StyleLight's TonemapHDR(gamma=2.4, percentile=50, max_mapping=0.5) with clip=False:
    P = I^(1/2.4); alpha = 0.5 / (median of P's non-zero values + 1e-10) (of all values when
    none is non-zero); returns (alpha * P as float32, alpha). Negative radiance is clipped to
    0 first (the code's power would make it NaN)."""
    p = np.power(np.maximum(np.asarray(envmap, dtype=np.float64), 0.0), 1.0 / STYLELIGHT_GAMMA)
    nz = p[p > 0]
    r = float(np.percentile(nz if nz.size else p, STYLELIGHT_PERCENTILE))
    alpha = STYLELIGHT_MAX_MAPPING / (r + 1e-10)
    return (alpha * p).astype(np.float32), alpha


# ---------------------------------------------------------------- the registry
def _m(name, hib, kind, fn, desc, mask="none", aggregate="mean", unit="", version=1):
    return name, Metric(name, hib, version, kind, fn, desc, mask, aggregate, unit)


METRICS: dict[str, Metric] = dict([
    _m("object-mse", False, "render", object_mse,
       "MSE over the object's mask and RGB between a render and the truth's (thesis Table 4.2, object only)",
       mask="required"),
    _m("full-mse", False, "render", full_mse,
       "MSE over the whole image and RGB between a render and the truth's (thesis Table 4.2, entire image)"),
    _m("stylelight-rmse", False, "sphere", stylelight_rmse,
       "StyleLight sphere protocol: RMSE over the prediction's alpha mask, N = mask pixels", mask="alpha"),
    _m("stylelight-si-rmse", False, "sphere", stylelight_si_rmse,
       "StyleLight sphere protocol: scale-invariant RMSE (one scale for all channels), closed form", mask="alpha"),
    _m("stylelight-angular", False, "sphere", stylelight_angular,
       "StyleLight sphere protocol: mean per-pixel RGB angle (cosine clipped to [0, 1]) over the mask",
       mask="alpha", unit="deg"),
    _m("weber-rmse", False, "sphere", weber_rmse,
       "Weber 2022 nine-sphere protocol: RMSE over the whole image", aggregate="median"),
    _m("weber-si-rmse", False, "sphere", weber_si_rmse,
       "Weber 2022 nine-sphere protocol: RMSE after the least-squares scale <g,p>/<p,p>", aggregate="median"),
    _m("weber-angular", False, "sphere", weber_angular,
       "Weber 2022 nine-sphere protocol: mean angle between chromaticity-normalised RGB",
       aggregate="median", unit="deg"),
    _m("weber-psnr", True, "sphere", weber_psnr,
       "Weber 2022 nine-sphere protocol: 20 log10(max / RMSE)", aggregate="median", unit="dB"),
    _m("envmap-log-rmse", False, "envmap", envmap_log_rmse,
       "RMSE of log(1 + radiance) between two equirect maps, solid-angle weighted"),
    _m("dominant-light-angular", False, "envmap", dominant_light_angular,
       "EnvMapNet directional error: symmetric mean angle between the 5 strongest lights (luminance)",
       unit="deg"),
])


def names() -> list[str]:
    return sorted(METRICS)


def get_metric(name: str) -> Metric:
    """The registered metric; UsageError naming the nearest names for an unknown one."""
    try:
        return METRICS[name]
    except KeyError:
        near = nearest(name, METRICS)
        hint = f"; did you mean {', '.join(near)}?" if near else f"; known: {', '.join(names())}"
        raise UsageError(None, "metric", f"unknown metric {name!r}{hint}") from None


def _as_rgb(a, what: str) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise CuboidmapsError(None, what, f"expected (H, W, 3) or (H, W, 4) float data, got shape {a.shape}")
    return a


def resolve_mask(metric: Metric, pred: np.ndarray, mask) -> np.ndarray | None:
    """The mask the metric uses: the given one, else (for "alpha" metrics) pred's alpha > 0."""
    if metric.mask == "none":
        if mask is not None:
            raise UsageError(None, "mask", f"{metric.name} uses the whole image; it takes no mask")
        return None
    if mask is None and metric.mask == "alpha" and pred.shape[2] == 4:
        return pred[..., 3] > 0
    if mask is None:
        need = "a mask or an RGBA prediction (mask = alpha > 0)" if metric.mask == "alpha" else "the object's mask"
        raise UsageError(None, "mask", f"{metric.name} needs {need}")
    m = np.asarray(mask)
    if m.shape != pred.shape[:2]:
        raise CuboidmapsError(None, "mask", f"mask is {m.shape}, the images are {pred.shape[:2]}")
    return m.astype(bool)


def compute(name: str, pred, gt, mask=None) -> float:
    """Value of metric `name` on pred against gt: (H, W, 3) or (H, W, 4) float arrays (alpha,
    if any, only feeds the mask rule), mask (H, W) bool or None. Raises CuboidmapsError for
    shapes that do not match, UsageError for a missing or unwanted mask."""
    metric = get_metric(name)
    pred, gt = _as_rgb(pred, "prediction"), _as_rgb(gt, "ground truth")
    if pred.shape[:2] != gt.shape[:2]:
        raise CuboidmapsError(None, "shape", f"prediction is {pred.shape[:2]}, ground truth is {gt.shape[:2]}")
    m = resolve_mask(metric, pred, mask)
    p = pred[..., :3].astype(np.float64)
    g = gt[..., :3].astype(np.float64)
    for what, a in (("prediction", p), ("ground truth", g)):
        if not np.isfinite(a).all():
            raise CuboidmapsError(None, what, "holds non-finite values")
    return float(metric.fn(p, g, m))


def summarise(name: str, values) -> float:
    """A method's figure from its per-image values: the metric's aggregate (mean or median)
    over the finite ones (NaN when none is)."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return float("nan")
    return float(np.median(v) if get_metric(name).aggregate == "median" else np.mean(v))


# ---------------------------------------------------------------- image files
IMAGE_SUFFIXES = (".exr", ".hdr", ".png")


def read_image(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Read an image file for a metric: (rgb (H, W, 3) float32, alpha (H, W) float32 or None).

    EXR (cuboidmaps.hdrio: our RGB / RGBA files and Blender's Combined pass), Radiance .hdr
    (OpenCV; linear), PNG (8 or 16 bit, values / 255 or / 65535 as stored: no sRGB decoding, so a
    number on PNGs matches any code that reads them as plain arrays). Raises CuboidmapsError
    naming the file for a missing, unreadable or unsupported one.
    """
    from pathlib import Path

    from cuboidmaps import hdrio

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise CuboidmapsError(p, "", f"unsupported image type {p.suffix!r}; expected one of {', '.join(IMAGE_SUFFIXES)}")
    if not p.is_file():
        raise CuboidmapsError(p, "", "file not found")
    if suffix == ".exr":
        parts = hdrio.read_exr(p)
        groups = [(cname.split(".")[-1] not in ("RGBA", "RGB", "Combined"), a) for chans in parts.values()
                  for cname, a in chans.items() if a.ndim == 3 and a.shape[2] in (3, 4)]
        if not groups:
            raise CuboidmapsError(p, "channels", "expected an RGB or RGBA channel group")
        # colour first (RGBA / RGB / Blender's Combined), before any other 3-channel pass
        a = np.asarray(min(groups, key=lambda g: g[0])[1], dtype=np.float32)
    else:
        flags = cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR if suffix == ".hdr" else cv2.IMREAD_UNCHANGED
        raw = cv2.imread(str(p), flags)
        if raw is None:
            raise CuboidmapsError(p, "", f"cannot be decoded as {suffix[1:].upper()}")
        if raw.ndim == 2:
            raw = np.repeat(raw[..., None], 3, axis=2)
        scale = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(raw.dtype, 1.0)
        a = raw.astype(np.float32) / np.float32(scale)
        a = a[..., [2, 1, 0, 3]] if a.shape[2] == 4 else a[..., [2, 1, 0]]  # OpenCV's BGR(A)
    if not np.isfinite(a).all():
        raise CuboidmapsError(p, "", "holds non-finite values")
    rgb = np.ascontiguousarray(a[..., :3])
    alpha = np.ascontiguousarray(a[..., 3]) if a.shape[2] == 4 else None
    return rgb, alpha


def read_mask(path, shape=None) -> np.ndarray:
    """A mask image (PNG, EXR, .hdr): (H, W) bool, true where the first channel is > 0 (the
    render harness writes 255 = object)."""
    rgb, _alpha = read_image(path)
    m = rgb[..., 0] > 0
    if shape is not None and m.shape != tuple(shape):
        raise CuboidmapsError(path, "", f"mask is {m.shape[0]}x{m.shape[1]}, the images are {shape[0]}x{shape[1]}")
    return m
