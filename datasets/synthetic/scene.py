"""A generated home's surfaces, the ray caster over them, and the truth they imply.

Everything the renderer draws is an axis-aligned rectangle (`Rect`), produced once by
`scene_rects`; the Blender job meshes them and `Caster` intersects them in numpy, so the truth
(`visibility`, `truth_mask`) and the render come from the same geometry. `to_home` and
`truth_json` write the raw format's home.json and the synthetic truth.json.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import schema

from .plan import (FIXTURE_OFFSET, GENERATOR_VERSION, HDR_SCALE, SEAL, WALL_FACES, Camera, HomePlan, Opening,
                   Space, _r, face_frame)


# ---------------------------------------------------------------- surfaces as rectangles
@dataclass(frozen=True)
class Rect:
    """An axis-aligned rectangle: the plane coord[axis] = c, bounds lo..hi (2,) on the other two
    axes in increasing axis order ((y, z) for axis 0, (x, z) for 1, (x, y) for 2), facing
    `normal` (+1 / -1 along axis). `key` is the legend entry it belongs to (the mask value's
    meaning), `material` its material key; `opaque` False for window panes (the mask and depth
    see them, visibility looks through them)."""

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


def legend(plan: HomePlan) -> list[dict]:
    """Mask ids in order: entry k (k >= 1) is what mask value k shows; 0 means no surface.
    Each entry: {"id", "key", "kind": "space_face" | "passageway" | "window" | "light" |
    "furniture", and "space", "face", "passageway", "window", "light", "furniture" as apply}."""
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
    for k, e in enumerate(out):
        e["id"] = k + 1
    return out


def _wall_rects(s: Space, face: str, holes: list[tuple[float, float, float, float]], seal: float) -> list[Rect]:
    """A wall with rectangular holes (u0, u1, z0, z1) as grid cells; the outer boundary is
    extended by `seal` (hidden behind the neighbouring faces) so corners are crack-free."""
    axis, plane, inward = s.wall_plane(face)
    lo, hi = s.wall_extent(face)
    us = sorted({lo, hi, *[min(max(h[k], lo), hi) for h in holes for k in (0, 1)]})
    zs = sorted({0.0, s.height, *[min(max(h[k], 0.0), s.height) for h in holes for k in (2, 3)]})
    out = []
    for i in range(len(us) - 1):
        for j in range(len(zs) - 1):
            uc, zc = (us[i] + us[i + 1]) / 2, (zs[j] + zs[j + 1]) / 2
            if any(h[0] < uc < h[1] and h[2] < zc < h[3] for h in holes):
                continue
            u0 = us[i] - (seal if i == 0 else 0.0)
            u1 = us[i + 1] + (seal if i == len(us) - 2 else 0.0)
            z0 = zs[j] - (seal if j == 0 else 0.0)
            z1 = zs[j + 1] + (seal if j == len(zs) - 2 else 0.0)
            out.append(Rect(f"{s.id}/{face}", f"{s.id}/{face}", axis, plane, (u0, z0), (u1, z1), inward))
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


def scene_rects(plan: HomePlan, seal: float = SEAL) -> list[Rect]:
    """Every surface of the home as rectangles (see the module docstring)."""
    out: list[Rect] = []
    holes: dict[tuple[str, str], list] = {}
    for o in plan.passageways + plan.windows:
        for sid, face in zip(o.spaces, o.faces):
            holes.setdefault((sid, face), []).append((o.lo, o.hi, o.bottom, o.top))
    for s in plan.spaces:
        out.append(Rect(f"{s.id}/floor", f"{s.id}/floor", 2, 0.0, (s.x0, s.y0), (s.x1, s.y1), 1))
        out.append(Rect(f"{s.id}/ceiling", f"{s.id}/ceiling", 2, s.height, (s.x0, s.y0), (s.x1, s.y1), -1))
        for face in WALL_FACES:
            out += _wall_rects(s, face, holes.get((s.id, face), []), seal)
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
            lo = s.wall_extent(li.face)[0]
            out.append(Rect(li.id, li.id, axis, plane + inward * FIXTURE_OFFSET, (lo + li.u0, li.v0),
                            (lo + li.u1, li.v1), inward))
    for f in plan.furniture:
        out.append(Rect(f.id, f.id, 2, f.height, (f.x0, f.y0), (f.x1, f.y1), 1))
        out.append(Rect(f.id, f.id, 0, f.x0, (f.y0, 0.0), (f.y1, f.height), -1))
        out.append(Rect(f.id, f.id, 0, f.x1, (f.y0, 0.0), (f.y1, f.height), 1))
        out.append(Rect(f.id, f.id, 1, f.y0, (f.x0, 0.0), (f.x1, f.height), -1))
        out.append(Rect(f.id, f.id, 1, f.y1, (f.x0, 0.0), (f.x1, f.height), 1))
    return out


# ---------------------------------------------------------------- the ray caster
class Caster:
    """First hits of rays on a set of rectangles, vectorised over rays (numpy, float64).

    rects: the scene (`scene_rects`); opaque_only: skip the non-opaque panes (what visibility
    needs; the mask and depth see the panes).
    """

    def __init__(self, rects: list[Rect], *, opaque_only: bool = False):
        rs = [r for r in rects if r.opaque or not opaque_only]
        self.rects = rs
        self.axis = np.array([r.axis for r in rs], dtype=np.int64)
        self.c = np.array([r.c for r in rs], dtype=np.float64)
        self.lo = np.array([r.lo for r in rs], dtype=np.float64).reshape(-1, 2)
        self.hi = np.array([r.hi for r in rs], dtype=np.float64).reshape(-1, 2)

    def cast(self, origins, dirs, chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
        """origins (N, 3) or (3,), dirs (N, 3) (any length, non-zero). Returns (t (N,) float64
        distance in units of |dir|, +inf for no hit; index (N,) int64 into self.rects, -1)."""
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
                t = np.where(ok, t, np.inf)
                k = np.argmin(t, axis=1)
                tk = t[np.arange(len(t)), k]
                better = tk < tb
                tb[better] = tk[better]
                ib[better] = sel[k[better]]
        return t_best, i_best


def truth_mask(plan: HomePlan, camera: Camera, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The mask and depth a perfect pinhole-sampled render would give at pixel centres:
    ((H, W) int32 legend ids, 0 = no surface; (H, W) float32 metres along the ray, inf = none).
    The renderer's passes come from a jittered sample inside each pixel, so the two agree except
    at edges; tests compare them."""
    ids = {e["key"]: e["id"] for e in legend(plan)}
    caster = Caster(scene_rects(plan))
    m = camera.camera_to_world
    d = cv.equirect_directions(height, width, dtype=np.float64).reshape(-1, 3) @ m[:3, :3].T
    t, k = caster.cast(m[:3, 3], d)
    keys = np.array([ids[r.key] for r in caster.rects] + [0], dtype=np.int32)
    mask = keys[np.where(k >= 0, k, len(caster.rects))].reshape(height, width)
    return mask, t.reshape(height, width).astype(np.float32)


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


