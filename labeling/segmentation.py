"""Face segmentation of a panorama from its room's floor plan, with depth-aware occlusion.

Thesis §3.1.2.2: the room's walls are projected back into the panorama; the rest of the upper
pixels are ceiling, the lower ones floor. Here every pixel's ray is intersected with the room's
own surfaces (each polygon edge as a vertical wall from floor_z to ceiling_z, the ceiling and
the floor as the polygon at their heights), and the measured depth decides what the pixel shows:

- depth agrees with the nearest surface (within max(tol_abs, tol_rel * distance)): that face;
- depth is shorter: something stands in front (``occluded``: furniture, people, the camera rig);
- depth is longer (or no hit) where the wall has a passageway or a window: that opening;
- depth is longer elsewhere: ``mismatch`` (the floor plan disagrees with the scan);
- depth is NaN, 0 or negative: ``invalid`` (no measurement: never a face, an occluder or seen
  through). inf is a measurement: the ray met nothing (the sky through a window, an open arch).

The room's floor and ceiling heights are the depth-measured ones where the caller has them
(`heights`, from cuboids.fit_height): a plan whose heights are wrong must not decide which
pixels are ceiling. An opening that reaches the plan's floor reaches the measured floor.

Index mask values (int16): see `LEGEND_KINDS`; walls are numbered by polygon edge, openings by
their order in home.json. `legend` lists each value used with its kind, room, wall edge or id.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from matplotlib.path import Path as MplPath

from cuboidmaps import conventions as cv
from cuboidmaps import geometry
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.schema import Home, Room, wall_edge

UNKNOWN, FLOOR, CEILING, OCCLUDED, MISMATCH, INVALID = 0, 1, 2, 3, 4, 5
WALL_BASE = 10  # wall edge k -> 10 + k
PASSAGE_BASE = 1000  # passageway j of the floor -> 1000 + j
WINDOW_BASE = 2000  # window j of the floor -> 2000 + j
LEGEND_KINDS = {UNKNOWN: "unknown", FLOOR: "floor", CEILING: "ceiling", OCCLUDED: "occluded", MISMATCH: "mismatch",
                INVALID: "invalid"}


@dataclass(frozen=True)
class Segmentation:
    """mask: (H, W) int16 face indices; legend: [{"index", "kind", "room", "edge"|"id"}];
    model_distance: (H, W) float32 metres to the room's own surface along each ray (inf where
    the ray leaves the room's height range without a hit, which cannot happen inside it), or
    None where segment_panorama was asked not to keep it."""

    mask: np.ndarray
    legend: list[dict]
    model_distance: np.ndarray

    def fraction(self, index: int) -> float:
        return float((self.mask == index).mean())


def room_surface_distance(room: Room, origin: np.ndarray, dirs: np.ndarray):
    """Distance along rays to the room's own surfaces from inside it.

    origin: (3,) metres; dirs: (H, W, 3) unit world directions. Returns (t (H, W) float64,
    surface (H, W) int16: FLOOR, CEILING or WALL_BASE + edge, hit point (H, W, 3))."""
    v = room.vertices
    n = len(v)
    ox, oy, oz = origin
    dx, dy, dz = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    best_t = np.full(dirs.shape[:2], np.inf)
    surface = np.full(dirs.shape[:2], UNKNOWN, np.int16)
    for k in range(n):
        a, b = v[k], v[(k + 1) % n]
        ex, ey = b[0] - a[0], b[1] - a[1]
        # o + t d = a + s e  (in xy): solve the 2x2 system by Cramer's rule
        den = dx * (-ey) - dy * (-ex)
        with np.errstate(divide="ignore", invalid="ignore"):
            rx, ry = a[0] - ox, a[1] - oy
            t = (rx * (-ey) - ry * (-ex)) / den
            s = (dx * ry - dy * rx) / den
        z = oz + t * dz
        ok = (np.abs(den) > 1e-12) & (t > 1e-9) & (s >= 0) & (s <= 1) & (z >= room.floor_z) & (z <= room.ceiling_z)
        closer = ok & (t < best_t)
        best_t[closer] = t[closer]
        surface[closer] = WALL_BASE + k
    path = MplPath(v)
    for z_plane, label, sign in ((room.ceiling_z, CEILING, 1), (room.floor_z, FLOOR, -1)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (z_plane - oz) / dz
        ok = (sign * dz > 1e-12) & (t > 0) & (t < best_t)
        if ok.any():
            px = ox + t[ok] * dx[ok]
            py = oy + t[ok] * dy[ok]
            inside = path.contains_points(np.stack([px, py], axis=1), radius=1e-6)
            # a point on the polygon's boundary counts as inside (matplotlib's radius sign
            # depends on orientation, so test both)
            inside |= path.contains_points(np.stack([px, py], axis=1), radius=-1e-6)
            idx = np.flatnonzero(ok)[inside]
            flat_t, flat_s = best_t.reshape(-1), surface.reshape(-1)
            flat_t[idx] = t.reshape(-1)[idx]
            flat_s[idx] = label
    hit = origin + dirs * np.where(np.isfinite(best_t), best_t, 0.0)[..., None]
    return best_t, surface, hit


def _is_convex(v: np.ndarray) -> bool:
    e = np.roll(v, -1, axis=0) - v
    cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    return bool(np.all(cross >= -1e-12) or np.all(cross <= 1e-12))


class _ConvexBands:
    """Exit distances from inside a convex room, by planes, in the panorama frame.

    For a camera inside a convex room a ray leaves through the nearest plane it moves towards,
    so no inside-polygon test is needed; and with each plane's normal rotated into the panorama
    frame, n . d over the image is cos(theta_i) (a cos(phi_j) + b sin(phi_j)) + c sin(theta_i):
    two broadcast operations per plane, no (H, W, 3) ray array at all. float32 throughout
    (1e-7 relative: 1 micrometre at 10 m)."""

    def __init__(self, room: Room, pose: np.ndarray, h: int, w: int):
        self.R = pose[:3, :3]
        self.o = pose[:3, 3]
        phi = (0.5 - (np.arange(w) + 0.5) / w) * 2 * np.pi
        self.cp = np.cos(phi).astype(np.float32)[None, :]
        self.sp = np.sin(phi).astype(np.float32)[None, :]
        theta = (0.5 - (np.arange(h) + 0.5) / h) * np.pi
        self.ct = np.cos(theta).astype(np.float32)[:, None]
        self.st = np.sin(theta).astype(np.float32)[:, None]
        v = room.vertices
        self.planes = []  # (surface id, outward normal (3,), signed distance of the camera inside)
        for k, n2 in enumerate(geometry.polygon_outward_normals(v)):
            a = v[k]
            n = np.array([n2[0], n2[1], 0.0])
            self.planes.append((WALL_BASE + k, n, float(n[:2] @ (a - self.o[:2]))))
        self.planes.append((CEILING, np.array([0.0, 0.0, 1.0]), room.ceiling_z - self.o[2]))
        self.planes.append((FLOOR, np.array([0.0, 0.0, -1.0]), self.o[2] - room.floor_z))

    def dot(self, n_world, r0: int, r1: int) -> np.ndarray:
        """(r1 - r0, W) float32: n_world . d for the band's rays."""
        m = (self.R.T @ np.asarray(n_world, dtype=np.float64)).astype(np.float32)
        return self.ct[r0:r1] * (m[0] * self.cp + m[1] * self.sp) + m[2] * self.st[r0:r1]

    def exit(self, r0: int, r1: int):
        t_best = None
        surface = None
        for sid, n, num in self.planes:
            den = self.dot(n, r0, r1)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.float32(num) / den
            t[den <= 1e-7] = np.inf
            if t_best is None:
                t_best, surface = t, np.full(t.shape, sid, np.int16)
            else:
                better = t < t_best
                t_best = np.where(better, t, t_best)
                surface[better] = sid
        return t_best, surface


