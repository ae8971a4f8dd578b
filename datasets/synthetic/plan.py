"""Procedural single-floor homes from a seed, in pure numpy (no bpy).

A home is a rectangular footprint cut into rectangular spaces (rooms, a corridor, closets) by
interior walls of one thickness; neighbours are joined by doors and open arches; exterior walls
carry windows with daylight (a uniform sky and, unless overcast, a sun) behind them; ceilings
carry emissive panels and spots, walls carry lamps; every face has its own material; harder
variants add furniture boxes; several panoramas per space are placed clear of walls, among them
one in front of every passageway on each side, so that pairs that see each other exist.

Geometry. World frame of `cuboidmaps.conventions` (z up, metres), floor at z = 0. Each space is
a closed box seen from inside: its six faces are the interior surfaces, and the spaces are
separated by wall gaps of the wall's thickness (interior walls `wall_thickness`, exterior walls
`exterior_thickness`). A passageway is a hole in both facing walls plus a short tunnel (two
jambs, a head, a threshold) through the gap; a window is a hole in the exterior wall with a
reveal tunnel to the outside and a pane on the interior wall plane (thin glass, or a fully
transparent opening when unglazed). `scene.scene_rects` turns a plan into the axis-aligned
rectangles that both the renderer and the truth's ray caster use.

Randomness. Each aspect (layout, passageways, windows, materials, lights, sky, cameras,
furniture) draws from its own stream seeded by (dataset seed, home index, aspect), so a home
depends only on its index and the seed, and the furniture variant of a home has the same plan,
lights and cameras as the plain one.

HDR units. Strengths are in the dataset's stored units (dataset.json `hdr_scale` times the
renderer's radiance): fixtures emit 14000..42500 as the thesis's strength bins (Table 3.1), so
their pixels read that value; the sky through a window reads 1500..12000; the sun's irradiance
is chosen so sunlit patches sit near or above the 15000 light threshold.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from cuboidmaps import conventions as cv

from .colour import blackbody_rgb

#: Bumped whenever the same (seed, config) would give different files (plan or render settings).
GENERATOR_VERSION = 4
#: Renderer radiance -> stored value: stored = HDR_SCALE * Cycles radiance. A round number that
#: keeps the renderer's values at 0.1..50 (lights 14..42.5) and the stored ones in the thesis's
#: units; the ranges the stored values fall in are measured by `cuboidmaps bench synth`.
HDR_SCALE = 1000.0
#: Fixture strengths (stored units): the thesis's strength bins span 14000..42500.
LIGHT_STRENGTH = (14000.0, 42500.0)
#: Rectangles are extended by this much (metres) where they meet another surface at a
#: corner, so that no ray slips through the crack between two faces.
SEAL = 1e-3
#: Ceiling fixtures hang this far (metres) below the ceiling, wall lamps stand this far off the wall.
FIXTURE_OFFSET = 0.01
WALL_FACES = ("wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax")
#: Streams are seeded by their index here: a new one goes at the end, so that adding it leaves every
#: earlier stream's draws (and so the homes of configurations that do not use it) unchanged.
_STREAMS = ("layout", "passageways", "windows", "materials", "lights", "sky", "cameras", "furniture",
            "fixtures")
#: The harder fixtures (PlanConfig.extra_fixtures): small downlights (side in metres: a few
#: pixels at the demo's 256-pixel width), ceiling strips (length, width in metres) and shaded
#: wall lamps (a dim, warm fabric shade: strength just above the thesis's 15000 light_min).
SMALL_DOWNLIGHT_SIDE = (0.04, 0.08)
STRIP_SIZE = ((0.8, 2.0), (0.03, 0.06))
SHADED_LAMP_STRENGTH = (15500.0, 19000.0)


# ---------------------------------------------------------------- configuration
@dataclass(frozen=True)
class PlanConfig:
    """What kind of homes to generate (lengths in metres, probabilities in [0, 1]).

    footprint_w, footprint_d: ranges of the footprint's interior size along x and y;
    max_spaces: upper bound on rooms + corridors (closets come on top);
    corridor_prob: chance of a corridor when the footprint is long enough;
    closet_prob: chance per room on an exterior wall of splitting off a closet strip;
    extra_passage_prob: chance per remaining neighbour pair of a second way round (a loop);
    glazed_prob: chance that a home's windows are glazed (thin glass; else open frames);
    glossy_home_prob: chance that a home has glossy floors (then each floor is glossy w.p. 1/2);
    furniture_prob: chance that a home is a harder variant with furniture boxes;
    overcast_prob: chance of an overcast sky (no sun);
    max_panos_per_space: most panoramas in one space;
    extra_fixtures: also place the harder fixtures (`_extra_fixtures`: small downlights, ceiling
      strips, shaded wall lamps) from their own random stream. False by default so that a
      configuration stored before the field existed still reads as the homes it made.
    """

    footprint_w: tuple[float, float] = (8.0, 15.0)
    footprint_d: tuple[float, float] = (6.0, 11.0)
    max_spaces: int = 7
    corridor_prob: float = 0.6
    closet_prob: float = 0.3
    extra_passage_prob: float = 0.25
    glazed_prob: float = 0.4
    glossy_home_prob: float = 0.4
    furniture_prob: float = 0.35
    overcast_prob: float = 0.3
    max_panos_per_space: int = 3
    extra_fixtures: bool = False

    def to_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, d: dict) -> "PlanConfig":
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


#: Small homes (2..4 spaces) for tests, and the standard homes of the demo and paper presets.
SMALL = PlanConfig(footprint_w=(6.0, 9.0), footprint_d=(4.6, 6.5), max_spaces=3, corridor_prob=0.0,
                   closet_prob=0.35, max_panos_per_space=2)
STANDARD = PlanConfig(extra_fixtures=True)


# ---------------------------------------------------------------- the plan
@dataclass(frozen=True)
class Space:
    """A room, corridor or closet: interior box [x0, x1] x [y0, y1] x [0, height] metres."""

    id: str
    kind: str
    x0: float
    y0: float
    x1: float
    y1: float
    height: float

    @property
    def size(self) -> tuple[float, float, float]:
        return self.x1 - self.x0, self.y1 - self.y0, self.height

    def wall_plane(self, face: str) -> tuple[int, float, int]:
        """(axis, coordinate, inward normal sign) of one of the four walls."""
        return {"wall_xmin": (0, self.x0, 1), "wall_xmax": (0, self.x1, -1),
                "wall_ymin": (1, self.y0, 1), "wall_ymax": (1, self.y1, -1)}[face]

    def wall_extent(self, face: str) -> tuple[float, float]:
        """(lo, hi) of a wall along its horizontal in-plane axis (y for x-walls, x for y-walls)."""
        return (self.y0, self.y1) if face in ("wall_xmin", "wall_xmax") else (self.x0, self.x1)


@dataclass(frozen=True)
class Opening:
    """A passageway (door or arch) or a window: a hole [lo, hi] x [bottom, top] in the wall
    `face` of each space in `spaces` (a passageway has two, a window one). `axis` and `coord`
    give the wall's centre line (x = coord for axis 0, y = coord for axis 1)."""

    id: str
    kind: str  # "door" | "arch" | "window"
    spaces: tuple[str, ...]
    faces: tuple[str, ...]  # the wall of each space it opens
    axis: int
    coord: float
    lo: float
    hi: float
    bottom: float
    top: float
    thickness: float
    glazed: bool = False


