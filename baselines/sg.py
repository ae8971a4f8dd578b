"""Spherical Gaussians (SG): evaluating a mixture of lobes along directions or into a map.

One lobe, along a unit direction d (world frame, or any frame its axis is given in):

    SG(d) = rgb * exp(sharpness * (dot(axis, d) - 1))

axis: (3,) unit vector, the lobe's peak direction; sharpness: >= 0, dimensionless (near the
peak SG ~ rgb * exp(-sharpness * angle^2 / 2), angle in radians; larger is narrower); rgb
("amplitude"): (3,) RGB radiance at the axis (the peak), in the units of the map (the
dataset's stored HDR units). A mixture is the sum of its lobes. A lobe integrates over the
sphere to

    integral SG dw = rgb * 2 pi / sharpness * (1 - exp(-2 sharpness))      (steradians x rgb)

(`sg_integral`). This is the form of Li et al. 2020 (`output2env.fromSGtoIm` in
lzqsd/InverseRenderingOfIndoorScene, models.py) and of most SG lighting papers.

numpy side (adapters, references): `sg_eval` (along directions), `render_sg_map` (an equirect
map, world-aligned when the axes are world directions), `sg_integral`. The sums run lobe by lobe with explicit products
(`conventions.dot3`), not through BLAS, so the same lobes give the same bytes on every run (see
`conventions.rotate`). torch side (the parametric-lights baseline trains through it):
`sg_eval_torch`, `sg_integral_torch`, differentiable, batched.
"""
from __future__ import annotations

import numpy as np
import torch

from cuboidmaps import conventions as cv


def sg_eval(dirs, axes, sharpness, rgb) -> np.ndarray:
    """The mixture along directions dirs (..., 3) (unit vectors). axes (K, 3) (normalised here),
    sharpness (K,), rgb (K, 3). Returns (..., 3) float64 radiance."""
    d = np.asarray(dirs, dtype=np.float64)
    axes = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    sharpness = np.asarray(sharpness, dtype=np.float64).reshape(-1)
    rgb = np.asarray(rgb, dtype=np.float64).reshape(-1, 3)
    if not (len(axes) == len(sharpness) == len(rgb)):
        raise ValueError(f"sg_eval: {len(axes)} axes, {len(sharpness)} sharpness values and {len(rgb)} colours")
    out = np.zeros(d.shape[:-1] + (3,), dtype=np.float64)
    for xi, s, c in zip(axes, sharpness, rgb):
        out += np.exp(s * (cv.dot3(d, xi) - 1.0))[..., None] * c
    return out


def render_sg_map(axes, sharpness, rgb, height: int, width: int) -> np.ndarray:
    """The mixture as an equirect map (height, width, 3) float32: each pixel is the mixture at
    its centre's direction (conventions.equirect_directions), in the axes' frame (world axes:
    a world-aligned map)."""
    d = cv.equirect_directions(height, width, dtype=np.float64)
    return sg_eval(d, axes, sharpness, rgb).astype(np.float32)


def sg_integral(sharpness, amplitude=None) -> np.ndarray:
    """Closed-form integral over the sphere of lobes: 2 pi / s (1 - e^-2s) steradians per unit
    peak, shape sharpness.shape (float64); times amplitude (..., 3) when given. s = 0 gives 4 pi."""
    s = np.asarray(sharpness, dtype=np.float64)
    safe = np.where(s > 0, s, 1.0)
    w = np.where(s > 0, 2.0 * np.pi / safe * -np.expm1(-2.0 * safe), 4.0 * np.pi)
    return w if amplitude is None else w[..., None] * np.asarray(amplitude, dtype=np.float64)


def sg_eval_torch(directions: "torch.Tensor", axes: "torch.Tensor", sharpness: "torch.Tensor",
                  rgb: "torch.Tensor") -> "torch.Tensor":
    """Differentiable sum of K lobes at P directions: directions (..., P, 3) unit; axes (..., K, 3)
    unit; sharpness (..., K) > 0; rgb (..., K, 3). Leading dimensions broadcast (a batch of B
    light sets over one grid: directions (P, 3), axes (B, K, 3)). Returns (..., P, 3)."""
    cos = torch.matmul(directions, axes.transpose(-1, -2))  # (..., P, K)
    return torch.matmul(torch.exp(sharpness.unsqueeze(-2) * (cos - 1.0)), rgb)


def sg_integral_torch(sharpness: "torch.Tensor") -> "torch.Tensor":
    """`sg_integral` per unit peak for sharpness > 0 (..., K), differentiable: steradians."""
    return 2.0 * torch.pi / sharpness * (-torch.expm1(-2.0 * sharpness))
