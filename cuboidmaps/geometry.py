"""Panorama and camera geometry: rays of equirect pixels, depth lifting, perspective crops,
bilinear equirect sampling (correct across the seam and over the poles), ray-box intersection,
the outward side of a floor-plan polygon's walls and a room's cuboid (`RoomCuboid`).

All directions are in the panorama frame of `cuboidmaps.conventions` unless a pose is given.
"""
from __future__ import annotations

import functools
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from . import conventions as cv

# ---------------------------------------------------------------- rays and lifting


def equirect_rays(height: int, width: int, camera_to_world=None, dtype=np.float32, stride: int = 1):
    """Rays of every pixel centre (every `stride`-th row and column from 0 with stride > 1: the
    rays of depth[::stride, ::stride], without the full-size array an 8K panorama's would need).

    Returns (origins (3,), directions (H, W, 3)) in the world frame when `camera_to_world`
    (4, 4) is given, else in the panorama frame with origin 0. Directions are unit length.
    """
    if stride > 1:
        gx, gy = np.meshgrid(np.arange(0, width, stride) + 0.5, np.arange(0, height, stride) + 0.5)
        d = cv.pixel_to_direction(gx, gy, height, width)
    else:
        d = cv.equirect_directions(height, width, dtype=np.float64)
    if camera_to_world is None:
        return np.zeros(3), d.astype(dtype)
    m = np.asarray(camera_to_world, dtype=np.float64)
    return m[:3, 3].copy(), cv.rotate(d, m[:3, :3]).astype(dtype)


def lift_depth(depth: np.ndarray, camera_to_world=None) -> np.ndarray:
    """Lift a depth panorama to 3D points.

    depth: (H, W) metres along the ray (inf / non-positive = no point).
    Returns (H, W, 3) float32 world points (panorama frame if no pose); NaN where no point.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
    o, d = equirect_rays(depth.shape[0], depth.shape[1], camera_to_world, dtype=np.float64)
    valid = np.isfinite(depth) & (depth > 0)
    pts = o + d * np.where(valid, depth, np.nan)[..., None]
    return pts.astype(np.float32)


# ---------------------------------------------------------------- perspective views
def view_basis(yaw: float, pitch: float):
    """(forward, right, up) world unit vectors (3,) of a pinhole view at yaw (from +x towards +y)
    and pitch (up from the horizon), radians: the frame of every perspective crop and camera."""
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    fwd = np.array([cp * cy, cp * sy, sp])
    right = np.array([sy, -cy, 0.0])
    return fwd, right, np.cross(right, fwd)


def _perspective_rays(yaw, pitch, fov, height, width, dtype, rows=None):
    """Un-normalised ray components (dx, dy, dz), each (H, W), of a pinhole view
    (only the row band `rows` = (start, stop) if given)."""
    if not (0 < fov < math.pi):
        raise ValueError(f"fov must be in (0, pi) radians, got {fov}")
    if int(height) != height or int(width) != width or height < 1 or width < 1:
        raise ValueError(f"crop size must be positive integers, got {height}x{width}")
    fwd, right, up = view_basis(yaw, pitch)
    t = math.tan(fov / 2)
    a = ((2.0 * (np.arange(width) + 0.5) / width - 1.0) * t).astype(dtype)
    b = ((1.0 - 2.0 * (np.arange(height) + 0.5) / height) * t * height / width).astype(dtype)
    if rows is not None:
        b = b[rows[0]:rows[1]]
    # outer sums: each component is (column term) + (row term), no (H, W, 3) temporaries
    return tuple(np.add.outer(b * dtype(up[k]) + dtype(fwd[k]), a * dtype(right[k])) for k in range(3))


def perspective_directions(yaw: float, pitch: float, fov: float, height: int, width: int,
                           dtype=np.float64) -> np.ndarray:
    """Unit ray directions (panorama frame) of a pinhole view.

    yaw: radians, counter-clockwise from the panorama centre (+x) towards +y (left);
    pitch: radians, up positive; fov: horizontal field of view in radians, (0, pi);
    the vertical fov follows from the aspect (square pixels). Pixel (i, j)'s centre maps to
    a = (2 (j + 0.5) / W - 1) tan(fov / 2) to the right and b = (1 - 2 (i + 0.5) / H) tan(fov/2) H/W up.
    Returns (H, W, 3).
    """
    d = np.stack(_perspective_rays(yaw, pitch, fov, height, width, np.float64), axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d.astype(dtype, copy=False)


def perspective_pixel_map(yaw: float, pitch: float, fov: float, height: int, width: int,
                          pano_height: int, pano_width: int, *, offset: float = 0.0,
                          rows: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Equirect pixel coordinates (x, y), each (height, width) float32, that a pinhole view's
    pixel centres look up: the rays of `perspective_directions`, in float32 (about 1e-4 pixel
    on an 8K panorama). x is in [0, W] (W itself is the seam, = 0), y in [0, H]. `offset` is
    added to both (OpenCV puts pixel centres at integers: offset = -0.5); `rows` = (start,
    stop) computes only that band of rows."""
    dx, dy, dz = _perspective_rays(yaw, pitch, fov, height, width, np.float32, rows)
    x = np.arctan2(dy, dx)
    x *= np.float32(-pano_width / (2 * np.pi))
    x += np.float32(0.5 * pano_width + offset)
    dx *= dx
    dy *= dy
    dx += dy
    np.sqrt(dx, out=dx)
    y = np.arctan2(dz, dx)
    y *= np.float32(-pano_height / np.pi)
    y += np.float32(0.5 * pano_height + offset)
    return x, y


