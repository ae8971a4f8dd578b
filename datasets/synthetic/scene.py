"""A generated home's surfaces, the ray caster over them, and the truth they imply.

A home is built in its own axis-aligned frame (plan.py) and turned about world z by the plan's
`world_yaw` (`plan.home_to_world`). Everything the renderer draws is produced once by
`scene_rects`, in the home frame: axis-aligned rectangles (`Rect`: walls, floors, ceilings,
skirting, tunnels, fixtures, furniture) and general quads (`Quad`: the door leaves, swung by any
angle). The Blender job turns their corners into the world and meshes them; `Caster`
intersects the same surfaces in numpy (rays given in the world are turned into the home frame:
distances are unchanged), so the truth (`visibility`, `truth_mask`) and the render come from the
same geometry. `to_home` and `truth_json` write the raw format's home.json and the synthetic
truth.json, both in world coordinates; truth.json names each wall as the room's cuboid does
(`cuboidmaps.geometry.plan_box` of home.json's polygon: the frame labelling uses), and keeps the
generator's own name beside it ("home_face").
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import geometry, schema
from cuboidmaps.cuboidmap import viewer_face_map

from .plan import (FIXTURE_OFFSET, GENERATOR_VERSION, HDR_SCALE, SEAL, WALL_FACES, Camera, HomePlan, Opening,
                   Space, _r, face_frame, home_to_world)

#: Skirting stops this far (metres) short of an opening's jamb, so that its end does not lie in
#: the jamb's plane (the jamb's seal reaches SEAL into the room).
SKIRTING_GAP = 0.005


# ---------------------------------------------------------------- surfaces
@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle (home frame): the plane coord[axis] = c, bounds lo..hi (2,) on
    the other two axes in increasing axis order ((y, z) for axis 0, (x, z) for 1, (x, y) for
    2), facing `normal` (+1 / -1 along axis). `key` is the legend entry it belongs to (the mask
    value's meaning), `material` its material key; `opaque` False for window panes (the mask
    and depth see them, visibility looks through them)."""

    key: str
    material: str
    axis: int
    c: float
    lo: tuple[float, float]
    hi: tuple[float, float]
    normal: int
    opaque: bool = True

    def corners(self) -> np.ndarray:
        """(4, 3) corners, counter-clockwise seen from the side the rectangle faces."""
        a, b = [k for k in range(3) if k != self.axis]
        pts = [(self.lo[0], self.lo[1]), (self.hi[0], self.lo[1]), (self.hi[0], self.hi[1]), (self.lo[0], self.hi[1])]
        out = np.zeros((4, 3))
        for i, (p, q) in enumerate(pts):
            out[i, self.axis], out[i, a], out[i, b] = self.c, p, q
        # (a, b, axis) is a cyclic permutation of (x, y, z) only for axis 0 and 2
        right_handed = self.axis != 1
        if (self.normal > 0) != right_handed:
            out = out[::-1]
        return out


@dataclass(frozen=True)
class Quad:
    """A rectangle in any orientation (home frame): corners (4, 3) metres p0, p1, p2, p3 with
    p1 - p0 perpendicular to p3 - p0 (p2 = p1 + p3 - p0). A sheet: both sides are surfaces
    (a door leaf), so the order only sets the normal Blender reports."""

    key: str
    material: str
    pts: tuple[tuple[float, float, float], ...]
    opaque: bool = True

    def corners(self) -> np.ndarray:
        return np.asarray(self.pts, dtype=np.float64).reshape(4, 3)


def legend(plan: HomePlan) -> list[dict]:
    """Mask ids in order: entry k (k >= 1) is what mask value k shows; 0 means no surface.
    Each entry: {"id", "key", "kind": "space_face" | "passageway" | "window" | "light" |
    "furniture" | "door_leaf", and "space", "face", "passageway", "window", "light",
    "furniture", "door_leaf" as apply}. Faces are the generator's own names (home frame);
    truth.json renames them to the room cuboid's (`truth_json`). A space face's key covers
    every wall of that outward normal (an L-shaped room's two) and the skirting along them."""
    out = []
    for s in plan.spaces:
        for f in cv.FACE_NAMES:
            out.append({"kind": "space_face", "key": f"{s.id}/{f}", "space": s.id, "face": f})
    for p in plan.passageways:
        out.append({"kind": "passageway", "key": p.id, "passageway": p.id, "spaces": list(p.spaces)})
    for w in plan.windows:
        out.append({"kind": "window", "key": w.id, "window": w.id, "space": w.spaces[0], "face": w.faces[0]})
    for li in plan.lights:
        out.append({"kind": "light", "key": li.id, "light": li.id, "space": li.space, "face": li.face})
    for f in plan.furniture:
        out.append({"kind": "furniture", "key": f.id, "furniture": f.id, "space": f.space})
    for d in plan.door_leaves:
        out.append({"kind": "door_leaf", "key": d.id, "door_leaf": d.id, "space": d.space, "passageway": d.passageway})
    for k, e in enumerate(out):
        e["id"] = k + 1
    return out


