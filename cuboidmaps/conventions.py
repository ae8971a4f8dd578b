"""The one conventions module: axes, units, equirect mapping, camera poses, converters.

Everything in cuboidmaps that turns a pixel into a direction, a direction into a pixel, or a
pose into a Blender camera goes through the functions here; other conventions are reached only
through the named converters at the bottom. `docs/conventions.md` is the prose version.

World
    Right-handed, z up, metres. Floor plans live in the xy plane.

Panorama frame (the frame a panorama's directions are expressed in)
    x = the direction shown at the image centre, y = the direction at u = 0.25 (a quarter of the
    width from the left edge, i.e. to the viewer's left of the centre), z = up (the top row).
    This is exactly Blender's equirect camera at rotation_euler (pi/2, 0, -pi/2) with identity
    parent transform, so a panorama rendered that way is usable unchanged as a Blender world map.

Equirect pixels
    Pixel (row i, column j) of an H x W image covers [j, j+1) x [i, i+1); its centre is
    (j + 0.5, i + 0.5). Normalised coordinates u = x / W, v = y / H in [0, 1).
    Longitude phi = (0.5 - u) * 2 pi (phi = 0 at +x, +pi/2 at +y); latitude
    theta = (0.5 - v) * pi (+pi/2 at the top row's upper edge).
    direction = (cos theta cos phi, cos theta sin phi, sin theta).

Camera pose (pose.json)
    `camera_to_world`: 4x4 rigid transform taking a point in the panorama frame to the world.
    Its translation is the camera centre; a unit direction d in the panorama frame points along
    R @ d in the world.

Depth (depth.exr)
    Euclidean distance along the ray from the camera centre, metres (Blender's Z pass for a
    panoramic camera is exactly this). Background / no hit is +inf after reading.
"""
from __future__ import annotations

import math

import numpy as np

# ---------------------------------------------------------------- units and format constants
UNITS = "metres"
FORMAT_VERSION = 1
#: Blender's Z pass writes this for rays that hit nothing; cuboidmaps maps it to +inf.
BLENDER_BACKGROUND_DEPTH = 1.0e10
#: Largest finite IEEE half value: writing a larger value as half would silently give inf.
HALF_MAX = 65504.0
#: Blender camera rotation (XYZ Euler, radians) that makes its local frame our panorama frame.
BLENDER_EQUIRECT_CAMERA_EULER = (math.pi / 2, 0.0, -math.pi / 2)
#: Names of the six cuboid faces in the world-aligned frame (see docs/conventions.md).
FACE_NAMES = ("floor", "ceiling", "wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax")
#: Viewer-relative face names (thesis §3.1.1): looking into a space through its passageway.
VIEWER_FACE_NAMES = ("floor", "ceiling", "front", "back", "left", "right")