@dataclass(frozen=True)
class Material:
    """A surface's material. kind: "diffuse" (Lambertian, `albedo`), "glossy" (Principled BSDF,
    `albedo`, `roughness`, dielectric IOR 1.5), "emission" (`colour` (mean 1) x `strength`,
    stored units), "thin_glass" (a pane: straight transmission plus `reflectance` mirror
    reflection) or "opening" (fully transparent: an unglazed window)."""

    kind: str
    albedo: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roughness: float = 1.0
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)
    strength: float = 0.0
    reflectance: float = 0.0

    def to_json(self) -> dict:
        d: dict = {"kind": self.kind}
        if self.kind in ("diffuse", "glossy"):
            d["albedo"] = list(self.albedo)
        if self.kind == "glossy":
            d["roughness"] = self.roughness
            d["ior"] = 1.5
        if self.kind == "emission":
            d["colour"] = list(self.colour)
            d["strength"] = self.strength
        if self.kind == "thin_glass":
            d["reflectance"] = self.reflectance
        return d


@dataclass(frozen=True)
class Light:
    """An emissive fixture (kind "panel", "spot", "wall_lamp", or with PlanConfig.extra_fixtures
    "small_spot", "strip", "shaded_lamp") on `face` of `space`: the
    rectangle [u0, u1] x [v0, v1] in the face's own coordinates (see `face_frame`), strength in
    stored units (the mean of its pixels' three channels), colour with channel mean 1."""

    id: str
    kind: str
    space: str
    face: str
    u0: float
    u1: float
    v0: float
    v1: float
    strength: float
    colour: tuple[float, float, float]
    temperature_k: float


@dataclass(frozen=True)
class Furniture:
    """An occluder box [x0, x1] x [y0, y1] x [0, height] in `space`."""

    id: str
    space: str
    x0: float
    y0: float
    x1: float
    y1: float
    height: float


@dataclass(frozen=True)
class Camera:
    """A panorama: camera centre `position` (3,) metres, heading `yaw` (radians, the world
    azimuth of the panorama's centre column), in `space`; `facing` names the passageway it was
    placed in front of (None for a free position)."""

    id: str
    space: str
    position: tuple[float, float, float]
    yaw: float
    facing: str | None

    @property
    def camera_to_world(self) -> np.ndarray:
        return cv.pose_from_position_yaw(self.position, self.yaw)


@dataclass(frozen=True)
class Sky:
    """Daylight behind the windows: a uniform sky of `radiance` (stored units, channel mean)
    and `colour`, and a sun of `sun_irradiance` on a surface facing it (a white Lambertian
    surface facing it reads sun_irradiance / pi, stored units) from unit `sun_direction`
    (towards the sun), of angular diameter `sun_angle_deg`; sun_irradiance 0 when overcast."""

    radiance: float
    colour: tuple[float, float, float]
    temperature_k: float
    sun_irradiance: float
    sun_direction: tuple[float, float, float]
    sun_colour: tuple[float, float, float]
    sun_angle_deg: float


@dataclass(frozen=True)
class HomePlan:
    id: str
    seed: int
    index: int
    wall_thickness: float
    exterior_thickness: float
    footprint: tuple[float, float]
    spaces: tuple[Space, ...]
    passageways: tuple[Opening, ...]
    windows: tuple[Opening, ...]
    lights: tuple[Light, ...]
    furniture: tuple[Furniture, ...]
    cameras: tuple[Camera, ...]
    materials: dict = field(hash=False)  # material key -> Material
    sky: Sky = None
    variant: str = "plain"  # "plain" | "furnished"

    def space(self, sid: str) -> Space:
        for s in self.spaces:
            if s.id == sid:
                return s
        raise KeyError(sid)

    @property
    def has_glossy(self) -> bool:
        return any(m.kind in ("glossy", "thin_glass") for m in self.materials.values())

    @property
    def has_glass(self) -> bool:
        return any(m.kind == "thin_glass" for m in self.materials.values())

    @property
    def has_refractive(self) -> bool:
        """No material of the generator refracts (panes are thin glass); kept for the settings."""
        return False


# ---------------------------------------------------------------- small helpers
def _r(x: float, nd: int = 4) -> float:
    """Round for the JSON files: the same value always prints the same digits."""
    v = round(float(x), nd)
    return 0.0 if v == 0 else v


def _uni(rng: np.random.Generator, lo: float, hi: float) -> float:
    """A uniform draw in [lo, hi]; a range that rounding made empty gives lo."""
    return float(rng.uniform(lo, max(lo, hi)))


def _snap(x: float, q: float = 0.05) -> float:
    return _r(round(float(x) / q) * q)


def _rngs(seed: int, index: int) -> dict[str, np.random.Generator]:
    return {name: np.random.default_rng(np.random.SeedSequence([int(seed), int(index), k]))
            for k, name in enumerate(_STREAMS)}