def viewer_faces(space: Space, face: str) -> dict[str, str]:
    """Thesis §3.1.1 / §4.2.1 names of a space's walls for a viewer who looks into it through
    an opening in its wall `face`: front = that wall, back = the far wall opposite, left and
    right as seen looking in. Returns {"front", "back", "left", "right"} -> world face names."""
    axis, _, inward = space.wall_plane(face)
    look = np.zeros(2)
    look[axis] = inward
    left = np.array([-look[1], look[0]])
    names = {(0, -1): "wall_xmin", (0, 1): "wall_xmax", (1, -1): "wall_ymin", (1, 1): "wall_ymax"}
    la = int(np.argmax(np.abs(left)))
    return {"front": face, "back": names[(axis, inward)], "left": names[(la, int(np.sign(left[la])))],
            "right": names[(la, -int(np.sign(left[la])))]}


def visibility(plan: HomePlan, n: int = 9) -> dict:
    """Which panoramas see into which neighbouring space through which passageway, by casting
    rays on the true geometry (opaque surfaces: panes do not block).

    Returns {"sees": [...], "pairs": [...]}. A "sees" entry: {"panorama", "passageway", "space"
    (the neighbour), "visible_fraction" (of n x n rays aimed at points spread over the opening,
    the share that pass the whole tunnel into the neighbour), "centre_direction" (unit vector
    to the opening's centre in the panorama frame), "centre_uv" ([u, v] normalised equirect
    coordinates of that direction), "viewer_faces" (front/back/left/right of the neighbour)}.
    A "pairs" entry: {"source", "destination", "passageway", "distance"}: the destination
    panorama's centre is in the neighbour space and the straight segment between the two centres
    crosses no opaque surface (so it passes through the passageway)."""
    caster = Caster(scene_rects(plan), opaque_only=True)
    spaces = {s.id: s for s in plan.spaces}
    sees, pairs = [], []
    for cam in plan.cameras:
        m = cam.camera_to_world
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
            t, _ = caster.cast(p, dirs)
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
                             "viewer_faces": viewer_faces(there, o.faces[1 - k])})
                for other in plan.cameras:
                    if other.space != there.id:
                        continue
                    q = np.asarray(other.position, dtype=np.float64)
                    tq, _ = caster.cast(p, (q - p)[None])
                    if tq[0] > 1.0:
                        pairs.append({"source": cam.id, "destination": other.id, "passageway": o.id,
                                      "distance": _r(float(np.linalg.norm(q - p)), 4)})
    return {"sees": sees, "pairs": pairs}