def _wall_rects(key: str, axis: int, plane: float, inward: int, lo: float, hi: float, height: float,
                holes: list[tuple[float, float, float, float]], seal_lo: float, seal_hi: float,
                seal: float) -> list[Rect]:
    """A wall (plane coord[axis] = plane, lo..hi along its in-plane axis, 0..height) with
    rectangular holes (u0, u1, z0, z1) as grid cells; its ends are extended by seal_lo / seal_hi
    and its foot and head by `seal` (hidden behind the neighbouring faces) so corners are
    crack-free. A reflex corner gets no seal (the extension would show in the room)."""
    us = sorted({lo, hi, *[min(max(h[k], lo), hi) for h in holes for k in (0, 1)]})
    zs = sorted({0.0, height, *[min(max(h[k], 0.0), height) for h in holes for k in (2, 3)]})
    out = []
    for i in range(len(us) - 1):
        for j in range(len(zs) - 1):
            uc, zc = (us[i] + us[i + 1]) / 2, (zs[j] + zs[j + 1]) / 2
            if any(h[0] < uc < h[1] and h[2] < zc < h[3] for h in holes):
                continue
            u0 = us[i] - (seal_lo if i == 0 else 0.0)
            u1 = us[i + 1] + (seal_hi if i == len(us) - 2 else 0.0)
            z0 = zs[j] - (seal if j == 0 else 0.0)
            z1 = zs[j + 1] + (seal if j == len(zs) - 2 else 0.0)
            out.append(Rect(key, key, axis, plane, (u0, z0), (u1, z1), inward))
    return out


def _space_walls(s: Space) -> list[tuple[str, int, float, int, float, float, str, str, bool]]:
    """Every wall of a space: (face named by outward normal, axis, plane, inward sign, lo, hi,
    kind of the lo end, kind of the hi end ("corner" or "reflex"), whether it is an outer wall
    (the box's side, which holds openings and fixtures))."""
    out = []
    for face in WALL_FACES:
        axis, plane, inward = s.wall_plane(face)
        lo, hi = s.wall_extent(face)
        out.append((face, axis, plane, inward, lo, hi, "corner", "corner", True))
    for face, axis, plane, inward, lo, hi, lo_reflex in s.notch_walls():
        out.append((face, axis, plane, inward, lo, hi, "reflex" if lo_reflex else "corner",
                    "corner" if lo_reflex else "reflex", False))
    return out


def _floor_cells(s: Space) -> list[tuple[float, float, float, float]]:
    """The space's floor outline as rectangles (x0, y0, x1, y1) sharing edges: the grid of the
    box cut at the notches' sides, less the cells inside a notch."""
    xs = sorted({s.x0, s.x1, *[n[k] for n in s.notches for k in (0, 2)]})
    ys = sorted({s.y0, s.y1, *[n[k] for n in s.notches for k in (1, 3)]})
    out = []
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            xc, yc = (xs[i] + xs[i + 1]) / 2, (ys[j] + ys[j + 1]) / 2
            if not any(n[0] < xc < n[2] and n[1] < yc < n[3] for n in s.notches):
                out.append((xs[i], ys[j], xs[i + 1], ys[j + 1]))
    return out


def _skirting_rects(s: Space, key: str, axis: int, plane: float, inward: int, lo: float, hi: float,
                    ends: tuple[str, str], cuts: list[tuple[float, float]], height: float, depth: float,
                    seal: float) -> list[Rect]:
    """Skirting along one wall: a board `depth` thick and `height` tall (front, top, end caps),
    cut at `cuts` (u0, u1) (openings reaching the floor). At a corner a y-wall's board stops at
    the x-wall's board (the two never overlap); at a reflex corner the x-wall's board runs on by
    its depth and is capped; at an opening each piece is capped."""
    pieces, start, kind = [], lo, ends[0]
    for c0, c1 in sorted(cuts):
        if c1 <= start or c0 >= hi:
            continue
        if c0 - SKIRTING_GAP > start:
            pieces.append((start, c0 - SKIRTING_GAP, kind, "jamb"))
        start, kind = c1 + SKIRTING_GAP, "jamb"
    if hi > start:
        pieces.append((start, hi, kind, ends[1]))
    front_c = plane + inward * depth
    n_lo, n_hi = sorted((plane, front_c))
    other = 1 - axis  # the axis along the wall (y for x-walls) is the caps' plane axis
    out = []
    for a, b, ka, kb in pieces:
        if axis == 1:  # y-walls stop at the x-walls' boards
            a += depth if ka == "corner" else 0.0
            b -= depth if kb == "corner" else 0.0
        else:  # x-walls run on round a reflex corner
            a -= depth if ka == "reflex" else 0.0
            b += depth if kb == "reflex" else 0.0
        if b - a <= 1e-6:
            continue
        # the front tucks into what it meets at a corner (the wall, or the x-wall's board)
        fa, fb = a - (seal if ka == "corner" else 0.0), b + (seal if kb == "corner" else 0.0)
        out.append(Rect(key, "skirting", axis, front_c, (fa, -seal), (fb, height), inward))
        top_lo, top_hi = ((n_lo, a), (n_hi, b)) if axis == 0 else ((a, n_lo), (b, n_hi))
        out.append(Rect(key, "skirting", 2, height, top_lo, top_hi, 1))
        for u, kind_, sign in ((a, ka, -1), (b, kb, 1)):
            if kind_ == "jamb" or (kind_ == "reflex" and axis == 0):
                out.append(Rect(key, "skirting", other, u, (n_lo, -seal), (n_hi, height), sign))
    return out