def sample_equirect(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of an equirect image at continuous pixel coordinates.

    img: (H, W) or (H, W, C); x, y: arrays of shape S (pixel centres at k + 0.5).
    Horizontally the image wraps (the seam is seamless); vertically, a sample above the first
    row's centre blends with the same row seen across the pole (column + W/2), as the sphere
    demands. Returns (*S) or (*S, C) in img's float dtype (float32 for integer input).
    """
    img = np.asarray(img)
    h, w = img.shape[:2]
    flat = img.reshape(h * w, -1)
    if not np.issubdtype(flat.dtype, np.floating):
        flat = flat.astype(np.float32)
    xf = np.asarray(x, dtype=np.float64) - 0.5
    yf = np.asarray(y, dtype=np.float64) - 0.5
    x0 = np.floor(xf)
    y0 = np.floor(yf)
    fx = (xf - x0).astype(flat.dtype)[..., None]
    fy = (yf - y0).astype(flat.dtype)[..., None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)

    def idx(yy, xx):
        # rows above the top / below the bottom are the rows across the pole, half a turn away
        over = (yy < 0) | (yy >= h)
        yy = np.where(yy < 0, -1 - yy, np.where(yy >= h, 2 * h - 1 - yy, yy))
        xx = np.where(over, xx + w // 2, xx) % w
        return yy * w + xx

    x1 = x0 + 1
    y1 = y0 + 1
    v00 = np.take(flat, idx(y0, x0), axis=0)
    v01 = np.take(flat, idx(y0, x1), axis=0)
    v10 = np.take(flat, idx(y1, x0), axis=0)
    v11 = np.take(flat, idx(y1, x1), axis=0)
    top = v00 + (v01 - v00) * fx
    bot = v10 + (v11 - v10) * fx
    out = top + (bot - top) * fy
    return out[..., 0] if img.ndim == 2 else out


def sample_directions(img: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Bilinear lookup of an equirect image along directions (..., 3) (panorama frame)."""
    x, y = cv.direction_to_pixel(dirs, img.shape[0], img.shape[1])
    return sample_equirect(img, x, y)


def perspective_crop(img: np.ndarray, yaw: float, pitch: float, fov: float,
                     height: int, width: int | None = None, *, exact: bool = False) -> np.ndarray:
    """Pinhole view of an equirect image, bilinear, seamless across the seam and the poles.

    img: (H, W) or (H, W, C) float; yaw, pitch, fov as in `perspective_directions` (radians).
    Returns (height, width[, C]) float32.

    The default path is OpenCV's remap, whose bilinear weights are quantised to 1/32 pixel
    (error at most 1/64 of the local pixel-to-pixel difference); samples within half a pixel
    of a pole are redone exactly, since remap's border modes cannot wrap over a pole.
    `exact=True` does the whole lookup with float weights in numpy (slower; the reference).
    """
    width = height if width is None else width
    img = np.asarray(img)
    if img.ndim not in (2, 3):
        raise ValueError(f"equirect image must be (H, W) or (H, W, C), got shape {img.shape}")
    ph, pw = img.shape[:2]
    src = img if img.dtype == np.float32 else img.astype(np.float32)
    if exact or (src.ndim == 3 and src.shape[2] > 4):
        x, y = perspective_pixel_map(yaw, pitch, fov, height, width, ph, pw)
        return sample_equirect(src, x, y)
    # A yaw is a rotation about z, which on an equirect is a horizontal shift: the map of
    # (pitch, fov, size) is computed once at yaw 0 and shifted, exactly, for every yaw.
    bx, y = _yaw0_map(float(pitch), float(fov), int(height), int(width), ph, pw)
    x = bx - np.float32((yaw / (2 * np.pi)) % 1.0 * pw)
    x[x < -0.5] += np.float32(pw)  # back into [-0.5, W - 0.5): remap wraps only one period
    out = _remap_parallel(src, x, y)
    # remap wraps rows top-to-bottom; over a pole the neighbour row is the same row half a
    # turn on, so those few samples are redone exactly
    polar = (y < 0.0) | (y > ph - 1.0)
    if polar.any():
        out[polar] = sample_equirect(src, x[polar] + 0.5, y[polar] + 0.5)
    return out


@functools.lru_cache(maxsize=32)
def _yaw0_map(pitch, fov, height, width, ph, pw):
    x, y = perspective_pixel_map(0.0, pitch, fov, height, width, ph, pw, offset=-0.5)
    x.flags.writeable = False
    y.flags.writeable = False
    return x, y


_POOL = None
_MIN_ROWS_PER_THREAD = 64


def _remap_parallel(src: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """cv2.remap (bilinear, wrapping) split into row bands on the process's cores: OpenCV runs
    an output under 65536 pixels in one stripe, and remap releases the GIL, so threads pay."""
    global _POOL
    height = x.shape[0]
    out = np.empty(x.shape + src.shape[2:], np.float32)
    n = max(1, min(os.cpu_count() or 1, height // _MIN_ROWS_PER_THREAD))

    def band(rows):
        a, b = rows
        o = out[a:b] if src.ndim == 3 else out[a:b]
        cv2.remap(src, x[a:b], y[a:b], cv2.INTER_LINEAR, dst=o, borderMode=cv2.BORDER_WRAP)

    if n == 1:
        band((0, height))
        return out
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=os.cpu_count(), thread_name_prefix="cuboidmaps-remap")
    edges = np.linspace(0, height, n + 1).astype(int)
    list(_POOL.map(band, [(int(edges[k]), int(edges[k + 1])) for k in range(n)]))
    return out


# ---------------------------------------------------------------- a floor-plan polygon's cuboid frame
#: Outward normals (x, y) of a cuboid's walls in its own frame (conventions.FACE_NAMES).
_FRAME_OUTWARD = (("wall_xmin", (-1.0, 0.0)), ("wall_xmax", (1.0, 0.0)), ("wall_ymin", (0.0, -1.0)),
                  ("wall_ymax", (0.0, 1.0)))


def dominant_yaw(vertices) -> float:
    """A floor-plan polygon's wall direction modulo 90 degrees (vertices (N, 2) metres): the
    length-weighted circular mean of 4x the edge angles, radians in [-pi/4, pi/4). The frame a
    room's cuboid is built in (`plan_box`)."""
    v = np.asarray(vertices, dtype=np.float64)
    e = np.roll(v, -1, axis=0) - v
    ang = np.arctan2(e[:, 1], e[:, 0])
    w = np.linalg.norm(e, axis=1)
    m = np.angle((w * np.exp(4j * ang)).sum()) / 4.0
    return float((m + math.pi / 4) % (math.pi / 2) - math.pi / 4)


def plan_box(vertices) -> tuple[tuple[float, float], float, float, float]:
    """The gravity-aligned box a floor-plan polygon (N, 2) (metres, either orientation, convex
    or not) is given as a cuboid: (centre (x, y) world metres, yaw radians (`dominant_yaw`),
    width along the yaw's local x, depth along local y), from the polygon's bounding box in
    that frame. The one construction of a room's cuboid from home.json's polygon."""
    yaw = dominant_yaw(vertices)
    c, s = math.cos(yaw), math.sin(yaw)
    v = np.asarray(vertices, dtype=np.float64)
    loc = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=1)
    lo, hi = loc.min(0), loc.max(0)
    mid = (lo + hi) / 2
    centre = (float(c * mid[0] - s * mid[1]), float(s * mid[0] + c * mid[1]))
    return centre, yaw, float(hi[0] - lo[0]), float(hi[1] - lo[1])


def face_of_normal(yaw: float, normal_xy) -> str:
    """The wall (conventions.FACE_NAMES) of a cuboid at `yaw` (radians) whose outward normal is
    nearest the horizontal world direction `normal_xy` (2,) (need not be unit): the cuboid
    face a wall of that outward normal belongs to."""
    n = np.asarray(normal_xy, dtype=np.float64)[:2]
    c, s = math.cos(yaw), math.sin(yaw)
    local = (c * n[0] + s * n[1], -s * n[0] + c * n[1])
    return max(_FRAME_OUTWARD, key=lambda f: f[1][0] * local[0] + f[1][1] * local[1])[0]


# ---------------------------------------------------------------- ray-box intersection
def ray_box(origins, dirs, box_min, box_max):
    """Slab-method intersection of rays with an axis-aligned box.

    origins: (..., 3) or (3,); dirs: (..., 3) (need not be unit); box_min, box_max: (3,).
    Returns (t_enter, t_exit, hit, exit_axis): t in units of |dir|; hit is t_exit >= max(t_enter, 0);
    exit_axis (int, 0..5 = -x, +x, -y, +y, -z, +z) is the face the ray leaves through, the face a
    viewer inside the box sees. Rays parallel to a slab are handled without division by zero.
    """
    o = np.asarray(origins, dtype=np.float64)
    d = np.asarray(dirs, dtype=np.float64)
    lo = np.asarray(box_min, dtype=np.float64)
    hi = np.asarray(box_max, dtype=np.float64)
    if np.any(hi < lo):
        raise ValueError(f"box_max {hi.tolist()} must be >= box_min {lo.tolist()}")
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(d != 0, 1.0 / np.where(d != 0, d, 1.0), np.inf)
        t0 = (lo - o) * inv
        t1 = (hi - o) * inv
        # a parallel ray inside the slab never leaves it (-inf, +inf); outside it the slab
        # interval is empty (-inf, -inf), so t_exit = -inf: a miss
        par = d == 0
        inside = (o >= lo) & (o <= hi)
        t0 = np.where(par, -np.inf, t0)
        t1 = np.where(par, np.where(inside, np.inf, -np.inf), t1)
    tnear = np.minimum(t0, t1)
    tfar = np.maximum(t0, t1)
    t_enter = tnear.max(axis=-1)
    t_exit = tfar.min(axis=-1)
    axis = tfar.argmin(axis=-1)
    positive = np.take_along_axis(d, axis[..., None], axis=-1)[..., 0] > 0
    exit_axis = 2 * axis + positive.astype(np.int64)
    hit = t_exit >= np.maximum(t_enter, 0.0)
    return t_enter, t_exit, hit, exit_axis


# ---------------------------------------------------------------- floor-plan polygons and room cuboids
def polygon_outward_normals(vertices) -> np.ndarray:
    """Unit outward normals (N, 2) of a simple polygon's edges k -> k + 1 (vertices (N, 2), world
    metres, either orientation, convex or not). "Outward" from the polygon's signed area: right of
    the edge for a counter-clockwise ring, left for a clockwise one. The one implementation of
    "which side of a wall is outside" (the vertex mean is not inside an L-shaped room)."""
    v = np.asarray(vertices, dtype=np.float64)
    e = np.roll(v, -1, axis=0) - v
    area2 = float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
    n = np.stack([e[:, 1], -e[:, 0]], axis=1) if area2 > 0 else np.stack([-e[:, 1], e[:, 0]], axis=1)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


_CUBOID_OUTWARD = {"wall_xmin": (-1.0, 0.0), "wall_xmax": (1.0, 0.0), "wall_ymin": (0.0, -1.0),
                   "wall_ymax": (0.0, 1.0)}


@dataclass(frozen=True)
class RoomCuboid:
    """A room's gravity-aligned box: centre (x, y) world metres; yaw radians (its local x axis,
    counter-clockwise from world +x); width along local x, depth along local y, height, floor_z
    metres; height_source "depth" or "floor plan". Wall faces are named in the local frame
    (conventions.FACE_NAMES: wall_xmin is the wall at local x = -width/2, ...)."""

    room: str
    centre: tuple[float, float]
    yaw: float
    width: float
    depth: float
    floor_z: float
    height: float
    height_source: str

    @classmethod
    def from_json(cls, d: dict, room: str = "") -> "RoomCuboid":
        """The one rebuild of a cuboid from its JSON form (labels.json's "cuboid": centre, yaw,
        width, depth, floor_z, height, height_source)."""
        return cls(room, (float(d["centre"][0]), float(d["centre"][1])), float(d["yaw"]), float(d["width"]),
                   float(d["depth"]), float(d["floor_z"]), float(d["height"]), str(d.get("height_source", "")))

    def to_json(self) -> dict:
        """The JSON form (values rounded to micrometres / microradians: the last-bit noise of
        numpy's SIMD functions must not change the bytes written for the same inputs)."""
        r6 = (lambda x: round(float(x), 6))
        return {"centre": [r6(c) for c in self.centre], "yaw": r6(self.yaw), "width": r6(self.width),
                "depth": r6(self.depth), "height": r6(self.height), "floor_z": r6(self.floor_z),
                "height_source": self.height_source}

    def to_world(self, local_xy) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        p = np.asarray(local_xy, dtype=np.float64)
        return np.stack([c * p[..., 0] - s * p[..., 1] + self.centre[0],
                         s * p[..., 0] + c * p[..., 1] + self.centre[1]], axis=-1)

    def to_local(self, world_xy) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        p = np.asarray(world_xy, dtype=np.float64) - np.asarray(self.centre)
        return np.stack([c * p[..., 0] + s * p[..., 1], -s * p[..., 0] + c * p[..., 1]], axis=-1)

    def outward_normal(self, face: str) -> np.ndarray:
        """World xy unit outward normal (2,) of a wall face."""
        n = _CUBOID_OUTWARD[face]
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([c * n[0] - s * n[1], s * n[0] + c * n[1]])

    def face_frame(self, face: str):
        """(origin (3,), u axis (3,), v axis (3,), extent_u, extent_v) of a face in world metres:
        walls seen from inside with u to the right and v up (u x v points into the room); the
        ceiling and floor with u = local x, v = local y."""
        w, d, h = self.width, self.depth, self.height
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        ex, ey = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
        ctr = np.array([self.centre[0], self.centre[1], self.floor_z])
        up = np.array([0.0, 0.0, 1.0])
        if face in ("ceiling", "floor"):
            z = h if face == "ceiling" else 0.0
            return ctr - ex * w / 2 - ey * d / 2 + up * z, ex, ey, w, d
        n = np.array([*self.outward_normal(face), 0.0])
        half, length = (w / 2, d) if face in ("wall_xmin", "wall_xmax") else (d / 2, w)
        u = np.cross(n, up)  # facing the wall (looking along n), the right hand is n x up
        return ctr + n * half - u * length / 2, u, up, length, h
