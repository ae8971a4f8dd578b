"""A cuboid per room (thesis §3.1.2.1): width and depth from the floor plan, height from depth.

The cuboid's frame: its local x axis follows the room's dominant wall direction (yaw, radians
counter-clockwise from world +x, in [-pi/4, pi/4)); width is the extent along local x, depth
along local y, from the bounding box of the polygon in that frame (for an axis-aligned room, the
world bounding box). Height: planes fitted robustly (seeded RANSAC, then least squares) to the depth
points on the room's ceiling and floor; the floor plan's heights are the fallback, reported as
such, when no panorama sees enough of either.

World faces of a cuboid are named as `conventions.FACE_NAMES` in its local frame (wall_xmin is
the wall at local x = -width/2, ...). Viewer-relative names (thesis: front, back, left, right)
follow from the direction a viewer looks into the room through a passageway: back = the far wall
(outward normal along the view), front = the wall the viewer looks through (normal against it),
left / right as the viewer sees them.
"""
from __future__ import annotations


import numpy as np
from matplotlib.path import Path as MplPath

from cuboidmaps import conventions as cv
from cuboidmaps import geometry
from cuboidmaps.cuboidmap import viewer_face_map
from cuboidmaps.schema import Room

WALL_FACES = ("wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax")
#: The room's cuboid lives in the kernel (cuboidmaps.geometry): the one rebuild from JSON
#: (`RoomCuboid.from_json`) and face frames, shared with the generator and the converters.
RoomCuboid = geometry.RoomCuboid


def dominant_yaw(room: Room) -> float:
    """The room's wall direction modulo 90 degrees, in [-pi/4, pi/4) (geometry.dominant_yaw)."""
    return geometry.dominant_yaw(room.vertices)


def plan_cuboid(room: Room) -> RoomCuboid:
    """The cuboid from the floor plan alone: the kernel's plan_box (the frame the generator's
    truth names faces in) with the plan's floor_z / ceiling_z."""
    centre, yaw, width, depth = geometry.plan_box(room.vertices)
    return RoomCuboid(room=room.id, centre=centre, yaw=yaw, width=width, depth=depth,
                      floor_z=room.floor_z, height=room.ceiling_z - room.floor_z, height_source="floor plan")


def edge_faces(room: Room, cuboid: RoomCuboid) -> list[str]:
    """For each polygon edge, the cuboid wall face its outward normal points at."""
    return [geometry.face_of_normal(cuboid.yaw, n) for n in geometry.polygon_outward_normals(room.vertices)]


def viewer_faces(cuboid: RoomCuboid, forward_xy) -> dict[str, str]:
    """{"front"|"back"|"left"|"right": world wall face name} for a viewer looking along
    `forward_xy` (world, need not be unit) into the cuboid; floor and ceiling map to themselves.
    The kernel's `cuboidmap.viewer_face_map` (one implementation: labels and the cuboid maps
    built from them name faces alike, exact diagonals included)."""
    return viewer_face_map(cuboid.yaw, forward_xy)


