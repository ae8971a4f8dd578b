"""Temporal consistency of environment maps along a path (thesis Fig. 4.6, made quantitative).

For a sequence of maps M_0 .. M_{T-1} (one per point of a path), per step t -> t+1:

- map change: the solid-angle-weighted L1 change, relative to the maps' mean magnitude:
  sum_px,c Omega |M_{t+1} - M_t| / sum_px,c Omega (|M_t| + |M_{t+1}|) / 2, in [0, 2]
  (0 when both maps are black); and the absolute version, sum Omega |dM| / (4 pi * 3), the mean
  change per steradian and channel in HDR units.
- irradiance change: the same relative L1 over the irradiance E(n) = sum_px Omega max(0, n.d) L
  of a diffuse sphere at K normals (IRRADIANCE_NORMALS: the 6 axes and 8 diagonals of the
  panorama frame), per RGB channel. A white Lambertian sphere's shading is E / pi, so the
  relative figure is the same for it.
- jitter: the relative L1 of the second difference M_{t+1} - 2 M_t + M_{t-1} (and of E): a
  path whose maps change smoothly has jitter << change; flicker raises jitter to the level of
  change.

A sequence's figures are the mean (and max) over steps. `compare` puts several sequences (ours,
a ground truth, a blend, ...) side by side; `plot` draws the per-step curves.

Against a ground-truth sequence G (the true maps along the same path), the headline is the
temporal-difference error (`temporal_difference_error`), per step t -> t+1:
  td_map_error = sum_px,c Omega |dM - dG| / sum_px,c Omega |dG|,  dM = M_{t+1} - M_t,
and the same over the irradiance E(n) at IRRADIANCE_NORMALS (td_irradiance_error). It compares
the changes themselves, not their sizes: the truth scores 0; a frozen sequence (dM = 0) scores
exactly 1; the path reversed (dM ~ -dG) about 2; the truth x 10 exactly 9. The magnitude
ratios (map_change_ratio) are kept beside it for reference only: a frozen sequence reads as
"steadier than the truth" there.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import durable
from cuboidmaps.errors import CuboidmapsError


def _normals() -> np.ndarray:
    axes = np.vstack([np.eye(3), -np.eye(3)])
    diag = np.array([[x, y, z] for x in (1, -1) for y in (1, -1) for z in (1, -1)], dtype=np.float64) / math.sqrt(3)
    return np.vstack([axes, diag])


#: (14, 3) unit normals, panorama frame: +x, +y, +z, -x, -y, -z, then the 8 diagonals.
IRRADIANCE_NORMALS = _normals()
IRRADIANCE_NORMALS.flags.writeable = False


@functools.lru_cache(maxsize=8)
def _weights(height: int, width: int) -> np.ndarray:
    """(K, H * W) float64: max(0, n_k . d_px) * Omega_px (steradians), read-only."""
    d = cv.equirect_directions(height, width, dtype=np.float64).reshape(-1, 3)
    om = np.repeat(cv.solid_angles(height, width), width)
    w = np.maximum(IRRADIANCE_NORMALS @ d.T, 0.0) * om[None, :]
    w.flags.writeable = False
    return w


def _as_map(m, name="map") -> np.ndarray:
    a = np.asarray(m)
    if a.ndim != 3 or a.shape[2] != 3:
        raise CuboidmapsError(None, name, f"expected an (H, W, 3) environment map, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise CuboidmapsError(None, name, "has non-finite values")
    return a


def irradiance(envmap) -> np.ndarray:
    """Irradiance E(n) = sum_px Omega max(0, n . d) L(d) at IRRADIANCE_NORMALS: (14, 3) float64,
    in the map's units times steradians (a constant map of value L gives pi L)."""
    m = _as_map(envmap)
    h, w = m.shape[:2]
    return _weights(h, w) @ m.reshape(-1, 3).astype(np.float64)


def _rel(num: float, den: float) -> float:
    return 0.0 if den <= 0 else float(num / den)