# ---------------------------------------------------------------- the raw format and truth.json
def to_home(plan: HomePlan) -> schema.Home:
    """The floor plan in the raw format (home.json): one floor "f0", spaces as closed
    counter-clockwise polygons, passageways and windows on their walls' centre lines."""
    rooms = tuple(schema.Room(id=s.id, kind=s.kind, polygon=((s.x0, s.y0), (s.x1, s.y0), (s.x1, s.y1), (s.x0, s.y1),
                                                             (s.x0, s.y0)), floor_z=0.0, ceiling_z=s.height)
                  for s in plan.spaces)

    def seg(o: Opening):
        return ((o.coord, o.lo), (o.coord, o.hi)) if o.axis == 0 else ((o.lo, o.coord), (o.hi, o.coord))

    passes = tuple(schema.Passageway(id=o.id, kind=o.kind, rooms=(o.spaces[0], o.spaces[1]), segment=seg(o),
                                     bottom_z=o.bottom, top_z=o.top, thickness=o.thickness) for o in plan.passageways)
    wins = tuple(schema.Window(id=o.id, room=o.spaces[0], segment=seg(o), sill_z=o.bottom, head_z=o.top,
                               thickness=o.thickness) for o in plan.windows)
    floor = schema.Floor(id="f0", rooms=rooms, passageways=passes, windows=wins)
    panos = tuple(schema.PanoramaRef(id=c.id, floor="f0", room=c.space) for c in plan.cameras)
    return schema.Home(id=plan.id, floors=(floor,), panoramas=panos)


def _rect_world(space: Space, face: str, u0, u1, v0, v1, offset: float = 0.0) -> list[list[float]]:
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
    return [[_r(c) for c in p] for p in pts]