# ---------------------------------------------------------------- equirect pixel <-> direction
def pixel_centres(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates of an equirect grid.

    Returns (x, y), each (H, W) float64, x = j + 0.5 and y = i + 0.5 in pixels.
    """
    _check_size(height, width)
    ys, xs = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    return xs, ys


def pixel_to_direction(x, y, height: int, width: int, dtype=np.float64) -> np.ndarray:
    """Unit directions (panorama frame) of continuous pixel coordinates.

    x, y: arrays of the same shape S, in pixels (pixel centres are at k + 0.5).
    Returns (*S, 3) unit vectors.
    """
    _check_size(height, width)
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    phi = (0.5 - x / width) * (2.0 * np.pi)
    theta = (0.5 - y / height) * np.pi
    ct = np.cos(theta)
    return np.stack([ct * np.cos(phi), ct * np.sin(phi), np.sin(theta)], axis=-1).astype(dtype, copy=False)


def direction_to_pixel(d, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous pixel coordinates (x, y) of directions (panorama frame).

    d: (..., 3), need not be unit length, must be non-zero.
    Returns x in [0, W), y in [0, H], float64, each of shape d.shape[:-1].
    """
    _check_size(height, width)
    d = np.asarray(d, dtype=np.float64)
    if d.shape[-1:] != (3,):
        raise ValueError(f"directions must have shape (..., 3), got {d.shape}")
    phi = np.arctan2(d[..., 1], d[..., 0])
    # atan2 of z over the horizontal length, not arcsin(z / |d|): near a pole z / |d| rounds to 1
    # and arcsin loses half the digits (a direction 2e-9 off the pole came back on it)
    theta = np.arctan2(d[..., 2], np.hypot(d[..., 0], d[..., 1]))
    x = np.mod((0.5 - phi / (2.0 * np.pi)) * width, width)
    y = (0.5 - theta / np.pi) * height
    return x, y


def equirect_directions(height: int, width: int, dtype=np.float32) -> np.ndarray:
    """Unit directions of every pixel centre: (H, W, 3) in the panorama frame."""
    xs, ys = pixel_centres(height, width)
    return pixel_to_direction(xs, ys, height, width, dtype=dtype)


def solid_angles(height: int, width: int) -> np.ndarray:
    """Solid angle (steradians) of each pixel row of an equirect: (H,) float64, sums to 4 pi * W."""
    _check_size(height, width)
    edges = (0.5 - np.arange(height + 1) / height) * np.pi
    return (np.sin(edges[:-1]) - np.sin(edges[1:])) * (2.0 * np.pi / width)


# ---------------------------------------------------------------- deterministic small linear algebra
def rotate(d, R) -> np.ndarray:
    """R @ d for every vector of d (..., 3), as explicit products and sums.

    `d @ R.T` goes through BLAS, whose kernels pick their path by the arrays' memory alignment
    and threads, so the same inputs can differ in the last bit from run to run; labels must be
    the same bytes for the same inputs, so geometry that reaches an output uses this instead."""
    d = np.asarray(d, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return np.stack([R[0, 0] * x + R[0, 1] * y + R[0, 2] * z,
                     R[1, 0] * x + R[1, 1] * y + R[1, 2] * z,
                     R[2, 0] * x + R[2, 1] * y + R[2, 2] * z], axis=-1)


def dot3(d, v) -> np.ndarray:
    """d . v for every vector of d (..., 3) and one vector v (3,), without BLAS (see `rotate`)."""
    d = np.asarray(d, dtype=np.float64)
    return d[..., 0] * float(v[0]) + d[..., 1] * float(v[1]) + d[..., 2] * float(v[2])


# ---------------------------------------------------------------- poses
def check_rigid(m, tol: float = 1e-5) -> str | None:
    """None if `m` is a 4x4 rigid transform (orthonormal rotation, det +1, last row 0 0 0 1);
    otherwise a sentence saying what is wrong."""
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (4, 4):
        return f"expected a 4x4 matrix, got shape {m.shape}"
    if not np.all(np.isfinite(m)):
        return "matrix has non-finite entries"
    if not np.allclose(m[3], [0, 0, 0, 1], atol=tol):
        return f"last row must be [0, 0, 0, 1], got {m[3].tolist()}"
    r = m[:3, :3]
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > tol:
        return f"rotation part is not orthonormal (max |R^T R - I| = {err:.2e}, tolerance {tol:g})"
    det = float(np.linalg.det(r))
    if det < 0:
        return f"rotation part is a reflection (det = {det:.4f}, expected +1)"
    return None


def pose_from_position_yaw(position, yaw: float = 0.0) -> np.ndarray:
    """camera_to_world for an upright panorama at `position` (3,) metres, its centre pointing at
    world azimuth `yaw` (radians, counter-clockwise from +x). Returns (4, 4) float64."""
    c, s = math.cos(yaw), math.sin(yaw)
    m = np.eye(4)
    m[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    m[:3, 3] = np.asarray(position, dtype=np.float64)
    return m


def _euler_xyz_matrix(rx: float, ry: float, rz: float) -> np.ndarray:
    """Blender's XYZ Euler order: R = Rz @ Ry @ Rx."""
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    rxm = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rym = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rzm = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rzm @ rym @ rxm


#: Blender camera local frame -> panorama frame (a pure rotation), from the Euler above.
_BLENDER_CAM_TO_PANO = np.eye(4)
_BLENDER_CAM_TO_PANO[:3, :3] = _euler_xyz_matrix(*BLENDER_EQUIRECT_CAMERA_EULER)


def blender_camera_matrix_from_pose(camera_to_world) -> np.ndarray:
    """Blender camera `matrix_world` that renders the panorama whose pose is `camera_to_world`.

    Returns (4, 4) float64: camera_to_world @ Rot(pi/2, 0, -pi/2).
    """
    return np.asarray(camera_to_world, dtype=np.float64) @ _BLENDER_CAM_TO_PANO


def pose_from_blender_camera_matrix(matrix_world) -> np.ndarray:
    """Inverse of `blender_camera_matrix_from_pose`."""
    return np.asarray(matrix_world, dtype=np.float64) @ np.linalg.inv(_BLENDER_CAM_TO_PANO)


# ---------------------------------------------------------------- converters to other tools
# Each converter maps direction vectors (..., 3) between frames; the equirect images of
# py360convert and of LayoutNet/HorizonNet/Structured3D have the same pixel layout as ours
# (centre = forward, left of centre = our +y, top = up), so images need no resampling: only
# the 3D frame differs.
_TO_PY360 = np.array([[0, -1, 0], [0, 0, 1], [1, 0, 0]], dtype=np.float64)  # (x,y,z)=(-y,z,x)
_TO_S3D = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=np.float64)  # (x,y,z)=(-y,x,z)


def to_py360convert(d) -> np.ndarray:
    """Panorama-frame directions -> py360convert's frame (y up, z forward): (-y, z, x)."""
    return np.asarray(d, dtype=np.float64) @ _TO_PY360.T


def from_py360convert(d) -> np.ndarray:
    """py360convert's frame -> panorama frame."""
    return np.asarray(d, dtype=np.float64) @ _TO_PY360


def to_structured3d(d) -> np.ndarray:
    """Panorama-frame directions -> LayoutNet / HorizonNet / Structured3D's frame
    (z up, image centre = +y): (-y, x, z)."""
    return np.asarray(d, dtype=np.float64) @ _TO_S3D.T


def from_structured3d(d) -> np.ndarray:
    """LayoutNet / HorizonNet / Structured3D's frame -> panorama frame."""
    return np.asarray(d, dtype=np.float64) @ _TO_S3D


def py360convert_view_angles(yaw: float, pitch: float) -> tuple[float, float]:
    """Our crop view (yaw, pitch radians, yaw counter-clockwise from the image centre) as
    py360convert.e2p's (u_deg, v_deg): u is positive to the right, so u = -yaw."""
    return -math.degrees(yaw), math.degrees(pitch)


def py360convert_fov(fov: float, size: int) -> float:
    """py360convert spans its fov between the outermost pixel *centres* (np.linspace); ours
    spans pixel *edges*. The fov (degrees) to pass to e2p for the same rays as our `fov` (rad)."""
    return math.degrees(2.0 * math.atan(math.tan(fov / 2.0) * (size - 1) / size))


def _check_size(height: int, width: int) -> None:
    if int(height) != height or int(width) != width or height < 1 or width < 1:
        raise ValueError(f"panorama size must be positive integers, got height={height}, width={width}")