def fit_height(room: Room, panoramas, *, stride: int | None = None, min_points: int = 200, seed: int = 0):
    """Floor and ceiling heights of `room` from depth: (floor_z, ceiling_z, n_floor, n_ceiling)
    or None for a surface no panorama saw. panoramas: iterable of (depth (H, W), pose (4, 4))
    of cameras in the room; every `stride`-th pixel (None: 2, or width / 1024 for wider panoramas,
    so an 8K panorama gives as many points as a 2K one). Points used: inside the polygon shrunk by 0.15 m, more than 0.3 m
    above (ceiling) or below (floor) the camera, seen at least 30 degrees off horizontal."""
    path = MplPath(room.vertices)
    ceil_pts, floor_pts = [], []
    for depth, pose in panoramas:
        depth = np.asarray(depth)
        step = stride if stride is not None else max(2, depth.shape[1] // 1024)
        o, d = geometry.equirect_rays(depth.shape[0], depth.shape[1], pose, dtype=np.float64, stride=step)
        dd = depth[::step, ::step]
        ok = np.isfinite(dd) & (dd > 0) & (np.abs(d[..., 2]) > 0.5)
        p = o + d[ok] * dd[ok][:, None]
        inside = path.contains_points(p[:, :2], radius=-0.15) | path.contains_points(p[:, :2], radius=0.15)
        inside &= path.contains_points(p[:, :2])
        p = p[inside]
        ceil_pts.append(p[p[:, 2] > o[2] + 0.3])
        floor_pts.append(p[p[:, 2] < o[2] - 0.3])
    rng = np.random.default_rng(seed)
    res = []
    for pts in (np.concatenate(floor_pts) if floor_pts else np.zeros((0, 3)),
                np.concatenate(ceil_pts) if ceil_pts else np.zeros((0, 3))):
        if len(pts) < min_points:
            res.append((None, len(pts)))
            continue
        plane, inl = ransac_plane(pts, rng, threshold=0.02, iterations=300)
        if plane is None or abs(plane[2]) < 0.97 or inl.sum() < min_points // 2:  # not horizontal: clutter
            res.append((None, len(pts)))
            continue
        res.append((float(np.median(pts[inl][:, 2])), int(inl.sum())))
    (fz, nf), (cz, nc) = res
    return fz, cz, nf, nc


def ransac_plane(pts: np.ndarray, rng: np.random.Generator, *, threshold: float = 0.02, iterations: int = 300,
                 max_points: int = 8000):
    """A plane through 3D points (N, 3) robust to outliers: RANSAC with a seeded numpy
    generator (the same points and seed give the same plane on any machine, which open3d's
    multi-threaded segment_plane does not promise), then a least-squares refit on the inliers.
    Returns ((a, b, c, d) with unit normal, c >= 0, (N,) bool inliers) or (None, None)."""
    pts = np.asarray(pts, dtype=np.float64)
    sample = pts if len(pts) <= max_points else pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    idx = rng.integers(0, len(sample), size=(iterations, 3))
    p0, p1, p2 = sample[idx[:, 0]], sample[idx[:, 1]], sample[idx[:, 2]]
    n = np.cross(p1 - p0, p2 - p0)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    if not ok.any():
        return None, None
    n = n[ok] / norm[ok, None]
    d = -np.einsum("ij,ij->i", n, p0[ok])
    # distances without BLAS (cuboidmaps.conventions.rotate says why): one column per plane
    dist = (sample[:, 0:1] * n[:, 0] + sample[:, 1:2] * n[:, 1] + sample[:, 2:3] * n[:, 2]) + d
    counts = (np.abs(dist) <= threshold).sum(axis=0)
    best = int(np.argmax(counts))  # ties: the first, so the result is a function of the seed
    inl = np.abs(cv.dot3(pts, n[best]) + d[best]) <= threshold
    q = pts[inl] - pts[inl].mean(axis=0)
    c = pts[inl].mean(axis=0)
    # the normal is the covariance's least eigenvector; the 3x3 covariance by explicit sums
    cov = np.array([[np.sum(q[:, i] * q[:, j]) for j in range(3)] for i in range(3)])
    _, vecs = np.linalg.eigh(cov)
    normal = vecs[:, 0] if vecs[2, 0] >= 0 else -vecs[:, 0]
    dd = -float(normal @ c)
    inl = np.abs(cv.dot3(pts, normal) + dd) <= threshold
    return (float(normal[0]), float(normal[1]), float(normal[2]), dd), inl


def room_cuboid(room: Room, panoramas) -> RoomCuboid:
    """The room's cuboid: plan width and depth, height from depth where floor and ceiling are
    both seen (else the plan's height, height_source = "floor plan")."""
    base = plan_cuboid(room)
    fz, cz, _, _ = fit_height(room, list(panoramas))
    if fz is None or cz is None or cz <= fz:
        return base
    return RoomCuboid(room=base.room, centre=base.centre, yaw=base.yaw, width=base.width, depth=base.depth,
                      floor_z=fz, height=cz - fz, height_source="depth")
