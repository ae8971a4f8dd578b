"""Pairs through passageways (thesis §3.2, §3.3.1): which panoramas see into a neighbouring
room, through which passageway, and where that passageway is in the source panorama.

For each passageway and each panorama (the source) in one of its two rooms, the other room is
the destination. Two tests, each from depth, poses and home.json only:

- **panorama test** (the thesis's): the destination panorama's floor point (the floor under its
  camera) is projected into the source, lifted again with the source depth, and the pair holds
  when the lifted point lands within `tol_m` of it and the line of sight to it passes through
  this passageway's opening (`through_opening`: a destination seen through door d0 makes no pair
  for door d1). The thesis says "the destination panorama's location"; a camera centre is empty
  air that no depth sensor returns, so the floor point under it is tested, and the centre counts
  when nothing stands in front of it (through this passageway). A destination panorama whose
  centre is seen is preferred as the pair's (then one whose floor point is). The lifted point
  uses the depth of the neighbouring pixels (their range, widened by `tol_m`), so the answer
  does not depend on where the pixel grid falls on a floor seen at a grazing angle.
- **opening test**: points on a grid over the passageway's rectangle are projected into the
  source; the pair holds when at least `min_open_fraction` of those inside the image are seen
  through (the source depth there is longer than the distance to the opening), i.e. the source
  looks through the opening into the destination even when no destination panorama is in view.
  The destination panorama then is the one of the destination room nearest the passageway.

The passageway's bounding box in the source panorama is the box of its projected rectangle
(columns may wrap across the seam: x0 > x1 then).

Depth pixels that are NaN, 0 or negative carry no measurement: a test point whose depth
neighbourhood holds one is neither seen nor seen through (inf is a measurement: no hit).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps.errors import Problem
from cuboidmaps.schema import Home, Passageway


@dataclass(frozen=True)
class PanoView:
    """What pairing needs of a panorama: id, room, depth (H, W) metres, camera_to_world (4, 4)."""

    id: str
    room: str | None
    depth: np.ndarray
    pose: np.ndarray


@dataclass(frozen=True)
class Pair:
    """source panorama sees room `dest_room` through `passageway`; `dest_pano` is the
    destination panorama; `tests`: which tests found it ("panorama", "opening");
    bbox: [x0, y0, x1, y1] pixels of the passageway in the source (x0 > x1 when it wraps);
    open_fraction: share of the opening's grid seen through; centre_dir: (3,) world unit
    direction from the source camera to the opening's centre."""

    home: str
    source: str
    source_room: str
    dest_pano: str
    dest_room: str
    passageway: str
    tests: tuple[str, ...]
    bbox: tuple[float, float, float, float]
    open_fraction: float
    centre_dir: tuple[float, float, float]


def _project(points: np.ndarray, pose: np.ndarray, h: int, w: int):
    """World points (N, 3) -> (x, y pixels, distance, unit panorama-frame directions)."""
    rel = cv.rotate(points - pose[:3, 3], pose[:3, :3].T)  # R^T (p - c)
    dist = np.linalg.norm(rel, axis=-1)
    x, y = cv.direction_to_pixel(rel, h, w)
    return x, y, dist, rel / dist[:, None]


def depth_range(depth: np.ndarray, x: np.ndarray, y: np.ndarray):
    """(min, max, valid) of the depth of the 2x2 pixels around continuous pixel coordinates
    (wrapping in x); valid is False where one of them is NaN, 0 or negative (min and max are
    then NaN)."""
    h, w = depth.shape
    x0 = np.floor(x - 0.5).astype(int)
    y0 = np.clip(np.floor(y - 0.5).astype(int), 0, h - 1)
    y1 = np.clip(y0 + 1, 0, h - 1)
    vals = np.stack([depth[y0, x0 % w], depth[y0, (x0 + 1) % w], depth[y1, x0 % w], depth[y1, (x0 + 1) % w]])
    valid = np.all(vals > 0, axis=0)  # NaN compares False
    return np.where(valid, vals.min(0), np.nan), np.where(valid, vals.max(0), np.nan), valid


def panorama_visible(src: PanoView, dest_point: np.ndarray, tol_m: float = 0.05, *, in_air: bool = False) -> bool:
    """The thesis's depth test for one world point (3,): lifted with the source depth, does the
    point's pixel land within tol_m of it? With `in_air` (a camera centre: empty air, which no
    depth returns), whether nothing stands in front of it: all four neighbouring depths reach
    at least its distance less tol_m."""
    h, w = src.depth.shape
    x, y, dist, _ = _project(dest_point[None], src.pose, h, w)
    lo, hi, valid = depth_range(src.depth, x, y)
    if in_air:
        return bool(valid[0] and lo[0] >= dist[0] - tol_m)
    return bool(valid[0] and lo[0] - tol_m <= dist[0] <= hi[0] + tol_m)