def home_id(index: int) -> str:
    """Folder name of the index-th home: home0000, home0001, ..."""
    return f"home{index:04d}"


def face_frame(space: Space, face: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[float, float]]:
    """The coordinates a rectangle on a face is given in: (origin (3,), u axis (3,), v axis (3,),
    (U, V) the face's size). Floor and ceiling: u = +x, v = +y from the (x0, y0) corner; walls
    wall_xmin / wall_xmax: u = +y, v = +z from (x, y0, 0); wall_ymin / wall_ymax: u = +x,
    v = +z from (x0, y, 0). All metres; a point is origin + u * u_axis + v * v_axis."""
    ex, ey, ez = np.eye(3)
    w, d, h = space.size
    if face == "floor":
        return np.array([space.x0, space.y0, 0.0]), ex, ey, (w, d)
    if face == "ceiling":
        return np.array([space.x0, space.y0, space.height]), ex, ey, (w, d)
    if face in ("wall_xmin", "wall_xmax"):
        x = space.x0 if face == "wall_xmin" else space.x1
        return np.array([x, space.y0, 0.0]), ey, ez, (d, h)
    if face in ("wall_ymin", "wall_ymax"):
        y = space.y0 if face == "wall_ymin" else space.y1
        return np.array([space.x0, y, 0.0]), ex, ez, (w, h)
    raise ValueError(f"unknown face {face!r}; expected one of {cv.FACE_NAMES}")


# ---------------------------------------------------------------- layout
def _cut(piece: list, axis: int, at: float, t: float) -> tuple[list, list]:
    """Split [x0, y0, x1, y1] by a wall of thickness t centred on x = at (axis 0) or y = at."""
    x0, y0, x1, y1 = piece
    if axis == 0:
        return [x0, y0, _r(at - t / 2), y1], [_r(at + t / 2), y0, x1, y1]
    return [x0, y0, x1, _r(at - t / 2)], [x0, _r(at + t / 2), x1, y1]


def _split_row(rng, piece: list, axis: int, t: float, lo: float = 2.6, hi: float = 5.2) -> list[list]:
    """Cut a band into rooms along `axis` (widths drawn in lo..hi, the last one takes the rest)."""
    a0, a1 = (piece[0], piece[2]) if axis == 0 else (piece[1], piece[3])
    out, cur = [], piece
    start = a0
    while True:
        w = _snap(_uni(rng, lo, hi))
        if a1 - (start + w + t) < lo * 0.85:
            out.append(cur)
            return out
        left, cur = _cut(cur, axis, start + w + t / 2, t)
        out.append(left)
        start = start + w + t


def _layout(rng, cfg: PlanConfig, t: float) -> tuple[tuple[float, float], list[tuple[str, list]]]:
    """Footprint (W, D) and spaces as (kind, [x0, y0, x1, y1]) interior boxes."""
    W = _snap(_uni(rng, *cfg.footprint_w))
    D = _snap(_uni(rng, *cfg.footprint_d))
    if D > W:
        W, D = D, W
    pieces: list[tuple[str, list]] = []
    rest = [0.0, 0.0, W, D]
    # a large living space across the whole depth at one end
    if W >= 8.5 and rng.random() < 0.5:
        lw = _snap(_uni(rng, 3.8, min(7.0, 0.45 * W)))
        if rng.random() < 0.5:
            living, rest = _cut(rest, 0, lw + t / 2, t)
        else:
            rest, living = _cut(rest, 0, W - lw - t / 2, t)
        pieces.append(("room", living))
    rw, rd = rest[2] - rest[0], rest[3] - rest[1]
    long_axis = 0 if rw >= rd else 1
    short = min(rw, rd)
    if max(rw, rd) >= 6.0 and short >= 2 * 2.4 + 1.1 + 2 * t and rng.random() < cfg.corridor_prob:
        wc = _snap(_uni(rng, 1.1, 1.6))
        s0 = rest[1] if long_axis == 0 else rest[0]
        band1 = _snap(_uni(rng, 2.4, short - wc - 2 * t - 2.4))
        c1 = s0 + band1 + t / 2
        lower, upper = _cut(rest, 1 - long_axis, c1, t)
        c2 = c1 + t / 2 + wc + t / 2
        corridor, upper = _cut(upper, 1 - long_axis, c2, t)
        pieces.append(("corridor", corridor))
        for band in (lower, upper):
            pieces += [("room", p) for p in _split_row(rng, band, long_axis, t)]
    else:
        todo = [rest]
        n_target = int(rng.integers(2, cfg.max_spaces + 1)) - len(pieces)
        while len(todo) < max(1, n_target):
            areas = [(p[2] - p[0]) * (p[3] - p[1]) for p in todo]
            order = np.argsort(areas)[::-1]
            for k in order:
                p = todo[k]
                ax = 0 if p[2] - p[0] >= p[3] - p[1] else 1
                a0, a1 = (p[0], p[2]) if ax == 0 else (p[1], p[3])
                if a1 - a0 >= 2 * 2.4 + t:
                    at = _snap(a0 + (a1 - a0) * _uni(rng, 0.35, 0.65))
                    at = min(max(at, a0 + 2.4 + t / 2), a1 - 2.4 - t / 2)
                    todo[k:k + 1] = list(_cut(p, ax, at, t))
                    break
            else:
                break
        pieces += [("room", p) for p in todo]
    # closets: a strip along an exterior side of a room
    out: list[tuple[str, list]] = []
    for kind, p in pieces:
        if kind != "room" or rng.random() >= cfg.closet_prob:
            out.append((kind, p))
            continue
        sides = [s for s, ok in (("xmin", p[0] == 0.0), ("xmax", p[2] == W), ("ymin", p[1] == 0.0),
                                 ("ymax", p[3] == D)) if ok]
        # room enough for the strip and a room of >= 2.6 m behind it, and a strip >= 2 m long
        # (two closets side by side at most: a strip of at most 6.4 m)
        sides = [s for s in sides if (p[2] - p[0] if s[0] == "x" else p[3] - p[1]) >= 1.5 + t + 2.6
                 and 2.0 <= (p[3] - p[1] if s[0] == "x" else p[2] - p[0]) <= 6.4]
        if not sides:
            out.append((kind, p))
            continue
        side = sides[int(rng.integers(len(sides)))]
        depth = _snap(_uni(rng, 1.0, 1.5))
        ax = 0 if side[0] == "x" else 1
        lo = p[0] if ax == 0 else p[1]
        hi = p[2] if ax == 0 else p[3]
        if side.endswith("min"):
            strip, room = _cut(p, ax, lo + depth + t / 2, t)
        else:
            room, strip = _cut(p, ax, hi - depth - t / 2, t)
        out.append(("room", room))
        # a long strip becomes two closets side by side
        s_lo, s_hi = (strip[1], strip[3]) if ax == 0 else (strip[0], strip[2])
        if s_hi - s_lo > 3.2:
            a, b = _cut(strip, 1 - ax, _snap((s_lo + s_hi) / 2), t)
            out += [("closet", a), ("closet", b)]
        else:
            out.append(("closet", strip))
    return (W, D), out