def _tunnel(key: str, material: str, axis: int, c_a: float, c_b: float, lo: float, hi: float, bottom: float,
            top: float, seal: float, floor: bool) -> list[Rect]:
    """The four (or three, without `floor`) faces lining an opening through a wall gap between
    the planes c_a < c_b along `axis`; the opening spans lo..hi along the wall, bottom..top."""
    other = 1 - axis  # the wall's horizontal in-plane axis
    a0, a1 = c_a - seal, c_b + seal
    out = []
    for u, nrm in ((lo, 1), (hi, -1)):  # jambs, facing into the opening
        # in-plane axes of a jamb: (the wall's normal axis, z) whichever the wall
        out.append(Rect(key, material, other, u, (a0, bottom - seal), (a1, top + seal), nrm))
    span_lo = (a0, lo) if axis == 0 else (lo, a0)
    span_hi = (a1, hi) if axis == 0 else (hi, a1)
    out.append(Rect(key, material, 2, top, span_lo, span_hi, -1))  # head, facing down
    if floor:
        f_lo = (c_a, lo) if axis == 0 else (lo, c_a)
        f_hi = (c_b, hi) if axis == 0 else (hi, c_b)
        out.append(Rect(key, material, 2, bottom, f_lo, f_hi, 1))  # threshold / sill, facing up
    return out


def scene_rects(plan: HomePlan, seal: float = SEAL) -> list:
    """Every surface of the home in its own frame: `Rect`s and the door leaves' `Quad`s (see
    the module docstring)."""
    out: list = []
    holes: dict[tuple[str, str], list] = {}
    for o in plan.passageways + plan.windows:
        for sid, face in zip(o.spaces, o.faces):
            holes.setdefault((sid, face), []).append((o.lo, o.hi, o.bottom, o.top))
    for s in plan.spaces:
        for x0, y0, x1, y1 in _floor_cells(s):
            out.append(Rect(f"{s.id}/floor", f"{s.id}/floor", 2, 0.0, (x0, y0), (x1, y1), 1))
            out.append(Rect(f"{s.id}/ceiling", f"{s.id}/ceiling", 2, s.height, (x0, y0), (x1, y1), -1))
        skirt = plan.skirting.get(s.id)
        for face, axis, plane, inward, lo, hi, k_lo, k_hi, outer in _space_walls(s):
            key = f"{s.id}/{face}"
            wall_holes = holes.get((s.id, face), []) if outer else []
            out += _wall_rects(key, axis, plane, inward, lo, hi, s.height, wall_holes,
                               seal if k_lo == "corner" else 0.0, seal if k_hi == "corner" else 0.0, seal)
            if skirt is not None:
                cuts = [(h[0], h[1]) for h in wall_holes if h[2] < skirt[0] + 0.02]
                out += _skirting_rects(s, key, axis, plane, inward, lo, hi, (k_lo, k_hi), cuts, skirt[0], skirt[1], seal)
    for p in plan.passageways:
        c_a, c_b = p.coord - p.thickness / 2, p.coord + p.thickness / 2
        out += _tunnel(p.id, p.id, p.axis, c_a, c_b, p.lo, p.hi, p.bottom, p.top, seal, floor=True)
    for w in plan.windows:
        s = plan.space(w.spaces[0])
        axis, plane, inward = s.wall_plane(w.faces[0])
        outer = plane - inward * w.thickness
        c_a, c_b = sorted((plane, outer))
        # the reveal: jambs, head and sill through the exterior wall
        out += _tunnel(w.id, f"{w.id}/reveal", axis, c_a, c_b, w.lo, w.hi, w.bottom, w.top, seal, floor=True)
        lo = (w.lo, w.bottom)
        hi = (w.hi, w.top)
        out.append(Rect(w.id, w.id, axis, plane, lo, hi, inward, opaque=False))  # the pane
    for li in plan.lights:
        s = plan.space(li.space)
        if li.face == "ceiling":
            out.append(Rect(li.id, li.id, 2, s.height - FIXTURE_OFFSET, (s.x0 + li.u0, s.y0 + li.v0),
                            (s.x0 + li.u1, s.y0 + li.v1), -1))
        else:
            axis, plane, inward = s.wall_plane(li.face)
            lo = s.wall_origin(li.face)
            out.append(Rect(li.id, li.id, axis, plane + inward * FIXTURE_OFFSET, (lo + li.u0, li.v0),
                            (lo + li.u1, li.v1), inward))
    for f in plan.furniture:
        out.append(Rect(f.id, f.id, 2, f.height, (f.x0, f.y0), (f.x1, f.y1), 1))
        out.append(Rect(f.id, f.id, 0, f.x0, (f.y0, 0.0), (f.y1, f.height), -1))
        out.append(Rect(f.id, f.id, 0, f.x1, (f.y0, 0.0), (f.y1, f.height), 1))
        out.append(Rect(f.id, f.id, 1, f.y0, (f.x0, 0.0), (f.x1, f.height), -1))
        out.append(Rect(f.id, f.id, 1, f.y1, (f.x0, 0.0), (f.x1, f.height), 1))
    for d in plan.door_leaves:
        out.append(Quad(d.id, d.id, d.corners))
    return out


