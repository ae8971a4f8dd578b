"""Floor reconstruction from depth panoramas, and the check that the annotated floor plan is
aligned with it (thesis §3.1.2.2: "the ground truth floor plans are aligned with this
orthographic projection in the world coordinate frame").

All panoramas of a floor are lifted to world points with their depth and pose and fused into
one open3d point cloud (voxel-downsampled). Points at wall height (away from floor and ceiling)
seen nearly horizontally are the walls; projected orthographically they form a wall raster, the
scan's floor plan. The annotated plan's walls (polygon edges, openings removed) are sampled
as 2D points; a 2D ICP (open3d point-to-point, z = 0) from the scan's wall points to them
estimates the residual misalignment. A correction of more than APPLY_MIN_M and at most
`max_correction_m` is applied: the plan (rooms, passageways, windows) is moved onto the scan
(`corrected_home`), and labelling and pairing use the corrected plan; a larger one, or fewer than
half of the scan's wall points near a plan wall, refuses the floor with the estimated correction
in the message.

`load_plan` reads home.json for labelling and pairing: a passageway or window the parser refuses
(off its wall, heights outside its room) is dropped and reported, not the whole home.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
from matplotlib.path import Path as MplPath

from cuboidmaps import geometry, schema
from cuboidmaps.errors import CuboidmapsError, Problem
from cuboidmaps.schema import Floor, Home

#: Corrections below this (metres of the largest displacement) are ICP's noise, not applied.
APPLY_MIN_M = 0.01
#: Corrections above this refuse the floor: a plan that far off is a different plan.
MAX_CORRECTION_M = 0.25


@dataclass(frozen=True)
class FloorReconstruction:
    """points: (N, 3) float64 fused world points (voxel size `voxel_m`); wall_points: (M, 2)
    the wall-height subset in xy; floor_points: (K, 2) xy of points on the floor."""

    points: np.ndarray
    wall_points: np.ndarray
    floor_points: np.ndarray
    voxel_m: float


@dataclass(frozen=True)
class Alignment:
    """residual_m: RMS distance (m) from the scan's wall points to the plan's walls as given
    (points within the correspondence gate); fitness: the fraction within it; the best rigid 2D
    correction (rotation_deg, translation_m: the motion taking the scan onto the plan) and its
    largest displacement (correction_m); aligned_residual_m: the RMS after it."""

    residual_m: float
    aligned_residual_m: float
    rotation_deg: float
    translation_m: tuple[float, float]
    wall_points: int
    fitness: float
    correction_m: float
    applied: bool = False

    def to_json(self) -> dict:
        # micrometres: ICP's reductions run multi-threaded in open3d and differ in the last
        # bits from run to run; rounded, the same inputs give the same bytes
        d = {k: (round(v, 6) if isinstance(v, float) and not isinstance(v, bool) else v)
             for k, v in self.__dict__.items()}
        d["translation_m"] = [round(v, 6) for v in self.translation_m]
        return d


def fuse_floor(panoramas, floor: Floor, *, voxel_m: float = 0.03, stride: int | None = 1) -> FloorReconstruction:
    """Fuse panoramas of one floor. panoramas: iterable of (depth (H, W), camera_to_world (4, 4));
    `stride` subsamples pixels (an 8K panorama has 33 M; None: width / 1024 per panorama, at
    least 1). `panoramas` may be a generator: each depth is used once and let go. Wall points
    are those between 0.3 m above the lowest floor and 0.3 m below the highest ceiling of the
    floor (the plan's) whose ray is within 45 degrees of horizontal. Floor points are those
    within 0.05 m of the measured floor: the median height of the points seen about 64
    degrees below horizontal (the plan's floor_z where none is; a plan's heights may be off)."""
    z_floor = min(r.floor_z for r in floor.rooms)
    z_ceil = max(r.ceiling_z for r in floor.rooms)
    chunks, wall_mask, floor_mask = [], [], []
    for depth, pose in panoramas:
        depth = np.asarray(depth)
        step = stride if stride is not None else max(1, depth.shape[1] // 1024)
        d = np.ascontiguousarray(depth[::step, ::step])  # a copy: the full depth can go
        o, dirs = geometry.equirect_rays(depth.shape[0], depth.shape[1], pose, dtype=np.float64, stride=step)
        del depth
        ok = np.isfinite(d) & (d > 0)
        pts = o + dirs[ok] * d[ok][:, None]
        chunks.append(pts)
        horiz = np.abs(dirs[ok][:, 2]) < np.sqrt(0.5)
        wall_mask.append(horiz & (pts[:, 2] > z_floor + 0.3) & (pts[:, 2] < z_ceil - 0.3))
        floor_mask.append(pts[dirs[ok][:, 2] < -0.9, 2])  # steeply down: the floor under the camera
    if not chunks:
        raise CuboidmapsError(None, "panoramas", f"floor {floor.id!r} has no panoramas with depth")
    pts = np.concatenate(chunks)
    down = np.concatenate(floor_mask)
    z_meas = float(np.median(down)) if down.size else z_floor
    labels = np.concatenate(wall_mask).astype(np.float64) + 2 * (np.abs(pts[:, 2] - z_meas) < 0.05)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    # carry the wall / floor flags through the voxel grid as a colour channel
    pc.colors = o3d.utility.Vector3dVector(np.stack([labels, labels, labels], 1) / 3.0)
    pc = pc.voxel_down_sample(voxel_m)
    fused = np.asarray(pc.points)
    flag = np.rint(np.asarray(pc.colors)[:, 0] * 3.0)
    return FloorReconstruction(points=fused, wall_points=fused[flag == 1][:, :2],
                               floor_points=fused[flag == 2][:, :2], voxel_m=voxel_m)


def annotated_wall_points(floor: Floor, spacing_m: float = 0.02) -> np.ndarray:
    """(N, 2) points every `spacing_m` along the rooms' polygon edges (walls' inner faces)."""
    out = []
    for r in floor.rooms:
        v = r.vertices
        for k in range(len(v)):
            a, b = v[k], v[(k + 1) % len(v)]
            n = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing_m)) + 1)
            s = np.linspace(0.0, 1.0, n)[:, None]
            out.append(a + s * (b - a))
    return np.concatenate(out)


def align_floorplan(rec: FloorReconstruction, floor: Floor, *, tolerance_m: float = 0.05,
                    max_correction_m: float = MAX_CORRECTION_M, path: str = "home.json") -> Alignment:
    """Check the annotated plan against the scan; `applied` when the correction is worth
    applying (more than APPLY_MIN_M); raise CuboidmapsError (naming `path` and the floor) when it
    exceeds `max_correction_m` or fewer than half of the scan's wall points lie within the
    correspondence gate (4 x `tolerance_m`, at least 0.25 m) of the plan's walls."""
    if len(rec.wall_points) < 20:
        raise CuboidmapsError(path, f"floors[{floor.id}]", f"only {len(rec.wall_points)} wall points in the "
                                                           "scan: too few panoramas or no depth to align the plan")
    ann = annotated_wall_points(floor)
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.c_[rec.wall_points, np.zeros(len(rec.wall_points))]))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.c_[ann, np.zeros(len(ann))]))
    # Points farther than max_corr from every annotated wall are furniture or clutter at wall
    # height, not walls: they take no part (ICP's correspondence gate).
    max_corr = max(4 * tolerance_m, 0.25)
    reg0 = o3d.pipelines.registration.evaluate_registration(src, dst, max_corr, np.eye(4))
    # coarse to fine, so a plan off by more than the fine gate is still pulled onto the scan
    T = np.eye(4)
    for gate in (1.0, 0.3, max_corr):
        reg = o3d.pipelines.registration.registration_icp(
            src, dst, gate, T, o3d.pipelines.registration.TransformationEstimationPointToPoint(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=60))
        T = np.asarray(reg.transformation)
    rot = float(np.degrees(np.arctan2(T[1, 0], T[0, 0])))
    extent = float(np.ptp(ann, axis=0).max())
    # how far the correction moves the plan's farthest wall point: the misalignment in metres
    shift = float(np.hypot(T[0, 3], T[1, 3]) + abs(np.radians(rot)) * extent / 2)
    al = Alignment(residual_m=float(reg0.inlier_rmse), aligned_residual_m=float(reg.inlier_rmse),
                   rotation_deg=rot, translation_m=(float(T[0, 3]), float(T[1, 3])),
                   wall_points=len(rec.wall_points), fitness=float(reg0.fitness), correction_m=shift,
                   applied=bool(APPLY_MIN_M < shift <= max_correction_m))
    why = None
    if reg0.fitness < 0.5:
        why = (f"only {reg0.fitness:.0%} of the scan's wall points lie within {max_corr:.2f} m of the plan's walls")
    elif shift > max_correction_m:
        why = (f"the best rigid correction rotates {rot:.2f} deg and moves ({T[0, 3]:.3f}, {T[1, 3]:.3f}) m, "
               f"displacing the plan by up to {shift:.3f} m")
    if why:
        raise CuboidmapsError(path, f"floors[{floor.id}]",
                              f"the floor plan does not align with the depth scan (largest correction applied "
                              f"{max_correction_m} m): {why}")
    return al