def _heights(rng, kinds_boxes) -> list[float]:
    hs = []
    for kind, p in kinds_boxes:
        area = (p[2] - p[0]) * (p[3] - p[1])
        if kind == "room" and area > 22.0 and rng.random() < 0.35:
            hs.append(_snap(_uni(rng, 3.2, 4.8)))
        elif kind == "room":
            hs.append(_snap(rng.choice([2.4, 2.5, 2.6, 2.7, 2.8, 3.0])))
        else:
            hs.append(_snap(_uni(rng, 2.3, 2.6)))
    return hs


# ---------------------------------------------------------------- adjacency and passageways
def _shared_walls(spaces: list[Space], t: float) -> list[tuple[int, int, int, float, float, float]]:
    """Pairs of spaces facing each other across an interior wall: (i, j, axis, centre coord,
    lo, hi of the shared interval), i < j, with i on the low side."""
    out = []
    for i, a in enumerate(spaces):
        for j, b in enumerate(spaces):
            if j == i:
                continue
            if abs(a.x1 + t - b.x0) < 1e-6:
                lo, hi = max(a.y0, b.y0), min(a.y1, b.y1)
                if hi - lo > 0.9:
                    out.append((i, j, 0, _r(a.x1 + t / 2), lo, hi))
            if abs(a.y1 + t - b.y0) < 1e-6:
                lo, hi = max(a.x0, b.x0), min(a.x1, b.x1)
                if hi - lo > 0.9:
                    out.append((i, j, 1, _r(a.y1 + t / 2), lo, hi))
    return sorted(out)


