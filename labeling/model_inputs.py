"""Model inputs per pair (thesis §3.3.1, §3.4.1): a perspective crop of the source panorama
centred on the passageway, HDR and LDR, and the 3D anchor that places the predicted cuboid.

Tone mapping (LDR): ``ldr = round(255 * clip(hdr / white, 0, 1) ** (1 / 2.2))`` with one white
point per dataset, the light threshold labelling used (pair_stage.crop_white: the median over the
panoramas of the resolved light_min; 15000 under the thesis's profile; light_min x the reference
level under the relative one, whose light_min is a multiplier): a light maps to white, ambient
levels keep their differences. A fixed, dataset-wide exposure rather than a
per-image one, because the model must tell dark rooms from bright ones. `inverse_tone_map` is
the inverse (for LDR-output baselines, thesis §4.1); values at 255 are clipped and stay at white.

Anchor: the world point at the base of the passageway under its centre (mid-point of the
segment at bottom_z), as the source depth measures it: the source ray towards it, lifted with the
depth there. Where the depth is missing, the annotated point itself (anchor_source records which).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import geometry
from cuboidmaps.schema import Passageway

GAMMA = 2.2


def tone_map(hdr: np.ndarray, white: float) -> np.ndarray:
    """(..., 3) linear HDR -> uint8 sRGB-like LDR with a fixed white point (see module doc)."""
    if not (white > 0 and math.isfinite(white)):
        raise ValueError(f"white point must be a positive finite number, got {white}")
    x = np.clip(np.nan_to_num(np.asarray(hdr, dtype=np.float32), nan=0.0, posinf=white) / white, 0.0, 1.0)
    return np.rint(255.0 * x ** (1.0 / GAMMA)).astype(np.uint8)


def inverse_tone_map(ldr: np.ndarray, white: float) -> np.ndarray:
    """uint8 LDR -> linear HDR float32 (the inverse of `tone_map` below white)."""
    return ((np.asarray(ldr, dtype=np.float32) / 255.0) ** GAMMA * white).astype(np.float32)


@dataclass(frozen=True)
class ModelInput:
    """hdr: (S, S, 3) float32 linear crop; ldr: (S, S, 3) uint8; yaw, pitch: radians of the
    crop's centre in the source panorama frame; fov: radians; anchor: (3,) world metres;
    anchor_source: "depth" or "floor plan"."""

    hdr: np.ndarray
    ldr: np.ndarray
    yaw: float
    pitch: float
    fov: float
    anchor: tuple[float, float, float]
    anchor_source: str


def view_angles(world_dir, camera_to_world) -> tuple[float, float]:
    """(yaw, pitch) radians in the panorama frame of a world direction (3,)."""
    d = np.asarray(camera_to_world, dtype=np.float64)[:3, :3].T @ np.asarray(world_dir, dtype=np.float64)
    d /= np.linalg.norm(d)
    return float(math.atan2(d[1], d[0])), float(math.asin(np.clip(d[2], -1.0, 1.0)))


def passage_anchor(p: Passageway, depth: np.ndarray, camera_to_world) -> tuple[np.ndarray, str]:
    """(world point (3,), "depth" | "floor plan"): the base of the passageway under its centre."""
    pose = np.asarray(camera_to_world, dtype=np.float64)
    base = np.array([*(np.asarray(p.segment[0]) + np.asarray(p.segment[1])) / 2, p.bottom_z])
    rel = pose[:3, :3].T @ (base - pose[:3, 3])
    dist = float(np.linalg.norm(rel))
    x, y = cv.direction_to_pixel(rel, depth.shape[0], depth.shape[1])
    i = min(int(y), depth.shape[0] - 1)
    j = int(x) % depth.shape[1]
    d = float(depth[i, j])
    # the measured point must be near the annotated one (within 10 % or 0.3 m): else the depth
    # there is something else (a door leaf, a person) and the plan's point is used
    if math.isfinite(d) and d > 0 and abs(d - dist) <= max(0.3, 0.1 * dist):
        return pose[:3, 3] + pose[:3, :3] @ (rel / dist) * d, "depth"
    return base, "floor plan"


def make_model_input(rgb: np.ndarray, depth: np.ndarray, camera_to_world, p: Passageway, centre_dir,
                     *, fov: float = math.radians(90.0), size: int = 256, white: float = 15000.0) -> ModelInput:
    """Crop `rgb` (H, W, 3) around the passageway seen along world `centre_dir` (3,)."""
    yaw, pitch = view_angles(centre_dir, camera_to_world)
    hdr = geometry.perspective_crop(rgb, yaw, pitch, fov, size)
    anchor, src = passage_anchor(p, depth, camera_to_world)
    # rounded so that the last-bit noise of transcendental functions never reaches the table
    return ModelInput(hdr=hdr, ldr=tone_map(hdr, white), yaw=round(yaw, 10), pitch=round(pitch, 10), fov=fov,
                      anchor=tuple(round(float(v), 7) for v in anchor), anchor_source=src)