def floor_rasters(rec: FloorReconstruction, floor: Floor, metres_per_pixel: float = 0.05):
    """Orthographic rasters over the floor's bounding box (+0.5 m margin), row 0 at max y:
    (scan_floor (H, W) bool: cells holding floor points, plan_floor (H, W) bool: cells inside
    a room polygon, scan_walls (H, W) uint16 wall-point counts, origin (x0, y1) metres)."""
    allv = np.concatenate([r.vertices for r in floor.rooms])
    x0, y0 = allv.min(0) - 0.5
    x1, y1 = allv.max(0) + 0.5
    W = int(np.ceil((x1 - x0) / metres_per_pixel))
    H = int(np.ceil((y1 - y0) / metres_per_pixel))

    def cells(p):
        c = np.floor((p[:, 0] - x0) / metres_per_pixel).astype(int)
        r = np.floor((y1 - p[:, 1]) / metres_per_pixel).astype(int)
        ok = (c >= 0) & (c < W) & (r >= 0) & (r < H)
        return r[ok], c[ok]

    scan_floor = np.zeros((H, W), bool)
    r, c = cells(rec.floor_points)
    scan_floor[r, c] = True
    # the voxel grid leaves gaps of about one voxel between floor samples: close them
    k = max(1, int(np.ceil(rec.voxel_m / metres_per_pixel)))
    if k > 1 or rec.voxel_m >= metres_per_pixel:
        kernel = np.ones((2 * k + 1, 2 * k + 1), np.uint8)
        scan_floor = cv2.morphologyEx(scan_floor.astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool)
    walls = np.zeros((H, W), np.uint16)
    r, c = cells(rec.wall_points)
    np.add.at(walls, (r, c), 1)
    ys, xs = np.mgrid[0:H, 0:W]
    centres = np.stack([x0 + (xs.ravel() + 0.5) * metres_per_pixel, y1 - (ys.ravel() + 0.5) * metres_per_pixel], 1)
    plan = np.zeros(H * W, bool)
    for room in floor.rooms:
        plan |= MplPath(room.vertices).contains_points(centres)
    return scan_floor, plan.reshape(H, W), walls, (float(x0), float(y1))