#: Pixels per row band on the upright path: its dozen passes over a band stay in the cache
#: (an 8K band of 32 rows is 1 MB a float32 array) and reuse the same buffers.
UPRIGHT_BAND_PIXELS = 1 << 18


class _UprightBands:
    """Exit distances from inside a convex room seen by an upright camera (its pose maps up to
    up: every real panorama rig, and pose_from_position_yaw), in separable form.

    A wall is vertical, so a ray's distance to it is its horizontal distance along the ray's
    azimuth, hdist(column), over cos(latitude(row)); the ceiling and floor are at a distance that
    depends on the row only. So the exit distance is min(hdist[j] / cos(theta_i), v[i]) and the
    face is the column's wall or the row's ceiling / floor: one broadcast operation per pixel,
    and an opening's pixels are found within its own columns (its wall coordinate depends on the
    column only, its height on the row and column through hdist[j] tan(theta_i))."""

    def __init__(self, room: Room, pose: np.ndarray, h: int, w: int):
        R, o = pose[:3, :3], pose[:3, 3]
        self.o = o
        phi = (0.5 - (np.arange(w) + 0.5) / w) * 2 * np.pi
        # world azimuth directions of the columns (the camera's yaw folded in)
        dirs = cv.rotate(np.stack([np.cos(phi), np.sin(phi), np.zeros(w)], axis=1), R)
        self.dx, self.dy = dirs[:, 0], dirs[:, 1]
        theta = (0.5 - (np.arange(h) + 0.5) / h) * np.pi
        self.tan = np.tan(theta)
        self.inv_ct = (1.0 / np.cos(theta)).astype(np.float32)
        st = np.sin(theta)
        with np.errstate(divide="ignore"):
            up = np.where(st > 1e-12, (room.ceiling_z - o[2]) / st, np.inf)
            down = np.where(st < -1e-12, (o[2] - room.floor_z) / -st, np.inf)
        self.vdist = np.minimum(up, down).astype(np.float32)
        self.vface = np.where(st > 0, CEILING, FLOOR).astype(np.int16)
        v = room.vertices
        hd = np.full(w, np.inf)
        wall = np.full(w, UNKNOWN, np.int16)
        for k, n in enumerate(geometry.polygon_outward_normals(v)):
            a = v[k]
            num = float(n @ (a - o[:2]))
            den = n[0] * self.dx + n[1] * self.dy
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(den > 1e-12, num / den, np.inf)
            closer = t < hd
            hd[closer] = t[closer]
            wall[closer] = WALL_BASE + k
        self.hdist = hd.astype(np.float32)
        self.hdist64 = hd
        self.wall = wall

    def exit(self, r0: int, r1: int, out=None):
        """(t (n, W) float32, surface (n, W) int16) for rows r0..r1; `out` = (t, surface, bool
        scratch) buffers of that shape to fill (no fresh memory per band: page faults on new
        arrays cost more than the arithmetic here)."""
        n = r1 - r0
        if out is None:
            out = (np.empty((n, len(self.hdist)), np.float32), np.empty((n, len(self.hdist)), np.int16),
                   np.empty((n, len(self.hdist)), bool))
        t, surface, wall_wins = out
        np.multiply(self.hdist[None, :], self.inv_ct[r0:r1, None], out=t)
        tv = self.vdist[r0:r1, None]
        np.less(t, tv, out=wall_wins)
        np.minimum(t, tv, out=t)
        surface[...] = self.vface[r0:r1, None]
        np.copyto(surface, self.wall[None, :], where=wall_wins)
        return t, surface

    def opening(self, k: int, a, e, s_range, z_range, r0: int, r1: int, t_shape):
        """(rows, cols) index arrays of the band's pixels on wall edge k inside the opening."""
        s = float(e[:2] @ (self.o[:2] - a)) + self.hdist64 * (e[0] * self.dx + e[1] * self.dy)
        cols = np.flatnonzero((self.wall == WALL_BASE + k) & (s >= s_range[0]) & (s <= s_range[1]))
        if cols.size == 0:
            return None
        z = self.o[2] + self.tan[r0:r1, None] * self.hdist64[None, cols]
        inside = (z >= z_range[0]) & (z <= z_range[1])
        return inside, cols