def _passageways(rng, spaces: list[Space], t: float, cfg: PlanConfig) -> list[Opening]:
    walls = _shared_walls(spaces, t)
    n = len(spaces)
    parent = list(range(n))

    def find(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    def closet(k):
        return spaces[k].kind == "closet"

    # a random spanning tree: corridor edges first, closets only as leaves (one door each)
    order = sorted(range(len(walls)), key=lambda e: (0 if "corridor" in (spaces[walls[e][0]].kind,
                                                                          spaces[walls[e][1]].kind) else 1,
                                                     rng.random()))
    chosen, closet_done = [], set()
    for e in order:
        i, j = walls[e][:2]
        if closet(i) and closet(j):
            continue
        c = i if closet(i) else j if closet(j) else None
        if c is not None and c in closet_done:
            continue
        if find(i) != find(j):
            parent[find(i)] = find(j)
            chosen.append(e)
            if c is not None:
                closet_done.add(c)
    for e in order:
        i, j = walls[e][:2]
        if e not in chosen and not closet(i) and not closet(j) and rng.random() < cfg.extra_passage_prob:
            chosen.append(e)
    out = []
    used: dict[tuple[int, float], list[tuple[float, float]]] = {}
    for e in sorted(chosen):
        i, j, axis, c, lo, hi = walls[e]
        a, b = spaces[i], spaces[j]
        kinds = {a.kind, b.kind}
        hmin = min(a.height, b.height)
        L = hi - lo
        if "closet" in kinds:
            kind, w = "door", _uni(rng, 0.6, 0.8)
        elif "corridor" in kinds:
            kind = "door" if rng.random() < 0.75 else "arch"
            w = _uni(rng, 0.8, 0.95) if kind == "door" else _uni(rng, 1.0, 1.6)
        else:
            kind = "arch" if rng.random() < 0.5 else "door"
            w = _uni(rng, 0.8, 0.95) if kind == "door" else _uni(rng, 1.2, 3.0)
        w = math.floor(min(w, L - 0.3) * 100) / 100
        if w < 0.6:
            continue
        top = min(_uni(rng, 2.0, 2.1), hmin - 0.15) if kind == "door" else hmin - _uni(rng, 0.1, 0.4)
        top = _snap(max(top, 1.8), 0.01)
        # place it away from the corners and from other openings on the same wall line
        for _ in range(20):
            u0 = _snap(_uni(rng, lo + 0.15, max(lo + 0.15, hi - 0.15 - w)), 0.01)
            if all(u0 + w + 0.2 <= p or u0 >= q + 0.2 for p, q in used.get((axis, c), [])):
                break
        else:
            continue
        used.setdefault((axis, c), []).append((u0, u0 + w))
        fa, fb = ("wall_xmax", "wall_xmin") if axis == 0 else ("wall_ymax", "wall_ymin")
        out.append(Opening(id=f"p{len(out)}", kind=kind, spaces=(a.id, b.id), faces=(fa, fb), axis=axis,
                           coord=c, lo=u0, hi=_r(u0 + w), bottom=0.0, top=top, thickness=t))
    return out


def _windows(rng, spaces: list[Space], W: float, D: float, te: float, glazed: bool) -> list[Opening]:
    out = []
    for s in spaces:
        p_side = {"room": 0.7, "corridor": 0.25, "closet": 0.1}[s.kind]
        for face, on_ext in (("wall_xmin", s.x0 == 0.0), ("wall_xmax", s.x1 == W),
                             ("wall_ymin", s.y0 == 0.0), ("wall_ymax", s.y1 == D)):
            if not on_ext or rng.random() >= p_side:
                continue
            out += _windows_on(rng, s, face, te, glazed, len(out))
    if not out:  # every home has daylight: a window in the largest space with an exterior wall
        for s in sorted(spaces, key=lambda s: -(s.size[0] * s.size[1])):
            faces = [f for f, ok in (("wall_xmin", s.x0 == 0.0), ("wall_xmax", s.x1 == W),
                                     ("wall_ymin", s.y0 == 0.0), ("wall_ymax", s.y1 == D)) if ok]
            if faces:
                out += _windows_on(rng, s, faces[0], te, glazed, 0, force=True)
                break
    return out


def _windows_on(rng, s: Space, face: str, te: float, glazed: bool, start: int, force: bool = False) -> list[Opening]:
    lo, hi = s.wall_extent(face)
    L = hi - lo
    n = 2 if L > 4.0 and rng.random() < 0.4 else 1
    axis, plane, inward = s.wall_plane(face)
    coord = _r(plane - inward * te / 2)  # the exterior wall's centre line, outside the room
    out = []
    slot = L / n
    for k in range(n):
        wmax = min(2.4, slot - 0.5)
        if wmax < 0.6:
            break
        w = _snap(_uni(rng, 0.6, wmax), 0.01)
        u0 = _snap(lo + k * slot + _uni(rng, 0.25, slot - w - 0.25), 0.01)
        style = rng.random()
        h = s.height
        if style < 0.15 and not force:  # french window, almost to the floor
            sill, head = _uni(rng, 0.05, 0.3), h - _uni(rng, 0.1, 0.4)
        elif style < 0.25 and not force:  # high clerestory window
            sill = _uni(rng, 1.4, 1.6)
            head = sill + _uni(rng, 0.4, 0.6)
        else:
            sill, head = _uni(rng, 0.6, 1.0), _uni(rng, 2.0, 2.3)
        head = min(head, h - 0.15)
        if head - sill < 0.4:
            continue
        out.append(Opening(id=f"w{start + len(out)}", kind="window", spaces=(s.id,), faces=(face,), axis=axis,
                           coord=coord, lo=u0, hi=_r(u0 + w), bottom=_snap(sill, 0.01), top=_snap(head, 0.01),
                           thickness=te, glazed=glazed))
    return out


# ---------------------------------------------------------------- materials
def _albedo(rng, kind: str) -> tuple[float, float, float]:
    """Linear RGB albedo for a surface kind: wall, floor, ceiling, furniture."""
    def tint(base, spread):
        return tuple(_r(min(0.9, max(0.03, base * (1.0 + spread * _uni(rng, -1, 1)))), 3) for _ in range(3))

    if kind == "ceiling":
        return tint(_uni(rng, 0.65, 0.85), 0.03)
    if kind == "wall":
        r = rng.random()
        if r < 0.55:
            return tint(_uni(rng, 0.55, 0.85), 0.05)  # whites, off-whites
        if r < 0.9:
            base = _uni(rng, 0.3, 0.7)
            hue = rng.dirichlet([2, 2, 2])
            return tuple(_r(min(0.9, max(0.03, base * (0.7 + 0.9 * h))), 3) for h in hue)  # pale colours
        return tint(_uni(rng, 0.08, 0.25), 0.2)  # dark accent
    if kind == "floor":
        r = rng.random()
        if r < 0.5:  # wood
            b = _uni(rng, 0.15, 0.45)
            return _r(b, 3), _r(b * _uni(rng, 0.6, 0.8), 3), _r(b * _uni(rng, 0.35, 0.55), 3)
        if r < 0.8:  # tiles, stone
            return tint(_uni(rng, 0.3, 0.7), 0.06)
        return tint(_uni(rng, 0.1, 0.45), 0.3)  # carpet
    return tint(_uni(rng, 0.08, 0.7), 0.35)  # furniture


def _materials(rng, spaces: list[Space], passages: list[Opening], windows: list[Opening],
               cfg: PlanConfig) -> dict[str, Material]:
    mats: dict[str, Material] = {}
    glossy_home = rng.random() < cfg.glossy_home_prob
    wall_main = {}
    for s in spaces:
        main = _albedo(rng, "wall")
        wall_main[s.id] = main
        mats[f"{s.id}/ceiling"] = Material("diffuse", albedo=_albedo(rng, "ceiling"))
        fl = _albedo(rng, "floor")
        if glossy_home and rng.random() < 0.5:
            mats[f"{s.id}/floor"] = Material("glossy", albedo=fl, roughness=_r(_uni(rng, 0.08, 0.3), 3))
        else:
            mats[f"{s.id}/floor"] = Material("diffuse", albedo=fl)
        for f in WALL_FACES:
            mats[f"{s.id}/{f}"] = Material("diffuse", albedo=_albedo(rng, "wall") if rng.random() < 0.12 else main)
    for p in passages:
        mats[p.id] = Material("diffuse", albedo=wall_main[p.spaces[0]])
    for w in windows:
        mats[w.id] = Material("thin_glass", reflectance=0.08) if w.glazed else Material("opening")
        mats[f"{w.id}/reveal"] = Material("diffuse", albedo=(0.8, 0.8, 0.8))
    return mats


# ---------------------------------------------------------------- lights
def _temperature(rng) -> float:
    r = rng.random()
    if r < 0.45:
        return _snap(_uni(rng, 2700, 3300), 50)  # warm
    if r < 0.7:
        return _snap(_uni(rng, 3500, 4500), 50)  # neutral
    return _snap(_uni(rng, 5000, 6500), 50)  # cool


def _rect_free(u0, u1, v0, v1, holes, gap=0.1) -> bool:
    return all(u1 + gap <= a or u0 >= b + gap or v1 + gap <= c or v0 >= d + gap for a, b, c, d in holes)


def _lights(rng, spaces: list[Space], openings: list[Opening]) -> list[Light]:
    out: list[Light] = []

    def add(kind, s, face, u0, u1, v0, v1, strength, temp):
        out.append(Light(id=f"l{len(out)}", kind=kind, space=s.id, face=face, u0=_r(u0), u1=_r(u1), v0=_r(v0),
                         v1=_r(v1), strength=_r(strength, 1),
                         colour=tuple(_r(c, 4) for c in blackbody_rgb(temp)), temperature_k=temp))

    for s in spaces:
        w, d, h = s.size
        none_p = {"room": 0.1, "corridor": 0.3, "closet": 0.5}[s.kind]
        r = rng.random()
        temp = _temperature(rng)
        strength = _uni(rng, *LIGHT_STRENGTH)
        spots_p = {"room": 0.35, "corridor": 0.6, "closet": 0.4}[s.kind]
        if r < none_p:
            pass
        elif r < none_p + (1 - none_p) * spots_p:
            # downlights: a row along a corridor or closet, a grid in a room
            size = _uni(rng, 0.12, 0.3)
            if s.kind == "room":
                nu, nv = int(rng.integers(1, 4)), int(rng.integers(1, 4))
            else:
                nu, nv = (max(1, min(4, int(round(w / 2.0)))), 1) if w >= d else (1, max(1, min(4, int(round(d / 2.0)))))
            fu, fv = _uni(rng, 0.3, 0.75), _uni(rng, 0.3, 0.75)
            for a in range(nu):
                for b in range(nv):
                    cu = w / 2 + (a - (nu - 1) / 2) * (w * fu / max(nu - 1, 1)) if nu > 1 else w / 2
                    cv_ = d / 2 + (b - (nv - 1) / 2) * (d * fv / max(nv - 1, 1)) if nv > 1 else d / 2
                    add("spot", s, "ceiling", cu - size / 2, cu + size / 2, cv_ - size / 2, cv_ + size / 2, strength, temp)
        else:
            # panels covering 3 % .. 45 % of the ceiling in all (log-uniform; the thesis's ceiling
            # light sizes are 2.5 / 17.5 / 50 %), aspect 1 .. 1.8 along the long side
            n_panels = 1 if rng.random() < 0.7 else 2
            frac = math.exp(_uni(rng, math.log(0.03), math.log(0.45)))
            along_u = w >= d
            long_, short = (w, d) if along_u else (d, w)
            area = frac * w * d / n_panels
            aspect = _uni(rng, 1.0, 1.8)
            pl = min(math.sqrt(area * aspect), 0.85 * long_ / n_panels)
            ps = min(math.sqrt(area / aspect), 0.85 * short)
            jl = _uni(rng, -0.1, 0.1) * long_ if n_panels == 1 else 0.0
            js = _uni(rng, -0.1, 0.1) * short
            for k in range(n_panels):
                cl = min(max(long_ * (k + 0.5) / n_panels + jl, pl / 2 + 0.05), long_ - pl / 2 - 0.05)
                cs = min(max(short / 2 + js, ps / 2 + 0.05), short - ps / 2 - 0.05)
                cu, cv_, pw, pd = (cl, cs, pl, ps) if along_u else (cs, cl, ps, pl)
                add("panel", s, "ceiling", cu - pw / 2, cu + pw / 2, cv_ - pd / 2, cv_ + pd / 2, strength, temp)
        # wall lamps
        if s.kind == "room" and rng.random() < 0.3:
            for _ in range(int(rng.integers(1, 3))):
                face = WALL_FACES[int(rng.integers(4))]
                lo, hi = s.wall_extent(face)
                holes = [(o.lo - lo, o.hi - lo, o.bottom, o.top) for o in openings
                         for sid, f in zip(o.spaces, o.faces) if sid == s.id and f == face]
                holes += [(li.u0, li.u1, li.v0, li.v1) for li in out if li.space == s.id and li.face == face]
                lw, lh = _uni(rng, 0.15, 0.35), _uni(rng, 0.15, 0.4)
                vc = _uni(rng, 1.6, min(2.0, h - 0.35))
                for _try in range(10):
                    uc = _uni(rng, 0.3 + lw / 2, (hi - lo) - 0.3 - lw / 2)
                    if _rect_free(uc - lw / 2, uc + lw / 2, vc - lh / 2, vc + lh / 2, holes):
                        add("wall_lamp", s, face, uc - lw / 2, uc + lw / 2, vc - lh / 2, vc + lh / 2,
                            _uni(rng, LIGHT_STRENGTH[0], 30000.0), _temperature(rng))
                        break
    return out


def _extra_fixtures(rng, spaces: list[Space], openings: list[Opening], out: list[Light]) -> None:
    """Append the harder fixtures to `out` (ids continue after the plain ones, which keep theirs):
    per room or corridor, w.p. 0.5 one to three small downlights on the ceiling; per room w.p.
    0.35 a strip along a ceiling edge; per room w.p. 0.3 a shaded lamp on a wall. Nothing is
    placed where it would touch another fixture or an opening (10 cm gap)."""
    def add(kind, s, face, u0, u1, v0, v1, strength, temp):
        out.append(Light(id=f"l{len(out)}", kind=kind, space=s.id, face=face, u0=_r(u0), u1=_r(u1), v0=_r(v0),
                         v1=_r(v1), strength=_r(strength, 1),
                         colour=tuple(_r(c, 4) for c in blackbody_rgb(temp)), temperature_k=temp))

    def holes(s, face):
        got = [(li.u0, li.u1, li.v0, li.v1) for li in out if li.space == s.id and li.face == face]
        if face != "ceiling":
            lo = s.wall_extent(face)[0]
            got += [(o.lo - lo, o.hi - lo, o.bottom, o.top) for o in openings
                    for sid, f in zip(o.spaces, o.faces) if sid == s.id and f == face]
        return got

    for s in spaces:
        w, d, h = s.size
        if s.kind in ("room", "corridor") and rng.random() < 0.5:
            temp = _temperature(rng)
            for _ in range(int(rng.integers(1, 4))):
                side = _uni(rng, *SMALL_DOWNLIGHT_SIDE)
                for _try in range(10):
                    cu, cv_ = _uni(rng, 0.3, w - 0.3), _uni(rng, 0.3, d - 0.3)
                    r = (cu - side / 2, cu + side / 2, cv_ - side / 2, cv_ + side / 2)
                    if _rect_free(*r, holes(s, "ceiling")):
                        add("small_spot", s, "ceiling", *r, _uni(rng, 30000.0, LIGHT_STRENGTH[1]), temp)
                        break
        if s.kind == "room" and rng.random() < 0.35:
            (l_lo, l_hi), (w_lo, w_hi) = STRIP_SIZE
            along_u = rng.random() < 0.5
            long_ = w if along_u else d
            length = min(_uni(rng, l_lo, l_hi), long_ - 0.6)
            width = _uni(rng, w_lo, w_hi)
            c = _uni(rng, 0.3 + length / 2, long_ - 0.3 - length / 2)
            off = 0.3 if rng.random() < 0.5 else (d if along_u else w) - 0.3 - width
            r = (c - length / 2, c + length / 2, off, off + width) if along_u else (off, off + width, c - length / 2,
                                                                                   c + length / 2)
            if length > 0.3 and _rect_free(*r, holes(s, "ceiling")):
                add("strip", s, "ceiling", *r, _uni(rng, 25000.0, LIGHT_STRENGTH[1]), _temperature(rng))
        if s.kind == "room" and rng.random() < 0.3:
            face = WALL_FACES[int(rng.integers(4))]
            lo, hi = s.wall_extent(face)
            lw, lh = _uni(rng, 0.25, 0.4), _uni(rng, 0.2, 0.3)
            vc = _uni(rng, 1.2, min(1.7, h - 0.4))
            for _try in range(10):
                uc = _uni(rng, 0.3 + lw / 2, (hi - lo) - 0.3 - lw / 2)
                r = (uc - lw / 2, uc + lw / 2, vc - lh / 2, vc + lh / 2)
                if _rect_free(*r, holes(s, face)):
                    add("shaded_lamp", s, face, *r, _uni(rng, *SHADED_LAMP_STRENGTH), _snap(_uni(rng, 2600, 3000), 50))
                    break


def _sky(rng, cfg: PlanConfig) -> Sky:
    overcast = rng.random() < cfg.overcast_prob
    if overcast:
        temp = _snap(_uni(rng, 6500, 7500), 50)
        radiance = _uni(rng, 2000.0, 8000.0)
        sun_e = 0.0
    else:
        temp = _snap(_uni(rng, 7500, 12000), 50)
        radiance = _uni(rng, 4000.0, 16000.0)
        sun_e = _uni(rng, 60000.0, 200000.0)
    elev = _uni(rng, math.radians(12), math.radians(55))
    az = _uni(rng, 0, 2 * math.pi)
    sun_dir = (math.cos(elev) * math.cos(az), math.cos(elev) * math.sin(az), math.sin(elev))
    sun_temp = 4000.0 + 1800.0 * min(1.0, elev / math.radians(45))
    return Sky(radiance=_r(radiance, 1), colour=tuple(_r(c, 4) for c in blackbody_rgb(temp)), temperature_k=temp,
               sun_irradiance=_r(sun_e, 1), sun_direction=tuple(_r(c, 6) for c in sun_dir),
               sun_colour=tuple(_r(c, 4) for c in blackbody_rgb(_snap(sun_temp, 50))), sun_angle_deg=0.53)


# ---------------------------------------------------------------- cameras and furniture
def _cameras(rng, spaces: list[Space], passages: list[Opening], cfg: PlanConfig) -> list[Camera]:
    per_space: dict[str, list[Camera]] = {s.id: [] for s in spaces}

    def target(s: Space) -> int:
        w, d, _ = s.size
        if s.kind == "closet":
            n = 1
        elif s.kind == "corridor":
            n = max(1, min(3, int(round(max(w, d) / 3.0))))
        else:
            n = 1 + int(w * d > 8.0) + int(w * d > 20.0)
        return min(n, cfg.max_panos_per_space)

    def margin(s: Space) -> float:
        return min(0.5, min(s.size[:2]) / 2 - 0.1)

    def height(s: Space) -> float:
        return _snap(_uni(rng, 1.2, min(1.7, s.height - 0.3)), 0.01)

    def free(s: Space, x: float, y: float) -> bool:
        return all(math.dist((x, y), c.position[:2]) >= 0.8 for c in per_space[s.id])

    def add(s, x, y, facing):
        k = len(per_space[s.id])
        per_space[s.id].append(Camera(id="", space=s.id, position=(_r(x), _r(y), height(s)),
                                      yaw=_r(_uni(rng, 0, 2 * math.pi), 6), facing=facing))
        return k

    by_id = {s.id: s for s in spaces}
    for p in passages:
        for sid, face in zip(p.spaces, p.faces):
            s = by_id[sid]
            if len(per_space[sid]) >= cfg.max_panos_per_space:
                continue
            axis, plane, inward = s.wall_plane(face)
            m = margin(s)
            reach = max(((s.x1 - s.x0) if axis == 0 else (s.y1 - s.y0)) - m, m)
            dist = _uni(rng, min(0.8, reach), min(2.5, reach))
            lat = (p.lo + p.hi) / 2 + _uni(rng, -0.3, 0.3)
            lo, hi = s.wall_extent(face)
            lat = min(max(lat, lo + m), hi - m)
            n_coord = plane + inward * dist
            x, y = (n_coord, lat) if axis == 0 else (lat, n_coord)
            x = min(max(x, s.x0 + m), s.x1 - m)
            y = min(max(y, s.y0 + m), s.y1 - m)
            if free(s, x, y):
                add(s, x, y, p.id)
    for s in spaces:
        m = margin(s)
        for _try in range(50):
            if len(per_space[s.id]) >= target(s):
                break
            x, y = _uni(rng, s.x0 + m, s.x1 - m), _uni(rng, s.y0 + m, s.y1 - m)
            if free(s, x, y):
                add(s, x, y, None)
        if not per_space[s.id]:  # tiny spaces: the centre
            add(s, (s.x0 + s.x1) / 2, (s.y0 + s.y1) / 2, None)
    cams = []
    for s in spaces:
        for c in per_space[s.id]:
            cams.append(Camera(id=f"pano{len(cams):02d}", space=c.space, position=c.position, yaw=c.yaw,
                               facing=c.facing))
    return cams


def _furniture(rng, spaces: list[Space], passages: list[Opening], windows: list[Opening],
               lights: list[Light], cameras: list[Camera]) -> list[Furniture]:
    out: list[Furniture] = []
    for s in spaces:
        if s.kind != "room":
            continue
        keep_out = []  # (x0, y0, x1, y1, min height it blocks)
        for o in list(passages) + list(windows):
            for sid, face in zip(o.spaces, o.faces):
                if sid != s.id:
                    continue
                axis, plane, inward = s.wall_plane(face)
                depth = 1.2 if o.kind != "window" else 0.6
                a, b = sorted((plane, plane + inward * depth))
                box = (a, o.lo - 0.3, b, o.hi + 0.3) if axis == 0 else (o.lo - 0.3, a, o.hi + 0.3, b)
                keep_out.append((*box, o.bottom if o.kind == "window" else 0.0))
        for li in lights:
            if li.space == s.id and li.face != "ceiling":
                axis, plane, inward = s.wall_plane(li.face)
                lo = s.wall_extent(li.face)[0]
                a, b = sorted((plane, plane + inward * 0.6))
                box = (a, lo + li.u0 - 0.2, b, lo + li.u1 + 0.2) if axis == 0 else (lo + li.u0 - 0.2, a, lo + li.u1 + 0.2, b)
                keep_out.append((*box, li.v0 - 0.1))
        for c in cameras:
            if c.space == s.id:
                x, y, _ = c.position
                keep_out.append((x - 0.6, y - 0.6, x + 0.6, y + 0.6, 0.0))
        for _ in range(int(rng.integers(1, 4))):
            for _try in range(30):
                if rng.random() < 0.5:  # against a wall: wardrobe, shelf, sideboard
                    fw, fd, fh = _uni(rng, 0.8, 2.0), _uni(rng, 0.35, 0.6), _uni(rng, 0.8, 2.2)
                    face = WALL_FACES[int(rng.integers(4))]
                    axis, plane, inward = s.wall_plane(face)
                    lo, hi = s.wall_extent(face)
                    if hi - lo < fw + 0.4:
                        continue
                    u = _uni(rng, lo + 0.1, hi - 0.1 - fw)
                    a, b = sorted((plane + inward * 0.02, plane + inward * (0.02 + fd)))
                    box = (a, u, b, u + fw) if axis == 0 else (u, a, u + fw, b)
                else:  # free-standing: table, sofa, bed
                    fw, fd, fh = _uni(rng, 0.8, 2.0), _uni(rng, 0.5, 1.0), _uni(rng, 0.4, 0.9)
                    if rng.random() < 0.5:
                        fw, fd = fd, fw
                    if s.x1 - s.x0 < fw + 0.6 or s.y1 - s.y0 < fd + 0.6:
                        continue
                    x = _uni(rng, s.x0 + 0.3, s.x1 - 0.3 - fw)
                    y = _uni(rng, s.y0 + 0.3, s.y1 - 0.3 - fd)
                    box = (x, y, x + fw, y + fd)
                fh = min(fh, s.height - 0.3)
                clash = any(box[0] < k[2] and k[0] < box[2] and box[1] < k[3] and k[1] < box[3] and fh > k[4]
                            for k in keep_out)
                clash = clash or any(box[0] < f.x1 + 0.1 and f.x0 - 0.1 < box[2] and box[1] < f.y1 + 0.1
                                     and f.y0 - 0.1 < box[3] for f in out if f.space == s.id)
                if not clash:
                    out.append(Furniture(id=f"f{len(out)}", space=s.id, x0=_r(box[0]), y0=_r(box[1]), x1=_r(box[2]),
                                         y1=_r(box[3]), height=_r(fh)))
                    break
    return out


# ---------------------------------------------------------------- the generator
def generate_home(seed: int, index: int, cfg: PlanConfig = STANDARD) -> HomePlan:
    """The index-th home of a dataset with seed `seed`: a pure function of (seed, index, cfg)."""
    if int(seed) < 0 or int(index) < 0:
        raise ValueError(f"seed and index must be >= 0, got seed={seed}, index={index}")
    g = _rngs(seed, index)
    t = float(g["layout"].choice([0.1, 0.12, 0.15]))
    te = 0.25
    (W, D), boxes = _layout(g["layout"], cfg, t)
    hs = _heights(g["layout"], boxes)
    spaces = [Space(id=f"r{k}", kind=kind, x0=_r(p[0]), y0=_r(p[1]), x1=_r(p[2]), y1=_r(p[3]), height=h)
              for k, ((kind, p), h) in enumerate(zip(boxes, hs))]
    passages = _passageways(g["passageways"], spaces, t, cfg)
    glazed = bool(g["windows"].random() < cfg.glazed_prob)
    windows = _windows(g["windows"], spaces, W, D, te, glazed)
    materials = _materials(g["materials"], spaces, passages, windows, cfg)
    lights = _lights(g["lights"], spaces, passages + windows)
    if cfg.extra_fixtures:
        _extra_fixtures(g["fixtures"], spaces, passages + windows, lights)
    for li in lights:
        materials[li.id] = Material("emission", colour=li.colour, strength=li.strength)
    sky = _sky(g["sky"], cfg)
    cameras = _cameras(g["cameras"], spaces, passages, cfg)
    furnished = bool(g["furniture"].random() < cfg.furniture_prob)
    furniture = _furniture(g["furniture"], spaces, passages, windows, lights, cameras) if furnished else []
    for f in furniture:
        materials[f.id] = Material("diffuse", albedo=_albedo(g["furniture"], "furniture"))
    return HomePlan(id=home_id(index), seed=int(seed), index=int(index), wall_thickness=t, exterior_thickness=te,
                    footprint=(W, D), spaces=tuple(spaces), passageways=tuple(passages), windows=tuple(windows),
                    lights=tuple(lights), furniture=tuple(furniture), cameras=tuple(cameras), materials=materials,
                    sky=sky, variant="furnished" if furnished else "plain")