def floorplan_iou(rec: FloorReconstruction, floor: Floor, metres_per_pixel: float = 0.05) -> float:
    """IoU of the scan's floor area and the plan's room area on the floor raster."""
    scan, plan, _, _ = floor_rasters(rec, floor, metres_per_pixel)
    union = (scan | plan).sum()
    return float((scan & plan).sum() / union) if union else 0.0


# ---------------------------------------------------------------- the plan labelling and pairing use
def _floor_moved(floor: Floor, rotation_deg: float, translation: tuple[float, float]) -> Floor:
    """The floor's plan moved by the inverse of the scan-to-plan correction (p_scan = R^T (p_plan
    - t)): rooms, passageways and windows in the scan's (the poses') frame."""
    a = np.radians(rotation_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    t = np.asarray(translation, dtype=np.float64)

    def move(pts):
        q = (np.asarray(pts, dtype=np.float64) - t) @ R  # row vectors: (p - t) R == R^T (p - t)
        return tuple((round(float(x), 9), round(float(y), 9)) for x, y in q)

    rooms = tuple(replace(r, polygon=move(r.polygon)) for r in floor.rooms)
    passes = tuple(replace(p, segment=move(p.segment)) for p in floor.passageways)
    wins = tuple(replace(w, segment=move(w.segment)) for w in floor.windows)
    return replace(floor, rooms=rooms, passageways=passes, windows=wins)


def corrected_home(home: Home, alignments: dict) -> Home:
    """`home` with each floor whose alignment (Alignment.to_json(), by floor id) says `applied`
    moved onto the scan; other floors as they are."""
    floors = []
    for f in home.floors:
        al = alignments.get(f.id) or {}
        floors.append(_floor_moved(f, al["rotation_deg"], tuple(al["translation_m"])) if al.get("applied") else f)
    return replace(home, floors=tuple(floors))


def _bad_opening(field: str):
    """(floor index, "passageways"|"windows", index) when a problem's field names one opening."""
    import re

    m = re.match(r"floors\[(\d+)\]\.(passageways|windows)\[(\d+)\]", field or "")
    return (int(m.group(1)), m.group(2), int(m.group(3))) if m else None


def load_plan(home_dir) -> tuple[Home, list[Problem]]:
    """home.json as labelling and pairing read it: (home, problems). A passageway or window the
    parser refuses is dropped (reported, one problem each) and the rest of the home is kept; any
    other problem (unreadable JSON, a bad room, panorama or id) raises CuboidmapsError with every
    problem found. The file is read once: this is the one place that refuses a plan."""
    path = Path(home_dir) / schema.HOME_JSON
    raw, problems = schema.read_json(path)
    if not problems:
        home, problems = schema.parse_home(raw, str(path))
        if not problems:
            return home, []
        bad = {_bad_opening(p.field) for p in problems}
        if None not in bad:
            for fi, kind, j in sorted(bad, reverse=True):
                del raw["floors"][fi][kind][j]
            # an opening is checked against the rooms, never a room against the openings, so the
            # plan without the refused ones parses clean; a problem here would still be reported
            home, again = schema.parse_home(raw, str(path))
            if not again:
                return home, _dropped(problems)
            problems = problems + again
    raise CuboidmapsError.from_problems(problems)


def _dropped(problems: list[Problem]) -> list[Problem]:
    """The refused openings' problems as load_plan reports them: left out, the rest labelled."""
    return [Problem(p.path, p.field, f"{p.message}; this opening is left out, the rest of the home is labelled")
            for p in problems]