def _openings_on_wall(home: Home, room: Room, heights=None):
    """[(edge k, kind "passageway"|"window", index value, id, (s0, s1) metres along the edge,
    (z0, z1))] for every opening of `room` lying on one of its edges. With `heights` (the
    measured floor and ceiling), a passageway that reaches the plan's floor (the higher of its
    two rooms', where a plan clamps it) starts at the measured floor, and one that reaches the
    plan's ceiling ends at the measured ceiling."""
    rooms = home.rooms()
    out = []
    for floor in home.floors:
        if room not in floor.rooms:
            continue
        items = [(PASSAGE_BASE + j, "passageway", p.id, p.segment, p.bottom_z, p.top_z, p.thickness, p.rooms)
                 for j, p in enumerate(floor.passageways) if room.id in p.rooms]
        items += [(WINDOW_BASE + j, "window", w.id, w.segment, w.sill_z, w.head_z, w.thickness, ())
                  for j, w in enumerate(floor.windows) if w.room == room.id]
        for value, kind, oid, seg, z0, z1, thick, joins in items:
            found = wall_edge(seg, room, thick)
            if heights is not None and joins:
                if z0 <= max(rooms[r].floor_z for r in joins if r in rooms) + 0.02:
                    z0 = min(z0, heights[0])
                if z1 >= min(rooms[r].ceiling_z for r in joins if r in rooms) - 0.02:
                    z1 = max(z1, heights[1])
            if found is not None:
                out.append((found[0], kind, value, oid, found[1], (z0, z1)))
    return out