def through_opening(origin: np.ndarray, point: np.ndarray, p: Passageway) -> bool:
    """Does the straight line from `origin` (3,) to `point` (3,) pass through passageway `p`'s
    rectangle (its segment on the wall's centre line, bottom_z..top_z)?"""
    a, b = np.asarray(p.segment[0], dtype=np.float64), np.asarray(p.segment[1], dtype=np.float64)
    o, q = np.asarray(origin, dtype=np.float64), np.asarray(point, dtype=np.float64)
    d, e = q[:2] - o[:2], b - a
    den = d[0] * (-e[1]) - d[1] * (-e[0])
    if abs(den) < 1e-12:
        return False  # the line of sight runs along the wall
    r = a - o[:2]
    t = (r[0] * (-e[1]) - r[1] * (-e[0])) / den  # along the line of sight
    s = (d[0] * r[1] - d[1] * r[0]) / den  # along the passageway
    z = o[2] + t * (q[2] - o[2])
    return bool(0.0 < t < 1.0 and 0.0 <= s <= 1.0 and p.bottom_z <= z <= p.top_z)


def opening_grid(p: Passageway, floor_z: float, n_u: int = 9, n_z: int = 9, inset: float = 0.1) -> np.ndarray:
    """(n_u * n_z, 3) world points on the passageway's rectangle (its wall centre line),
    `inset` of its width / height in from the edges so the frame itself is not sampled."""
    a, b = np.asarray(p.segment[0]), np.asarray(p.segment[1])
    u = np.linspace(inset, 1 - inset, n_u)
    z = np.linspace(p.bottom_z + inset * (p.top_z - p.bottom_z), p.top_z - inset * (p.top_z - p.bottom_z), n_z)
    uu, zz = np.meshgrid(u, z)
    xy = a + uu.reshape(-1, 1) * (b - a)
    return np.c_[xy, zz.reshape(-1)]


def opening_view(src: PanoView, p: Passageway, tol_m: float = 0.05):
    """(open_fraction, bbox, centre_dir) of passageway `p` seen from `src`: the share of the
    opening's grid points whose source depth is longer than their distance (seen through)."""
    h, w = src.depth.shape
    grid = opening_grid(p, 0.0)
    x, y, dist, _ = _project(grid, src.pose, h, w)
    lo, _, valid = depth_range(src.depth, x, y)
    through = valid & (np.where(valid, lo, 0.0) > dist + tol_m)  # inf: no hit, seen through
    frac = float(through.mean())
    corners = opening_grid(p, 0.0, n_u=17, n_z=17, inset=0.0)
    cx, cy, _, _ = _project(corners, src.pose, h, w)
    centre = np.array([*(np.asarray(p.segment[0]) + np.asarray(p.segment[1])) / 2, (p.bottom_z + p.top_z) / 2])
    d = centre - src.pose[:3, 3]
    d = d / np.linalg.norm(d)
    # the box on the circle of columns: the smallest arc holding every projected column
    xs = np.sort(np.mod(cx, w))
    gaps = np.diff(np.r_[xs, xs[0] + w])
    k = int(np.argmax(gaps))
    x0, x1 = xs[(k + 1) % len(xs)], xs[k]
    # rounded: numpy's SIMD transcendental functions can differ in the last bit between calls on
    # the same values (seen here for arctan2), and the same inputs must give the same bytes
    bbox = tuple(round(float(v), 6) for v in (x0, cy.min(), x1, cy.max()))
    return frac, bbox, tuple(round(float(v), 12) for v in d)


def find_pairs(home: Home, panos: list[PanoView], *, tol_m: float = 0.05, min_open_fraction: float = 0.25
               ) -> tuple[list[Pair], list[Problem]]:
    """All pairs of a home, and problems (passageway rooms without panoramas, ...), which never
    stop the rest."""
    problems: list[Problem] = []
    rooms = home.rooms()
    by_room: dict[str, list[PanoView]] = {}
    for pv in panos:
        if pv.room is not None:
            by_room.setdefault(pv.room, []).append(pv)
    pairs: list[Pair] = []
    for floor in home.floors:
        for p in floor.passageways:
            for src_room, dst_room in (p.rooms, p.rooms[::-1]):
                dests = by_room.get(dst_room, [])
                if not dests:
                    problems.append(Problem(f"homes/{home.id}/home.json", f"passageways[{p.id}]",
                                            f"room {dst_room!r} has no panoramas: no pair into it"))
                    continue
                fz = rooms[dst_room].floor_z
                mid = (np.asarray(p.segment[0]) + np.asarray(p.segment[1])) / 2
                for src in by_room.get(src_room, []):
                    frac, bbox, cdir = opening_view(src, p, tol_m)
                    o = src.pose[:3, 3]

                    def sees(q, in_air=False):
                        return panorama_visible(src, q, tol_m, in_air=in_air) and through_opening(o, q, p)

                    # the camera centre in plain view (nothing in front of it, through this
                    # passageway) is the stronger evidence; the floor point under it otherwise
                    centre = [d for d in dests if sees(d.pose[:3, 3], in_air=True)]
                    seen = centre + [d for d in dests if d not in centre
                                     and sees(np.array([d.pose[0, 3], d.pose[1, 3], fz]))]
                    tests = []
                    if seen:
                        tests.append("panorama")
                    if frac >= min_open_fraction:
                        tests.append("opening")
                    if not tests:
                        continue
                    pool = centre or seen or dests
                    dest = min(pool, key=lambda d: (float(np.linalg.norm(d.pose[:2, 3] - mid)), d.id))
                    pairs.append(Pair(home=home.id, source=src.id, source_room=src_room, dest_pano=dest.id,
                                      dest_room=dst_room, passageway=p.id, tests=tuple(tests), bbox=bbox,
                                      open_fraction=frac, centre_dir=cdir))
    pairs.sort(key=lambda q: (q.source, q.passageway, q.dest_room))
    return pairs, problems
