"""Environment maps in the kernel's frame: a panorama seen in a map's frame (`panorama_as_map`,
contract 10) and the thesis's interpolation along a path (`thesis_blend`, §3.4.2). Numbers only:
the `cuboidmaps envmap` command and its demo stage live in `cuboidmaps.metrics.envmap_stage`
(they need the temporal metric and the truth renderer, stages above the kernel).
"""
from __future__ import annotations

import numpy as np

from . import conventions as cv
from . import geometry
from .cuboidmap import CuboidMap, _check_size, blend_envmaps, render_envmap
from .errors import CuboidmapsError


# ---------------------------------------------------------------- panoramas into a map's frame
def panorama_as_map(pano: np.ndarray, pano_to_world, height: int, width: int, yaw: float = 0.0) -> np.ndarray:
    """A panorama (H', W', 3) with pose `pano_to_world` (4x4; its translation is ignored) seen
    in the frame of an environment map of size (height, width) and centre azimuth `yaw`:
    area-averaged down to about the map's size first (no aliasing), then resampled along the
    map's directions (bilinear). Returns (height, width, 3) float32. Raises CuboidmapsError
    for a panorama that is not (H', W', 3) and finite, a pose that is not a finite 4x4, or a
    size that is not two positive integers."""
    import cv2

    _check_size(height, width)
    img = np.asarray(pano, dtype=np.float32)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 1 or img.shape[1] < 1:
        raise CuboidmapsError(None, "panorama", f"expected an (H, W, 3) panorama, got shape {img.shape}")
    if not np.isfinite(img).all():
        raise CuboidmapsError(None, "panorama", "has non-finite values (NaN or inf)")
    pose = np.asarray(pano_to_world, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise CuboidmapsError(None, "pano_to_world", f"expected a finite 4x4 pose, got shape {pose.shape}")
    if img.shape[0] > height or img.shape[1] > width:
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
    r_map = cv.pose_from_position_yaw((0, 0, 0), yaw)[:3, :3]
    r_pano = pose[:3, :3]
    d = cv.equirect_directions(height, width, dtype=np.float64) @ (r_pano.T @ r_map).T
    return geometry.sample_directions(img, d).astype(np.float32)


def thesis_blend(cmap: CuboidMap, points, yaw: float, height: int, width: int, pano_map: np.ndarray,
                 pano_position, destination) -> list[np.ndarray]:
    """Thesis §3.4.2 along a path: the destination's cuboid map (rendered once, at
    `destination`) blended with the source panorama (already in the maps' frame, `pano_map`) by
    the inverse distances of each point to the panorama's position and to the destination."""
    dest_map = render_envmap(cmap, destination, height, width, yaw=yaw)
    out = []
    for pt in points:
        d = [float(np.linalg.norm(np.asarray(pt) - pano_position)), float(np.linalg.norm(np.asarray(pt) - destination))]
        out.append(blend_envmaps([pano_map, dest_map], d))
    return out