def temporal_consistency(frames: Sequence, positions=None) -> dict:
    """Per-step and mean map / irradiance change and jitter of a sequence of >= 2 maps.

    frames: T maps (H, W, 3) of one shape (or a (T, H, W, 3) array); positions: optional (T, 3)
    world points (metres) of the frames, for the step lengths. Returns a JSON-able dict:
    map_change, map_change_abs, irradiance_change: per-step lists (T - 1); map_jitter,
    irradiance_jitter: per inner frame (T - 2); and their `_mean` / `_max`; step_m when
    positions are given.
    """
    maps = [_as_map(f, f"frames[{i}]") for i, f in enumerate(frames)]
    if len(maps) < 2:
        raise CuboidmapsError(None, "frames", f"need at least 2 frames, got {len(maps)}")
    shape = maps[0].shape
    for i, m in enumerate(maps):
        if m.shape != shape:
            raise CuboidmapsError(None, f"frames[{i}]", f"shape {m.shape} differs from frames[0] {shape}")
    h, w = shape[:2]
    om = cv.solid_angles(h, w)[:, None, None]
    mag = [float((np.abs(m) * om).sum()) for m in maps]
    irr = [irradiance(m) for m in maps]
    imag = [float(np.abs(e).sum()) for e in irr]
    mc, mca, ic = [], [], []
    for t in range(len(maps) - 1):
        d = float((np.abs(maps[t + 1].astype(np.float64) - maps[t]) * om).sum())
        mc.append(_rel(d, 0.5 * (mag[t] + mag[t + 1])))
        mca.append(d / (4 * math.pi * 3))
        ic.append(_rel(float(np.abs(irr[t + 1] - irr[t]).sum()), 0.5 * (imag[t] + imag[t + 1])))
    mj, ij = [], []
    for t in range(1, len(maps) - 1):
        d2 = maps[t + 1].astype(np.float64) - 2 * maps[t] + maps[t - 1]
        mj.append(_rel(float((np.abs(d2) * om).sum()), mag[t]))
        ij.append(_rel(float(np.abs(irr[t + 1] - 2 * irr[t] + irr[t - 1]).sum()), imag[t]))
    out = {"frames": len(maps), "map_change": mc, "map_change_abs": mca, "irradiance_change": ic,
           "map_jitter": mj, "irradiance_jitter": ij}
    for k in ("map_change", "map_change_abs", "irradiance_change", "map_jitter", "irradiance_jitter"):
        vals = out[k]
        out[f"{k}_mean"] = float(np.mean(vals)) if vals else 0.0
        out[f"{k}_max"] = float(np.max(vals)) if vals else 0.0
    if positions is not None:
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        if len(pos) != len(maps):
            raise CuboidmapsError(None, "positions", f"{len(pos)} positions for {len(maps)} frames")
        out["step_m"] = np.linalg.norm(np.diff(pos, axis=0), axis=1).tolist()
    return out


def frame_errors(frames: Sequence, truth: Sequence) -> dict:
    """Per-frame relative L1 error of maps and irradiance against a ground-truth sequence:
    sum Omega |M - G| / sum Omega |G| (and the same over E). Returns lists and means."""
    if len(frames) != len(truth):
        raise CuboidmapsError(None, "truth", f"{len(truth)} truth frames for {len(frames)} frames")
    me, ie = [], []
    for i, (m, g) in enumerate(zip(frames, truth)):
        m, g = _as_map(m, f"frames[{i}]"), _as_map(g, f"truth[{i}]")
        if m.shape != g.shape:
            raise CuboidmapsError(None, f"truth[{i}]", f"shape {g.shape} differs from the frame's {m.shape}")
        om = cv.solid_angles(*m.shape[:2])[:, None, None]
        me.append(_rel(float((np.abs(m.astype(np.float64) - g) * om).sum()), float((np.abs(g) * om).sum())))
        eg = irradiance(g)
        ie.append(_rel(float(np.abs(irradiance(m) - eg).sum()), float(np.abs(eg).sum())))
    return {"map_error": me, "irradiance_error": ie, "map_error_mean": float(np.mean(me)),
            "irradiance_error_mean": float(np.mean(ie))}