def truth_json(plan: HomePlan, panorama_stats: dict | None = None) -> dict:
    """truth.json (docs/format.md, "Synthetic ground truth"): the generator's lights, windows,
    sky, materials, space boxes, furniture, visibility, the mask legend and, when given, each
    panorama's per-mask-id statistics measured on its render."""
    spaces = {s.id: s for s in plan.spaces}
    lights = []
    for li in plan.lights:
        s = spaces[li.space]
        _, _, _, (U, V) = face_frame(s, li.face)
        lights.append({
            "id": li.id, "kind": li.kind, "space": li.space, "face": li.face,
            "rect": {"u": [li.u0, li.u1], "v": [li.v0, li.v1]},
            "rect_fraction": {"u": [_r(li.u0 / U), _r(li.u1 / U)], "v": [_r(li.v0 / V), _r(li.v1 / V)]},
            "area_fraction": _r((li.u1 - li.u0) * (li.v1 - li.v0) / (U * V), 5),
            "corners": _rect_world(s, li.face, li.u0, li.u1, li.v0, li.v1, offset=FIXTURE_OFFSET),
            "strength": li.strength, "colour": list(li.colour), "rgb": [_r(li.strength * c, 1) for c in li.colour],
            "temperature_k": li.temperature_k,
        })
    windows = []
    sky_rgb = [_r(plan.sky.radiance * c, 1) for c in plan.sky.colour]
    for w in plan.windows:
        s = spaces[w.spaces[0]]
        face = w.faces[0]
        lo = s.wall_extent(face)[0]
        _, _, _, (U, V) = face_frame(s, face)
        u0, u1 = _r(w.lo - lo), _r(w.hi - lo)
        windows.append({
            "id": w.id, "space": s.id, "face": face, "glazed": w.glazed,
            "rect": {"u": [u0, u1], "v": [w.bottom, w.top]},
            "rect_fraction": {"u": [_r(u0 / U), _r(u1 / U)], "v": [_r(w.bottom / V), _r(w.top / V)]},
            "area_fraction": _r((u1 - u0) * (w.top - w.bottom) / (U * V), 5),
            "corners": _rect_world(s, face, u0, u1, w.bottom, w.top),
            # what the opening shows: the sky (through a pane, 92 % of it plus reflections)
            "sky_strength": plan.sky.radiance, "sky_rgb": sky_rgb,
        })
    sp = []
    for s in plan.spaces:
        w, d, h = s.size
        sp.append({"id": s.id, "kind": s.kind, "box": {"min": [s.x0, s.y0, 0.0], "max": [s.x1, s.y1, s.height]},
                   "size": [_r(w), _r(d), _r(h)]})
    leg = legend(plan)
    for e in leg:
        mat = plan.materials.get(e["key"])
        if mat is not None:
            e["material"] = mat.to_json()
    vis = visibility(plan)
    out = {
        "format_version": cv.FORMAT_VERSION,
        "generator": {"name": "cuboidmaps synth", "version": GENERATOR_VERSION, "seed": plan.seed,
                      "index": plan.index, "variant": plan.variant},
        "hdr_scale": HDR_SCALE,
        "wall_thickness": plan.wall_thickness, "exterior_thickness": plan.exterior_thickness,
        "footprint": {"min": [0.0, 0.0], "max": list(plan.footprint)},
        "spaces": sp,
        "lights": lights,
        "windows": windows,
        "sky": {"strength": plan.sky.radiance, "colour": list(plan.sky.colour), "rgb": sky_rgb,
                "temperature_k": plan.sky.temperature_k,
                "sun": None if plan.sky.sun_irradiance == 0 else {
                    "irradiance": plan.sky.sun_irradiance, "direction": list(plan.sky.sun_direction),
                    "colour": list(plan.sky.sun_colour), "angle_deg": plan.sky.sun_angle_deg}},
        "furniture": [{"id": f.id, "space": f.space, "box": {"min": [f.x0, f.y0, 0.0], "max": [f.x1, f.y1, f.height]}}
                      for f in plan.furniture],
        "legend": leg,
        "panoramas": [{"id": c.id, "space": c.space, "position": list(c.position), "yaw": c.yaw, "facing": c.facing,
                       **({"mask_stats": panorama_stats[c.id]} if panorama_stats and c.id in panorama_stats else {})}
                      for c in plan.cameras],
        "sees": vis["sees"],
        "pairs": vis["pairs"],
    }
    return out