# ---------------------------------------------------------------- the ray caster
class Caster:
    """First hits of rays on a home's surfaces, vectorised over rays (numpy, float64): exact
    for what Blender draws (the same rectangles and quads).

    rects: the scene (`scene_rects`, home frame); opaque_only: skip the non-opaque panes (what
    visibility needs; the mask and depth see the panes); world_yaw: the home's turn (radians),
    so that `cast` takes world rays (`cast_home` takes home-frame rays).
    """

    def __init__(self, rects: list, *, opaque_only: bool = False, world_yaw: float = 0.0):
        rs = [r for r in rects if r.opaque or not opaque_only]
        self.rects = rs
        box = [i for i, r in enumerate(rs) if isinstance(r, Rect)]
        quad = [i for i, r in enumerate(rs) if isinstance(r, Quad)]
        self._box_index = np.array(box, dtype=np.int64)
        self.axis = np.array([rs[i].axis for i in box], dtype=np.int64)
        self.c = np.array([rs[i].c for i in box], dtype=np.float64)
        self.lo = np.array([rs[i].lo for i in box], dtype=np.float64).reshape(-1, 2)
        self.hi = np.array([rs[i].hi for i in box], dtype=np.float64).reshape(-1, 2)
        self._quad_index = np.array(quad, dtype=np.int64)
        q = np.array([rs[i].corners() for i in quad], dtype=np.float64).reshape(-1, 4, 3)
        self._q0, self._e1, self._e2 = q[:, 0], q[:, 1] - q[:, 0], q[:, 3] - q[:, 0]
        self._qn = np.cross(self._e1, self._e2)
        self._world_to_home = home_to_world(world_yaw)[:3, :3].T

    def cast(self, origins, dirs, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
        """World rays: origins (N, 3) or (3,), dirs (N, 3) (any length, non-zero). Returns (t (N,)
        float64 distance in units of |dir|, +inf for no hit; index (N,) int64 into self.rects, -1)."""
        r = self._world_to_home
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3) @ r.T
        o = np.asarray(origins, dtype=np.float64) @ r.T
        return self.cast_home(o, d, chunk)

    def cast_home(self, origins, dirs, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
        """As `cast`, for rays in the home's own frame."""
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        o = np.broadcast_to(np.asarray(origins, dtype=np.float64), d.shape)
        t_best = np.full(len(d), np.inf)
        i_best = np.full(len(d), -1, dtype=np.int64)
        for s in range(0, len(d), chunk):
            dd, oo = d[s:s + chunk], o[s:s + chunk]
            tb, ib = t_best[s:s + chunk], i_best[s:s + chunk]
            for ax in range(3):
                sel = np.nonzero(self.axis == ax)[0]
                if not len(sel):
                    continue
                a, b = [k for k in range(3) if k != ax]
                with np.errstate(divide="ignore", invalid="ignore"):  # rays parallel to a plane: NaN, no hit
                    t = (self.c[sel][None, :] - oo[:, ax, None]) / dd[:, ax, None]  # (n, K)
                    pa = oo[:, a, None] + t * dd[:, a, None]
                    pb = oo[:, b, None] + t * dd[:, b, None]
                    ok = ((t > 1e-9) & (pa >= self.lo[sel, 0]) & (pa <= self.hi[sel, 0])
                          & (pb >= self.lo[sel, 1]) & (pb <= self.hi[sel, 1]))
                self._keep(t, ok, self._box_index[sel], tb, ib)
            if len(self._quad_index):
                with np.errstate(divide="ignore", invalid="ignore"):
                    den = dd @ self._qn.T  # (n, Q)
                    w0 = self._q0[None, :, :] - oo[:, None, :]  # (n, Q, 3)
                    t = np.einsum("nqk,qk->nq", w0, self._qn) / den
                    hit = oo[:, None, :] + t[..., None] * dd[:, None, :] - self._q0[None]
                    ua = np.einsum("nqk,qk->nq", hit, self._e1) / np.einsum("qk,qk->q", self._e1, self._e1)
                    ub = np.einsum("nqk,qk->nq", hit, self._e2) / np.einsum("qk,qk->q", self._e2, self._e2)
                    ok = (t > 1e-9) & (ua >= 0) & (ua <= 1) & (ub >= 0) & (ub <= 1)
                self._keep(t, ok, self._quad_index, tb, ib)
        return t_best, i_best

    @staticmethod
    def _keep(t, ok, index, tb, ib) -> None:
        """Fold one group's candidate hits (n, K) into the best so far (in place)."""
        t = np.where(ok, t, np.inf)
        k = np.argmin(t, axis=1)
        tk = t[np.arange(len(t)), k]
        better = tk < tb
        tb[better] = tk[better]
        ib[better] = index[k[better]]


def truth_mask(plan: HomePlan, camera: Camera, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The mask and depth a perfect pinhole-sampled render would give at pixel centres:
    ((H, W) int32 legend ids, 0 = no surface; (H, W) float32 metres along the ray, inf = none).
    The renderer's passes come from a jittered sample inside each pixel, so the two agree except
    at edges; tests compare them."""
    ids = {e["key"]: e["id"] for e in legend(plan)}
    caster = Caster(scene_rects(plan), world_yaw=plan.world_yaw)
    m = camera.camera_to_world
    d = cv.equirect_directions(height, width, dtype=np.float64).reshape(-1, 3) @ m[:3, :3].T
    t, k = caster.cast(m[:3, 3], d)
    keys = np.array([ids[r.key] for r in caster.rects] + [0], dtype=np.int32)
    mask = keys[np.where(k >= 0, k, len(caster.rects))].reshape(height, width)
    return mask, t.reshape(height, width).astype(np.float32)


# ---------------------------------------------------------------- the rooms' cuboid frames
def _world_xy(plan: HomePlan, pts) -> np.ndarray:
    """Home-frame points (..., 2) -> world (..., 2)."""
    r = home_to_world(plan.world_yaw)[:2, :2]
    return np.asarray(pts, dtype=np.float64) @ r.T


def _world_points(plan: HomePlan, pts) -> np.ndarray:
    """Home-frame points (..., 3) -> world (..., 3)."""
    return np.asarray(pts, dtype=np.float64) @ home_to_world(plan.world_yaw)[:3, :3].T


def room_polygon(plan: HomePlan, s: Space) -> list[tuple[float, float]]:
    """The space's floor outline in the world as home.json writes it: counter-clockwise,
    rounded to 0.1 mm, closed (the first vertex repeated)."""
    ring = [(_r(x), _r(y)) for x, y in _world_xy(plan, s.polygon())]
    return ring + [ring[0]]


def cuboid_frames(plan: HomePlan) -> dict[str, tuple[tuple[float, float], float, float, float]]:
    """{space id: (centre, yaw, width, depth)} of each room's cuboid, from home.json's polygon by
    the kernel's `geometry.plan_box` (the frame labelling builds the cuboid in)."""
    return {s.id: geometry.plan_box(room_polygon(plan, s)[:-1]) for s in plan.spaces}


def cuboid_face(plan: HomePlan, frames: dict, space: str, face: str) -> str:
    """The room cuboid's name (FACE_NAMES, in its frame) of the generator's face `face` (home
    frame) of `space`: the cuboid wall whose outward normal is nearest the wall's own."""
    if face in ("floor", "ceiling"):
        return face
    axis, _, inward = plan.space(space).wall_plane(face)
    outward = np.zeros(2)
    outward[axis] = -inward
    return geometry.face_of_normal(frames[space][1], _world_xy(plan, outward))


# ---------------------------------------------------------------- visibility truth
def _opening_points(o: Opening, plane: float, n: int = 9) -> np.ndarray:
    """(n*n, 3) points on an opening's rectangle in the plane coord[o.axis] = plane."""
    us = o.lo + (np.arange(n) + 0.5) / n * (o.hi - o.lo)
    zs = o.bottom + (np.arange(n) + 0.5) / n * (o.top - o.bottom)
    uu, zz = np.meshgrid(us, zs, indexing="ij")
    pts = np.zeros((n * n, 3))
    pts[:, o.axis] = plane
    pts[:, 1 - o.axis] = uu.ravel()
    pts[:, 2] = zz.ravel()
    return pts


def viewer_faces(plan: HomePlan, frames: dict, space: Space, face: str) -> dict[str, str]:
    """Thesis §3.1.1 / §4.2.1 names of a space's walls for a viewer who looks into it through
    an opening in its wall `face` (home frame): front = that wall, back = the far wall opposite,
    left and right as seen looking in. Returns {"front", "back", "left", "right"} -> the room
    cuboid's face names (`cuboid_face`), by the kernel's `cuboidmap.viewer_face_map` of the
    look direction (the wall's inward normal, in the world)."""
    axis, _, inward = space.wall_plane(face)
    look = np.zeros(2)
    look[axis] = inward
    m = viewer_face_map(frames[space.id][1], _world_xy(plan, look))
    return {k: m[k] for k in ("front", "back", "left", "right")}


def visibility(plan: HomePlan, n: int = 9) -> dict:
    """Which panoramas see into which neighbouring space through which passageway, by casting
    rays on the true geometry (opaque surfaces, door leaves included: panes do not block).

    Returns {"sees": [...], "pairs": [...]}. A "sees" entry: {"panorama", "passageway", "space"
    (the neighbour), "visible_fraction" (of n x n rays aimed at points spread over the opening,
    the share that pass the whole tunnel into the neighbour), "centre_direction" (unit vector
    to the opening's centre in the panorama frame), "centre_uv" ([u, v] normalised equirect
    coordinates of that direction), "viewer_faces" (front/back/left/right of the neighbour, the
    neighbour cuboid's face names)}. A "pairs" entry: {"source", "destination", "passageway",
    "distance"}: the destination panorama's centre is in the neighbour space and the straight
    segment between the two centres crosses no opaque surface (so it passes through the
    passageway)."""
    caster = Caster(scene_rects(plan), opaque_only=True)  # all in the home frame
    frames = cuboid_frames(plan)
    spaces = {s.id: s for s in plan.spaces}
    sees, pairs = [], []
    for cam in plan.cameras:
        m = cam.home_pose
        p = np.asarray(cam.position, dtype=np.float64)
        for o in plan.passageways:
            if cam.space not in o.spaces:
                continue
            k = o.spaces.index(cam.space)
            here, there = spaces[cam.space], spaces[o.spaces[1 - k]]
            axis, plane_here, _ = here.wall_plane(o.faces[k])
            _, plane_there, _ = there.wall_plane(o.faces[1 - k])
            pts = _opening_points(o, plane_here, n)
            dirs = pts - p
            t, _ = caster.cast_home(p, dirs)
            t_there = (plane_there - p[axis]) / dirs[:, axis]
            frac = float(np.mean(t > t_there + 1e-9))
            if frac > 0:
                centre = np.zeros(3)
                centre[axis] = plane_here
                centre[1 - axis] = (o.lo + o.hi) / 2
                centre[2] = (o.bottom + o.top) / 2
                dv = m[:3, :3].T @ (centre - p)
                dv /= np.linalg.norm(dv)
                x, y = cv.direction_to_pixel(dv, 1, 2)
                sees.append({"panorama": cam.id, "passageway": o.id, "space": there.id,
                             "visible_fraction": _r(frac, 4), "centre_direction": [_r(v, 6) for v in dv],
                             "centre_uv": [_r(float(x) / 2, 6), _r(float(y), 6)],
                             "viewer_faces": viewer_faces(plan, frames, there, o.faces[1 - k])})
                for other in plan.cameras:
                    if other.space != there.id:
                        continue
                    q = np.asarray(other.position, dtype=np.float64)
                    tq, _ = caster.cast_home(p, (q - p)[None])
                    if tq[0] > 1.0:
                        pairs.append({"source": cam.id, "destination": other.id, "passageway": o.id,
                                      "distance": _r(float(np.linalg.norm(q - p)), 4)})
    return {"sees": sees, "pairs": pairs}


# ---------------------------------------------------------------- the raw format and truth.json
def to_home(plan: HomePlan) -> schema.Home:
    """The floor plan in the raw format (home.json), in world coordinates: one floor "f0",
    spaces as closed counter-clockwise polygons (L-shaped rooms have six vertices),
    passageways and windows on their walls' centre lines. The heights are the plan's
    (`HomePlan.plan_heights`, off by up to PlanConfig.plan_height_error) where it has them, the
    true ones otherwise; openings' heights are clamped into their rooms' (as a drawn plan's
    would be)."""
    zs = {s.id: plan.plan_heights.get(s.id, (0.0, s.height)) for s in plan.spaces}
    rooms = tuple(schema.Room(id=s.id, kind=s.kind, polygon=tuple(room_polygon(plan, s)), floor_z=zs[s.id][0],
                              ceiling_z=zs[s.id][1]) for s in plan.spaces)

    def seg(o: Opening):
        ends = ((o.coord, o.lo), (o.coord, o.hi)) if o.axis == 0 else ((o.lo, o.coord), (o.hi, o.coord))
        return tuple((_r(x), _r(y)) for x, y in _world_xy(plan, ends))

    def clamp(lo, hi, sids):
        f, c = max(zs[k][0] for k in sids), min(zs[k][1] for k in sids)
        return _r(min(max(lo, f), c)), _r(max(min(hi, c), f))

    passes = tuple(schema.Passageway(id=o.id, kind=o.kind, rooms=(o.spaces[0], o.spaces[1]), segment=seg(o),
                                     bottom_z=clamp(o.bottom, o.top, o.spaces)[0],
                                     top_z=clamp(o.bottom, o.top, o.spaces)[1], thickness=o.thickness)
                   for o in plan.passageways)
    wins = tuple(schema.Window(id=o.id, room=o.spaces[0], segment=seg(o), sill_z=clamp(o.bottom, o.top, o.spaces)[0],
                               head_z=clamp(o.bottom, o.top, o.spaces)[1], thickness=o.thickness) for o in plan.windows)
    floor = schema.Floor(id="f0", rooms=rooms, passageways=passes, windows=wins)
    panos = tuple(schema.PanoramaRef(id=c.id, floor="f0", room=c.space) for c in plan.cameras)
    return schema.Home(id=plan.id, floors=(floor,), panoramas=panos)


def _rect_world(plan: HomePlan, space: Space, face: str, u0, u1, v0, v1, offset: float = 0.0) -> list[list[float]]:
    origin, ua, va, _ = face_frame(space, face)
    nrm = np.zeros(3)
    if face == "floor":
        nrm[2] = 1
    elif face == "ceiling":
        nrm[2] = -1
    else:
        axis, _, inward = space.wall_plane(face)
        nrm[axis] = inward
    pts = [origin + u * ua + v * va + offset * nrm for u, v in ((u0, v0), (u1, v0), (u1, v1), (u0, v1))]
    return [[_r(c) for c in p] for p in _world_points(plan, pts)]


def _pose_list(m: np.ndarray) -> list[list[float]]:
    return [[_r(v, 9) for v in row] for row in np.asarray(m)]


def truth_json(plan: HomePlan, panorama_stats: dict | None = None) -> dict:
    """truth.json (docs/format.md, "Synthetic ground truth"; docs/synthetic.md): the
    generator's lights, windows, sky, materials, spaces (true polygon and heights, and the
    cuboid labelling builds from home.json), furniture, door leaves, skirting, visibility, the
    mask legend and, when given, each panorama's per-mask-id statistics measured on its render.
    World coordinates throughout; faces are named in each room cuboid's frame ("face") with the
    generator's home-frame name beside it ("home_face", the frame of "rect" and "box_home")."""
    spaces = {s.id: s for s in plan.spaces}
    frames = cuboid_frames(plan)

    def cface(sid, face):
        return cuboid_face(plan, frames, sid, face)

    lights = []
    for li in plan.lights:
        s = spaces[li.space]
        _, _, _, (U, V) = face_frame(s, li.face)
        lights.append({
            "id": li.id, "kind": li.kind, "space": li.space, "face": cface(li.space, li.face), "home_face": li.face,
            "rect": {"u": [li.u0, li.u1], "v": [li.v0, li.v1]},
            "rect_fraction": {"u": [_r(li.u0 / U), _r(li.u1 / U)], "v": [_r(li.v0 / V), _r(li.v1 / V)]},
            "area_fraction": _r((li.u1 - li.u0) * (li.v1 - li.v0) / (U * V), 5),
            "corners": _rect_world(plan, s, li.face, li.u0, li.u1, li.v0, li.v1, offset=FIXTURE_OFFSET),
            "strength": li.strength, "colour": list(li.colour), "rgb": [_r(li.strength * c, 1) for c in li.colour],
            "temperature_k": li.temperature_k,
        })
    windows = []
    sky_rgb = [_r(plan.sky.radiance * c, 1) for c in plan.sky.colour]
    for w in plan.windows:
        s = spaces[w.spaces[0]]
        face = w.faces[0]
        lo = s.wall_origin(face)
        _, _, _, (U, V) = face_frame(s, face)
        u0, u1 = _r(w.lo - lo), _r(w.hi - lo)
        windows.append({
            "id": w.id, "space": s.id, "face": cface(s.id, face), "home_face": face, "glazed": w.glazed,
            "rect": {"u": [u0, u1], "v": [w.bottom, w.top]},
            "rect_fraction": {"u": [_r(u0 / U), _r(u1 / U)], "v": [_r(w.bottom / V), _r(w.top / V)]},
            "area_fraction": _r((u1 - u0) * (w.top - w.bottom) / (U * V), 5),
            "corners": _rect_world(plan, s, face, u0, u1, w.bottom, w.top),
            # what the opening shows: the sky (through a pane, 92 % of it plus reflections)
            "sky_strength": plan.sky.radiance, "sky_rgb": sky_rgb,
        })
    sp = []
    for s in plan.spaces:
        centre, yaw, width, depth = frames[s.id]
        sp.append({"id": s.id, "kind": s.kind, "polygon": [list(v) for v in room_polygon(plan, s)],
                   "floor_z": 0.0, "ceiling_z": s.height, "area": _r(s.area),
                   "convex": not s.notches, "notches_home": [list(n) for n in s.notches],
                   "cuboid": {"centre": [_r(c, 6) for c in centre], "yaw": _r(yaw, 6), "width": _r(width),
                              "depth": _r(depth), "floor_z": 0.0, "height": s.height},
                   "size": [_r(width), _r(depth), _r(s.height)],
                   "box_home": {"min": [s.x0, s.y0, 0.0], "max": [s.x1, s.y1, s.height]},
                   "plan_heights": list(plan.plan_heights.get(s.id, (0.0, s.height))),
                   "skirting": (None if s.id not in plan.skirting else
                                {"height": plan.skirting[s.id][0], "depth": plan.skirting[s.id][1]})})
    leg = legend(plan)
    for e in leg:
        mat = plan.materials.get(e["key"])
        if mat is not None:
            e["material"] = mat.to_json()
        if "face" in e:
            e["home_face"] = e["face"]
            e["face"] = cface(e["space"], e["face"])
    vis = visibility(plan)
    out = {
        "format_version": cv.FORMAT_VERSION,
        "generator": {"name": "cuboidmaps synth", "version": GENERATOR_VERSION, "seed": plan.seed,
                      "index": plan.index, "variant": plan.variant},
        "hdr_scale": HDR_SCALE,
        "world_yaw": plan.world_yaw, "home_to_world": _pose_list(plan.to_world),
        "wall_thickness": plan.wall_thickness, "wall_thicknesses": list(plan.wall_thicknesses),
        "exterior_thickness": plan.exterior_thickness,
        "footprint_home": {"min": [0.0, 0.0], "max": list(plan.footprint)},
        "spaces": sp,
        "lights": lights,
        "windows": windows,
        "sky": {"strength": plan.sky.radiance, "colour": list(plan.sky.colour), "rgb": sky_rgb,
                "temperature_k": plan.sky.temperature_k,
                "sun": None if plan.sky.sun_irradiance == 0 else {
                    "irradiance": plan.sky.sun_irradiance, "direction": list(plan.sky.sun_direction),
                    "colour": list(plan.sky.sun_colour), "angle_deg": plan.sky.sun_angle_deg}},
        "furniture": [{"id": f.id, "space": f.space,
                       "box_home": {"min": [f.x0, f.y0, 0.0], "max": [f.x1, f.y1, f.height]},
                       "corners": [[_r(c) for c in q] for q in _world_points(
                           plan, [(f.x0, f.y0, 0.0), (f.x1, f.y0, 0.0), (f.x1, f.y1, 0.0), (f.x0, f.y1, 0.0)])]}
                      for f in plan.furniture],
        "door_leaves": [{"id": d.id, "passageway": d.passageway, "space": d.space, "state": d.state,
                         "angle_deg": d.angle_deg, "corners": [[_r(c) for c in q] for q in _world_points(plan, d.corners)]}
                        for d in plan.door_leaves],
        "legend": leg,
        "panoramas": [{"id": c.id, "space": c.space, "position": [_r(v) for v in c.camera_to_world[:3, 3]],
                       "yaw": _r(math.atan2(c.camera_to_world[1, 0], c.camera_to_world[0, 0]), 6),
                       "pitch": c.pitch, "roll": c.roll, "pose": _pose_list(c.camera_to_world), "facing": c.facing,
                       **({"mask_stats": panorama_stats[c.id]} if panorama_stats and c.id in panorama_stats else {})}
                      for c in plan.cameras],
        "sees": vis["sees"],
        "pairs": vis["pairs"],
    }
    return out
