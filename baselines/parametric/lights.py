"""Parametric lights: what the network's numbers mean, and the lights seen from a point.

A light set (per query) is N spherical lights in the passageway frame (baselines/encoders.py:
origin the anchor, y into the destination, z up; metres): position (3,), radius (m), RGB
radiance (the dataset's HDR units: the light's surface brightness), plus an ambient RGB
radiance added in every direction. The network's raw output per light set is 7 N + 3 numbers:

    position = raw[0:3] + PRIOR_POSITIONS[k]               (metres; priors spread the lights
                                                            over the destination's ceiling)
    radius   = MIN_RADIUS_M + softplus(raw[3] + RADIUS_BIAS) (metres)
    rgb      = scale * exp(clamp(raw[4:7] + LOG_LIGHT_BIAS)) (scale: the run's radiance scale)
    ambient  = scale * exp(clamp(raw[7N:7N+3]))

Re-expression at a point q (same frame): v = position - q, distance D = max(|v|, 1.05 radius),
direction v / |v|, solid angle of the sphere Omega = 2 pi (1 - sqrt(1 - (radius / D)^2)). Each
light becomes a spherical Gaussian (baselines/sg.py) along that direction with sharpness
s = min(2 pi / Omega, s_max) (a lobe of about the light's solid angle; s_max keeps it at least
a pixel wide on the map it is drawn on, `max_sharpness`) and peak rgb * Omega / integral(s),
so the lobe carries exactly the light's power rgb * Omega whatever s is.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch
import torch.nn.functional as F

from cuboidmaps import conventions as cv

from ..sg import sg_eval_torch, sg_integral_torch

PARAMS_PER_LIGHT = 7
MIN_RADIUS_M = 0.03
RADIUS_BIAS = -1.5  # softplus(-1.5) = 0.20 m: a ceiling fixture's size at the start
LOG_LIGHT_BIAS = math.log(10.0)  # lights start ten times the typical map's mean radiance
LOG_CLAMP = 12.0  # exp(+-12): far beyond any light / scale ratio, keeps float32 finite
CEILING_PRIOR_M = 2.4


def n_outputs(n_lights: int) -> int:
    return PARAMS_PER_LIGHT * int(n_lights) + 3


@lru_cache(maxsize=8)
def prior_positions(n_lights: int) -> torch.Tensor:
    """(N, 3) float32 frame metres: lights start on a disc of radius 1.2 m centred 2.5 m into
    the destination at ceiling height (a sunflower spiral, so any N spreads evenly)."""
    k = np.arange(n_lights) + 0.5
    r = 1.2 * np.sqrt(k / n_lights)
    a = k * math.pi * (3.0 - math.sqrt(5.0))
    pos = np.stack([r * np.cos(a), 2.5 + r * np.sin(a), np.full(n_lights, CEILING_PRIOR_M)], axis=1)
    return torch.from_numpy(pos.astype(np.float32))


@dataclass
class Lights:
    """positions (B, N, 3) frame metres; radii (B, N) metres; rgb (B, N, 3) radiance;
    ambient (B, 3) radiance."""
    positions: torch.Tensor
    radii: torch.Tensor
    rgb: torch.Tensor
    ambient: torch.Tensor


def decode(raw: torch.Tensor, n_lights: int, scale: float) -> Lights:
    """raw (B, 7 N + 3) network outputs -> Lights (module doc)."""
    b = raw.shape[0]
    per = raw[:, :PARAMS_PER_LIGHT * n_lights].reshape(b, n_lights, PARAMS_PER_LIGHT)
    positions = per[..., 0:3] + prior_positions(n_lights).to(raw.dtype)
    radii = MIN_RADIUS_M + F.softplus(per[..., 3] + RADIUS_BIAS)
    rgb = scale * torch.exp(torch.clamp(per[..., 4:7] + LOG_LIGHT_BIAS, -LOG_CLAMP, LOG_CLAMP))
    ambient = scale * torch.exp(torch.clamp(raw[:, PARAMS_PER_LIGHT * n_lights:], -LOG_CLAMP, LOG_CLAMP))
    return Lights(positions, radii, rgb, ambient)


def max_sharpness(width: int) -> float:
    """The sharpest lobe a map `width` pixels wide draws: one pixel (2 pi / width rad) per
    standard deviation, s = (width / 2 pi)^2."""
    return (width / (2.0 * math.pi)) ** 2


@dataclass
class SeenLights:
    """The lights from a point: directions (B, N, 3) unit (frame), distances (B, N) m, solid
    angles (B, N) sr, and their lobes: sharpness (B, N), amplitude (B, N, 3) peak radiance."""
    directions: torch.Tensor
    distances: torch.Tensor
    solid_angles: torch.Tensor
    sharpness: torch.Tensor
    amplitude: torch.Tensor


def seen_from(lights: Lights, points: torch.Tensor, s_max: float) -> SeenLights:
    """The lights re-expressed at points (B, 3) of the same frame (module doc)."""
    v = lights.positions - points[:, None, :]
    length = torch.sqrt((v * v).sum(dim=-1).clamp_min(1e-12))
    directions = v / length[..., None]
    distances = torch.maximum(length, 1.05 * lights.radii)
    x2 = (lights.radii / distances) ** 2
    omega = 2.0 * math.pi * x2 / (1.0 + torch.sqrt(1.0 - x2))  # 2 pi (1 - sqrt(1 - x2)), stable
    sharpness = torch.clamp(2.0 * math.pi / omega, max=s_max)
    amplitude = lights.rgb * (omega / sg_integral_torch(sharpness))[..., None]
    return SeenLights(directions, distances, omega, sharpness, amplitude)


@lru_cache(maxsize=8)
def grid_directions(height: int, width: int) -> torch.Tensor:
    """(H * W, 3) float32 world directions of an equirect's pixel centres (row-major)."""
    return torch.from_numpy(cv.equirect_directions(height, width, dtype=np.float32).reshape(-1, 3))


def render(lights: Lights, points: torch.Tensor, frame_axes: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """World-aligned maps (B, H * W, 3) of light sets seen from points (B, 3) (frame metres);
    frame_axes (B, 3, 3): each frame's x, y, z as world columns."""
    seen = seen_from(lights, points, max_sharpness(width))
    world_axes = torch.matmul(seen.directions, frame_axes.transpose(1, 2))  # rows: R @ d
    maps = sg_eval_torch(grid_directions(height, width).to(world_axes.dtype), world_axes, seen.sharpness,
                         seen.amplitude)
    return maps + lights.ambient[:, None, :]