def _add_counts(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Two bincounts added, the shorter padded with zeros."""
    if len(a) < len(b):
        a, b = b, a
    a = a.copy()
    a[:len(b)] += b
    return a


def segment_panorama(home: Home, room_id: str, depth: np.ndarray, camera_to_world, *,
                     tol_abs: float = 0.05, tol_rel: float = 0.02, heights=None,
                     model_distance: bool = True) -> Segmentation:
    """Segment one panorama taken inside room `room_id` of `home`.

    depth: (H, W) metres along the ray (inf = no hit; NaN, 0 or negative = invalid);
    camera_to_world: (4, 4). Tolerance for "the depth agrees with the surface": max(tol_abs m,
    tol_rel x distance). heights: (floor_z, ceiling_z) metres measured from depth, used instead
    of the plan's (module doc); None keeps the plan's. model_distance=False leaves the
    Segmentation's model_distance None (labelling does not use it: 128 MB less at 8K).
    """
    rooms = home.rooms()
    if room_id not in rooms:
        raise CuboidmapsError(None, "room", f"room {room_id!r} is not in home {home.id!r}")
    room = rooms[room_id]
    plan_room = room
    if heights is not None:
        room = replace(room, floor_z=float(heights[0]), ceiling_z=float(heights[1]))
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise CuboidmapsError(None, "depth", f"expected (H, W) depth, got shape {depth.shape}")
    h, w = depth.shape
    pose = np.asarray(camera_to_world, dtype=np.float64)
    origin = pose[:3, 3]
    openings = _openings_on_wall(home, plan_room, None if heights is None else (room.floor_z, room.ceiling_z))
    v = room.vertices
    mask = np.empty((h, w), np.int16)
    model = np.empty((h, w), np.float32) if model_distance else None
    # row bands bound the memory: an 8K panorama's float64 rays alone would take 800 MB
    band = max(1, (1 << 21) // w)
    convex = upright = None
    if _is_convex(v):
        if abs(pose[2, 2] - 1.0) < 1e-9:
            upright = _UprightBands(room, pose, h, w)
            band = max(1, UPRIGHT_BAND_PIXELS // w)
        else:
            convex = _ConvexBands(room, pose, h, w)
    xs = np.arange(w) + 0.5
    bufs = counts = None
    for r0 in range(0, h, band):
        r1 = min(h, r0 + band)
        n = r1 - r0
        hit = None
        if bufs is None or bufs[0].shape[0] != n:
            bufs = [None, np.empty((n, w), np.int16), np.empty((n, w), bool),
                    np.empty((n, w), np.float32), np.empty((n, w), np.float32), np.empty((n, w), bool), None]
        # the band's distances and labels are written straight into the outputs (the distances
        # into a band buffer when the caller does not want them)
        if model is not None:
            bufs[0] = model[r0:r1]
        elif bufs[0] is None:
            bufs[0] = np.empty((n, w), np.float32)
        bufs[6] = mask[r0:r1]
        if upright is not None:
            t, surface = upright.exit(r0, r1, out=bufs[:3])
        elif convex is not None:
            t, surface = convex.exit(r0, r1)
        else:  # the general path: each ray against each wall segment and the plan polygon
            gx, gy = np.meshgrid(xs, np.arange(r0, r1) + 0.5)
            dirs = cv.rotate(cv.pixel_to_direction(gx, gy, h, w), pose[:3, :3])
            t, surface, hit = room_surface_distance(room, origin, dirs)
            t = t.astype(np.float32)
        db = depth[r0:r1]
        tol, diff, agree, mb = bufs[3], bufs[4], bufs[5], bufs[6]
        # tol = max(tol_abs, tol_rel * t); t is finite for a camera inside its room
        np.multiply(t, np.float32(tol_rel), out=tol)
        np.maximum(tol, np.float32(tol_abs), out=tol)
        np.subtract(db, t, out=diff)  # inf - inf is NaN: never agrees, as it must not
        np.abs(diff, out=diff)
        np.less_equal(diff, tol, out=agree)
        mb[...] = MISMATCH
        np.copyto(mb, surface, where=agree)
        np.subtract(t, tol, out=diff)
        np.less(db, diff, out=agree)  # shorter than the surface: something stands in front
        mb[agree] = OCCLUDED
        # no measurement (NaN, 0, negative): not a face, not an occluder, never seen through
        np.greater(db, np.float32(0.0), out=agree)
        np.logical_not(agree, out=agree)
        mb[agree] = INVALID
        for k, kind, value, oid, (s0, s1), (z0, z1) in openings:
            a_, b_ = v[k], v[(k + 1) % len(v)]
            e = np.array([*(b_ - a_) / np.linalg.norm(b_ - a_), 0.0])
            if upright is not None:
                got = upright.opening(k, a_, e, (s0, s1), (z0, z1), r0, r1, t.shape)
                if got is None:
                    continue
                inside, cols = got
                sub = mb[:, cols]
                # an opening shows whatever is behind it: longer depth, or the same depth where
                # a door leaf or window pane closes it, so both count (not an occluder in front)
                inside &= (surface[:, cols] == WALL_BASE + k) & (sub != OCCLUDED) & (sub != INVALID)
                sub[inside] = value
                mb[:, cols] = sub
                continue
            on = surface == WALL_BASE + k
            if not on.any():
                continue
            if hit is None:
                tk = t[on]
                sa = float(e[:2] @ (origin[:2] - a_)) + tk * convex.dot(e, r0, r1)[on]
                za = float(origin[2]) + tk * convex.dot([0.0, 0.0, 1.0], r0, r1)[on]
            else:
                hk = hit[on]
                sa = (hk[:, 0] - a_[0]) * e[0] + (hk[:, 1] - a_[1]) * e[1]
                za = hk[:, 2]
            inside = (sa >= s0) & (sa <= s1) & (za >= z0) & (za <= z1)
            sel = np.flatnonzero(on)[inside]
            keep = (mb.reshape(-1)[sel] != OCCLUDED) & (mb.reshape(-1)[sel] != INVALID)
            mb.reshape(-1)[sel[keep]] = value
        if mb is not bufs[6]:
            mask[r0:r1] = mb
        if model is not None and t is not bufs[0]:
            model[r0:r1] = t
        # the values used, counted per band (a whole 8K mask as intp would be 256 MB)
        bc = np.bincount(mask[r0:r1].ravel(), minlength=1)
        counts = bc if counts is None else _add_counts(counts, bc)
    legend = {FLOOR: {"index": FLOOR, "kind": "floor", "room": room_id},
              CEILING: {"index": CEILING, "kind": "ceiling", "room": room_id},
              OCCLUDED: {"index": OCCLUDED, "kind": "occluded", "room": room_id},
              MISMATCH: {"index": MISMATCH, "kind": "mismatch", "room": room_id},
              INVALID: {"index": INVALID, "kind": "invalid", "room": room_id}}
    for k in range(len(room.vertices)):
        legend[WALL_BASE + k] = {"index": WALL_BASE + k, "kind": "wall", "room": room_id, "edge": k}
    for k, kind, value, oid, _, _ in openings:
        legend[value] = {"index": value, "kind": kind, "room": room_id, "id": oid, "edge": k}
    used = set(np.flatnonzero(counts).tolist())
    return Segmentation(mask=mask, legend=[legend[i] for i in sorted(legend) if i in used], model_distance=model)