def temporal_difference_error(frames: Sequence, truth: Sequence) -> dict:
    """Per-step error of a sequence's changes against the truth's changes (module docstring):
    td_map_error[t] = sum Omega |dM_t - dG_t| / sum Omega |dG_t| and td_irradiance_error[t]
    the same over irradiance (14 normals x RGB), for t = 0 .. T-2; plus their `_mean` / `_max`
    and the pooled figures td_map_error_pooled = sum_t sum Omega |dM - dG| / sum_t sum Omega
    |dG| (steps weighted by how much the truth changes). frames, truth: T >= 2 maps (H, W, 3)
    each, all one shape, finite. A step where the truth does not change (dG = 0) scores 0 if
    the frames do not change either, else inf (reported as None in the per-step lists and left
    out of the means). Raises CuboidmapsError for mismatched lengths or shapes."""
    if len(frames) != len(truth):
        raise CuboidmapsError(None, "truth", f"{len(truth)} truth frames for {len(frames)} frames")
    if len(frames) < 2:
        raise CuboidmapsError(None, "frames", f"need at least 2 frames, got {len(frames)}")
    ms = [_as_map(f, f"frames[{i}]").astype(np.float64) for i, f in enumerate(frames)]
    gs = [_as_map(g, f"truth[{i}]").astype(np.float64) for i, g in enumerate(truth)]
    for i, (m, g) in enumerate(zip(ms, gs)):
        if m.shape != gs[0].shape or g.shape != gs[0].shape:
            raise CuboidmapsError(None, f"frames[{i}]", f"shape {m.shape} / truth {g.shape}; all must be {gs[0].shape}")
    om = cv.solid_angles(*gs[0].shape[:2])[:, None, None]
    em, eg = [irradiance(m) for m in ms], [irradiance(g) for g in gs]
    out: dict = {}
    for key, a, b, w in (("td_map_error", ms, gs, om), ("td_irradiance_error", em, eg, 1.0)):
        per, num_all, den_all = [], 0.0, 0.0
        for t in range(len(a) - 1):
            dm, dg = a[t + 1] - a[t], b[t + 1] - b[t]
            num = float((np.abs(dm - dg) * w).sum())
            den = float((np.abs(dg) * w).sum())
            num_all, den_all = num_all + num, den_all + den
            per.append((0.0 if num == 0 else None) if den == 0 else num / den)
        vals = [x for x in per if x is not None]
        out[key] = per
        out[f"{key}_mean"] = float(np.mean(vals)) if vals else None
        out[f"{key}_max"] = float(np.max(vals)) if vals else None
        out[f"{key}_pooled"] = (0.0 if num_all == 0 else None) if den_all == 0 else num_all / den_all
    return out


def compare(sequences: Mapping[str, Sequence], positions=None, truth: str | None = None) -> dict:
    """Consistency of several sequences side by side: {"sequences": {name: temporal_consistency},
    "truth": name or None}; with `truth` naming one of them, each other sequence also gets
    `vs_truth` (frame_errors and temporal_difference_error, the headline: td_map_error_mean,
    td_irradiance_error_mean) and, for reference only, the ratios of its mean change to the
    truth's (`map_change_ratio`, `irradiance_change_ratio`: magnitudes only, so a frozen
    sequence reads as steadier than the truth)."""
    if truth is not None and truth not in sequences:
        raise CuboidmapsError(None, "truth", f"no sequence named {truth!r}; have {sorted(sequences)}")
    res = {name: temporal_consistency(seq, positions) for name, seq in sequences.items()}
    if truth is not None:
        g = res[truth]
        for name, seq in sequences.items():
            if name == truth:
                continue
            res[name]["vs_truth"] = {**frame_errors(seq, sequences[truth]),
                                     **temporal_difference_error(seq, sequences[truth])}
            for k in ("map_change", "irradiance_change"):
                den = g[f"{k}_mean"]
                res[name][f"{k}_ratio"] = None if den == 0 else res[name][f"{k}_mean"] / den
    return {"sequences": res, "truth": truth}


def plot(report: dict, path: str | Path, title: str = "temporal consistency") -> Path:
    """Per-step map change and irradiance change of every sequence of a `compare` report, one
    line each (the truth dashed), and with a truth a third panel: each sequence's per-step
    temporal-difference error of the map against the truth's; a PNG at `path` (written
    atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seqs = report["sequences"]
    has_td = any("vs_truth" in r for r in seqs.values())
    # every method of the demo is a line: the legends need room beyond five or so
    tall = 3.6 + 0.22 * max(0, len(seqs) - 5)
    fig, axes = plt.subplots(1, 3 if has_td else 2, figsize=(15 if has_td else 10, tall), constrained_layout=True)
    for name, r in seqs.items():
        steps = np.arange(1, len(r["map_change"]) + 1)
        if "step_m" in r:
            steps = np.cumsum(r["step_m"])
        style = "--" if name == report.get("truth") else "-"
        for ax, key in zip(axes, ("map_change", "irradiance_change")):
            ax.plot(steps, r[key], style, marker="o", ms=3,
                    label=f"{name} (mean {r[key + '_mean']:.3g})")
        if has_td and "vs_truth" in r:
            td = r["vs_truth"]
            vals = [np.nan if v is None else v for v in td["td_map_error"]]
            mean = td["td_map_error_mean"]
            axes[2].plot(steps, vals, "-", marker="o", ms=3,
                         label=f"{name} (mean {mean:.3g})" if mean is not None else name)
    xlabel = "path length (m)" if any("step_m" in r for r in seqs.values()) else "step"
    whats = ("map change (relative L1 per step)", "diffuse-sphere irradiance change",
             f"temporal-difference error vs {report.get('truth')}")
    for ax, what in zip(axes, whats):
        ax.set_xlabel(xlabel)
        ax.set_ylabel(what)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8 if len(seqs) <= 5 else 7)
    fig.suptitle(title)
    p = Path(path)
    try:
        with durable.atomic_path(p, suffix=".png") as tmp:  # fsynced, renamed; removed on failure
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
    return p
