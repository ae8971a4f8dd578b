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
GENERATOR_VERSION = 5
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
            "fixtures", "shapes", "tilt", "doors", "skirting", "frame", "plan_errors")
#: The harder fixtures (PlanConfig.extra_fixtures): small downlights (side in metres: a few
#: pixels at the demo's 256-pixel width), ceiling strips (length, width in metres) and shaded
#: wall lamps (a dim, warm fabric shade: strength just above the thesis's 15000 light_min).
SMALL_DOWNLIGHT_SIDE = (0.04, 0.08)
STRIP_SIZE = ((0.8, 2.0), (0.03, 0.06))
SHADED_LAMP_STRENGTH = (15500.0, 19000.0)


# ---------------------------------------------------------------- configuration
@dataclass(frozen=True)
class PlanConfig:
    """What kind of homes to generate: every distribution number of the generator (lengths in
    metres, angles in degrees, probabilities in [0, 1]; a pair is a uniform range (lo, hi)).
    Recorded in dataset.json (the dataset's identity), so a dataset says what made it.

    Footprint and spaces:
    footprint_w, footprint_d: the footprint's interior size along x and y;
    max_spaces: upper bound on rooms + corridors (closets come on top);
    min_room: the narrowest room a cut may leave; room_width: widths of the rooms a band is cut into;
    living_prob, living_min_footprint, living_width: a living space across the whole depth at
      one end (w.p. living_prob when the footprint is at least living_min_footprint long);
    corridor_prob, corridor_width: a corridor when the footprint is long enough;
    closet_prob, closet_depth: per room on an exterior wall, a closet strip of that depth;
    room_heights: the ordinary ceiling heights (one drawn per room); tall_room_prob,
      tall_room_min_area, tall_room_height: a tall ceiling for large rooms; other_height: corridors
      and closets;
    wall_thickness: every interior wall draws its own thickness (snapped to 1 cm);
    exterior_thickness: one per home (the exterior walls and the window reveals);
    notch_prob, notch_size, notch_min_arm: non-convex rooms: per room at a corner of the footprint,
      the chance that the corner is cut away (an L-shaped room; two corners: a T), the notch's
      sides, and the narrowest arm the cut may leave.

    Passageways and windows:
    extra_passage_prob: per remaining neighbour pair, a second way round (a loop);
    corridor_door_prob: a corridor's passageway is a door (else an arch); arch_prob: between
      rooms, an arch (else a door);
    door_width, closet_door_width, arch_width, corridor_arch_width: widths; door_top: a door's head
      height; arch_drop: an arch's head below the lower ceiling;
    window_prob: per exterior wall, a window, for (room, corridor, closet);
    window_width, window_sill, window_head: ordinary windows; french_prob / clerestory_prob:
      a window that reaches almost to the floor / a high narrow one;
    two_windows_prob: a wall longer than 4 m has two windows;
    glazed_prob: chance that a home's windows are glazed (thin glass; else open frames).

    Surfaces, light, cameras:
    unlit_prob / downlight_prob: per (room, corridor, closet), no ceiling fixture / downlights
      (else panels: one, or two w.p. two_panels_prob, covering panel_coverage of the ceiling,
      log-uniform); wall_lamp_prob: a room has one or two wall lamps;
    small_downlight_prob, strip_prob, shaded_lamp_prob: the harder fixtures (extra_fixtures), per
      room or corridor / room / room;
    glossy_home_prob: chance that a home has glossy floors (then each floor is glossy w.p. 1/2);
    furniture_prob: chance that a home is a harder variant with furniture boxes;
    overcast_prob: chance of an overcast sky (no sun);
    max_panos_per_space: most panoramas in one space; camera_wall_distance, camera_off_axis:
      the panorama in front of a passageway, its distance from the wall and off the opening's
      axis; camera_spacing: the least distance between two panoramas of a space;
    furniture_per_room: how many boxes a furnished home's room tries to place;
    extra_fixtures: also place the harder fixtures (`_extra_fixtures`: small downlights, ceiling
      strips, shaded wall lamps) from their own random stream;
    camera_height: the panoramas' centre height (capped 0.3 m below the ceiling);
    tilt_max_deg: hand-held captures: each panorama's pitch and roll, uniform in +-tilt_max_deg
      (recorded in its pose);
    world_yaw_deg: the whole home is built in its own axis-aligned frame and turned about world z
      (through the origin) by an angle drawn here;
    door_leaf_prob: per door, a leaf hinged at one jamb, swung into one of its spaces: open
      (door_open_deg from the doorway's plane) or, w.p. half_open_prob, half-open (door_half_open_deg);
    skirting_prob, skirting_height, skirting_depth: per home, skirting boards along the foot of
      every wall (cut at the passageways and at windows that reach below their top).

    Plans as imperfect as real ones:
    plan_height_error: home.json's floor_z and ceiling_z of each room are off by a uniform draw in
      +-plan_height_error (seeded; passageway and window heights clamped into the room's range);
      truth.json keeps the real heights.
    """

    footprint_w: tuple[float, float] = (8.0, 15.0)
    footprint_d: tuple[float, float] = (6.0, 11.0)
    max_spaces: int = 7
    min_room: float = 2.4
    room_width: tuple[float, float] = (2.6, 5.2)
    living_prob: float = 0.5
    living_min_footprint: float = 8.5
    living_width: tuple[float, float] = (3.8, 7.0)
    corridor_prob: float = 0.6
    corridor_width: tuple[float, float] = (1.1, 1.6)
    closet_prob: float = 0.3
    closet_depth: tuple[float, float] = (1.0, 1.5)
    room_heights: tuple[float, ...] = (2.4, 2.5, 2.6, 2.7, 2.8, 3.0)
    tall_room_prob: float = 0.35
    tall_room_min_area: float = 22.0
    tall_room_height: tuple[float, float] = (3.2, 4.8)
    other_height: tuple[float, float] = (2.3, 2.6)
    wall_thickness: tuple[float, float] = (0.1, 0.15)
    exterior_thickness: tuple[float, float] = (0.25, 0.25)
    notch_prob: float = 0.0
    notch_size: tuple[float, float] = (1.0, 2.5)
    notch_min_arm: float = 2.2
    extra_passage_prob: float = 0.25
    corridor_door_prob: float = 0.75
    arch_prob: float = 0.5
    door_width: tuple[float, float] = (0.8, 0.95)
    closet_door_width: tuple[float, float] = (0.6, 0.8)
    arch_width: tuple[float, float] = (1.2, 3.0)
    corridor_arch_width: tuple[float, float] = (1.0, 1.6)
    door_top: tuple[float, float] = (2.0, 2.1)
    arch_drop: tuple[float, float] = (0.1, 0.4)
    window_prob: tuple[float, float, float] = (0.7, 0.25, 0.1)
    window_width: tuple[float, float] = (0.6, 2.4)
    window_sill: tuple[float, float] = (0.6, 1.0)
    window_head: tuple[float, float] = (2.0, 2.3)
    french_prob: float = 0.15
    clerestory_prob: float = 0.1
    two_windows_prob: float = 0.4
    glazed_prob: float = 0.4
    unlit_prob: tuple[float, float, float] = (0.1, 0.3, 0.5)
    downlight_prob: tuple[float, float, float] = (0.35, 0.6, 0.4)
    panel_coverage: tuple[float, float] = (0.03, 0.45)
    two_panels_prob: float = 0.3
    wall_lamp_prob: float = 0.3
    small_downlight_prob: float = 0.5
    strip_prob: float = 0.35
    shaded_lamp_prob: float = 0.3
    glossy_home_prob: float = 0.4
    furniture_prob: float = 0.35
    overcast_prob: float = 0.3
    max_panos_per_space: int = 3
    camera_wall_distance: tuple[float, float] = (0.8, 2.5)
    camera_off_axis: float = 0.3
    camera_spacing: float = 0.8
    furniture_per_room: tuple[int, int] = (1, 3)
    extra_fixtures: bool = False
    camera_height: tuple[float, float] = (1.2, 1.7)
    tilt_max_deg: float = 0.0
    world_yaw_deg: tuple[float, float] = (0.0, 0.0)
    door_leaf_prob: float = 0.0
    half_open_prob: float = 0.5
    door_open_deg: tuple[float, float] = (80.0, 100.0)
    door_half_open_deg: tuple[float, float] = (25.0, 60.0)
    skirting_prob: float = 0.0
    skirting_height: tuple[float, float] = (0.06, 0.12)
    skirting_depth: tuple[float, float] = (0.01, 0.018)
    plan_height_error: float = 0.0

    def to_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, d: dict) -> "PlanConfig":
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


#: Small homes (2..4 spaces) for tests and the tiny preset: upright-axis homes of rectangles, with the
#: features that cost nothing to render (varied wall thickness, tilted cameras, door leaves, skirting).
SMALL = PlanConfig(footprint_w=(6.0, 9.0), footprint_d=(4.6, 6.5), max_spaces=3, corridor_prob=0.0,
                   closet_prob=0.35, max_panos_per_space=2, tilt_max_deg=3.0, door_leaf_prob=0.8,
                   skirting_prob=0.7)
#: The standard homes of the demo and paper presets: every harder feature (non-convex rooms, homes
#: turned by any angle, tilted cameras, varied walls, door leaves, skirting, the harder fixtures).
STANDARD = PlanConfig(extra_fixtures=True, exterior_thickness=(0.2, 0.35), notch_prob=0.6, tilt_max_deg=3.0,
                      world_yaw_deg=(0.0, 360.0), door_leaf_prob=0.8, skirting_prob=0.8)


# ---------------------------------------------------------------- the plan
@dataclass(frozen=True)
class Space:
    """A room, corridor or closet: interior box [x0, x1] x [y0, y1] x [0, height] metres in the
    home's own frame, less its `notches`: rectangles (x0, y0, x1, y1) cut from corners of the box
    (each shares two sides with the box), which make it L-shaped (one) or T/U-shaped (two)."""

    id: str
    kind: str
    x0: float
    y0: float
    x1: float
    y1: float
    height: float
    notches: tuple[tuple[float, float, float, float], ...] = ()

    @property
    def size(self) -> tuple[float, float, float]:
        """The bounding box's (width along x, depth along y, height), metres."""
        return self.x1 - self.x0, self.y1 - self.y0, self.height

    @property
    def area(self) -> float:
        """Floor area (m^2), the notches removed."""
        return (self.x1 - self.x0) * (self.y1 - self.y0) - sum((n[2] - n[0]) * (n[3] - n[1]) for n in self.notches)

    def wall_plane(self, face: str) -> tuple[int, float, int]:
        """(axis, coordinate, inward normal sign) of one of the four outer walls."""
        return {"wall_xmin": (0, self.x0, 1), "wall_xmax": (0, self.x1, -1),
                "wall_ymin": (1, self.y0, 1), "wall_ymax": (1, self.y1, -1)}[face]

    def wall_origin(self, face: str) -> float:
        """Where a wall's face coordinate u = 0 lies along its in-plane axis: the box's corner."""
        return self.y0 if face in ("wall_xmin", "wall_xmax") else self.x0

    def wall_extent(self, face: str) -> tuple[float, float]:
        """(lo, hi) of an outer wall along its horizontal in-plane axis (y for x-walls, x for
        y-walls): the box's side less the notches at its ends (what is wall, not notch)."""
        axis, plane, _ = self.wall_plane(face)
        lo, hi = (self.y0, self.y1) if axis == 0 else (self.x0, self.x1)
        for n in self.notches:
            if (axis == 0 and plane in (n[0], n[2])) or (axis == 1 and plane in (n[1], n[3])):
                n_lo, n_hi = (n[1], n[3]) if axis == 0 else (n[0], n[2])
                if n_lo <= lo + 1e-9:
                    lo = n_hi
                if n_hi >= hi - 1e-9:
                    hi = n_lo
        return lo, hi

    def inside(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Is (x, y) in the space, at least `margin` metres from every wall?"""
        if not (self.x0 + margin <= x <= self.x1 - margin and self.y0 + margin <= y <= self.y1 - margin):
            return False
        return all(not (n[0] - margin < x < n[2] + margin and n[1] - margin < y < n[3] + margin) for n in self.notches)

    def main_box(self) -> tuple[float, float, float, float]:
        """The largest rectangle (x0, y0, x1, y1) of the space that no notch cuts: a band across
        the whole width or the whole depth (the box itself without notches)."""
        ylo = max([n[3] for n in self.notches if n[1] <= self.y0 + 1e-9] + [self.y0])
        yhi = min([n[1] for n in self.notches if n[3] >= self.y1 - 1e-9] + [self.y1])
        xlo = max([n[2] for n in self.notches if n[0] <= self.x0 + 1e-9] + [self.x0])
        xhi = min([n[0] for n in self.notches if n[2] >= self.x1 - 1e-9] + [self.x1])
        across = (self.x0, ylo, self.x1, yhi)
        along = (xlo, self.y0, xhi, self.y1)
        return max((across, along), key=lambda b: (b[2] - b[0]) * (b[3] - b[1]))

    def polygon(self) -> list[tuple[float, float]]:
        """The floor outline, counter-clockwise, not closed: the box's corners, each notched
        corner replaced by the notch's three corners on the space's side."""
        out = []
        for cx, cy in ((self.x0, self.y0), (self.x1, self.y0), (self.x1, self.y1), (self.x0, self.y1)):
            n = next((n for n in self.notches if cx in (n[0], n[2]) and cy in (n[1], n[3])), None)
            if n is None:
                out.append((cx, cy))
                continue
            ix = n[2] if cx == n[0] else n[0]  # the notch's inner x and y
            iy = n[3] if cy == n[1] else n[1]
            # walking counter-clockwise: along the box side into the corner, round the notch
            first_x_side = (cx, cy) in ((self.x1, self.y0), (self.x0, self.y1))
            out += [(ix, cy), (ix, iy), (cx, iy)] if first_x_side else [(cx, iy), (ix, iy), (ix, cy)]
        return out

    def notch_walls(self) -> list[tuple[str, int, float, int, float, float, bool]]:
        """The walls round the notches: (face named by the outward normal, axis, plane coordinate,
        inward sign, lo, hi along the in-plane axis, whether lo is the reflex corner)."""
        out = []
        for n in self.notches:
            left = n[0] <= self.x0 + 1e-9  # notch at the box's x0 side
            bottom = n[1] <= self.y0 + 1e-9
            ix, iy = (n[2], n[3]) if left and bottom else (n[2], n[1]) if left else (n[0], n[3]) if bottom else (n[0], n[1])
            # the wall x = ix spans the notch's y range, facing away from the notch
            x_in = 1 if left else -1
            y_in = 1 if bottom else -1
            out.append(("wall_xmin" if x_in > 0 else "wall_xmax", 0, ix, x_in, n[1], n[3], not bottom))
            out.append(("wall_ymin" if y_in > 0 else "wall_ymax", 1, iy, y_in, n[0], n[2], not left))
        return out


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
    """A panorama: camera centre `position` (3,) metres in the home's own frame, heading `yaw`
    (radians, the home-frame azimuth of the panorama's centre column), hand-held tilt `pitch`
    (about the panorama's y axis) and `roll` (about its forward x axis), radians; in `space`;
    `facing` names the passageway it was placed in front of (None for a free position);
    `frame_yaw` is the home's world yaw (HomePlan.world_yaw), so that `camera_to_world` is the
    world pose (what pose.json records)."""

    id: str
    space: str
    position: tuple[float, float, float]
    yaw: float
    facing: str | None
    pitch: float = 0.0
    roll: float = 0.0
    frame_yaw: float = 0.0

    @property
    def home_pose(self) -> np.ndarray:
        """camera_to_world (4, 4) in the home's own frame: Rz(yaw) Ry(pitch) Rx(roll), then the
        position."""
        m = cv.pose_from_position_yaw(self.position, self.yaw)
        cp, sp, cr, sr = math.cos(self.pitch), math.sin(self.pitch), math.cos(self.roll), math.sin(self.roll)
        ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
        m[:3, :3] = m[:3, :3] @ ry @ rx
        return m

    @property
    def camera_to_world(self) -> np.ndarray:
        """The world pose (4, 4): the home frame turned by frame_yaw about world z."""
        return home_to_world(self.frame_yaw) @ self.home_pose


def home_to_world(world_yaw: float) -> np.ndarray:
    """(4, 4) rigid transform from a home's own frame to the world: a turn by `world_yaw`
    radians about the world z axis through the origin."""
    return cv.pose_from_position_yaw((0.0, 0.0, 0.0), world_yaw)


@dataclass(frozen=True)
class DoorLeaf:
    """A door's leaf: a vertical rectangle (zero thickness) hinged at one jamb of passageway
    `passageway`, swung into `space` by `angle_deg` from the doorway's plane ("open" near 90,
    "half_open" in between). `corners` (4, 3) home-frame metres, counter-clockwise seen from the
    side of its first normal: hinge foot, tip foot, tip head, hinge head."""

    id: str
    passageway: str
    space: str
    state: str
    angle_deg: float
    corners: tuple[tuple[float, float, float], ...]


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
    world_yaw: float = 0.0  # radians: world = Rz(world_yaw) . home frame (home_to_world)
    door_leaves: tuple[DoorLeaf, ...] = ()
    skirting: dict = field(default_factory=dict, hash=False)  # space id -> (height, depth) metres
    plan_heights: dict = field(default_factory=dict, hash=False)  # space id -> home.json's (floor_z, ceiling_z)
    wall_thicknesses: tuple[float, ...] = ()  # the interior walls' thicknesses, sorted, distinct

    @property
    def to_world(self) -> np.ndarray:
        """(4, 4) home frame -> world (`home_to_world` of world_yaw)."""
        return home_to_world(self.world_yaw)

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


def _thickness(rng, cfg: PlanConfig) -> float:
    """One interior wall's thickness: cfg.wall_thickness, snapped to 1 cm."""
    return _snap(_uni(rng, *cfg.wall_thickness), 0.01)


def _split_row(rng, piece: list, axis: int, cfg: PlanConfig) -> list[list]:
    """Cut a band into rooms along `axis` (widths drawn in cfg.room_width, the last one takes
    the rest; each wall its own thickness)."""
    lo, hi = cfg.room_width
    a0, a1 = (piece[0], piece[2]) if axis == 0 else (piece[1], piece[3])
    out, cur = [], piece
    start = a0
    while True:
        w = _snap(_uni(rng, lo, hi))
        t = _thickness(rng, cfg)
        if a1 - (start + w + t) < lo * 0.85:
            out.append(cur)
            return out
        left, cur = _cut(cur, axis, start + w + t / 2, t)
        out.append(left)
        start = start + w + t


def _layout(rng, cfg: PlanConfig) -> tuple[tuple[float, float], list[tuple[str, list]]]:
    """Footprint (W, D) and spaces as (kind, [x0, y0, x1, y1]) interior boxes."""
    tmax = cfg.wall_thickness[1]
    m = cfg.min_room
    W = _snap(_uni(rng, *cfg.footprint_w))
    D = _snap(_uni(rng, *cfg.footprint_d))
    if D > W:
        W, D = D, W
    pieces: list[tuple[str, list]] = []
    rest = [0.0, 0.0, W, D]
    # a large living space across the whole depth at one end
    if W >= cfg.living_min_footprint and rng.random() < cfg.living_prob:
        lw = _snap(_uni(rng, cfg.living_width[0], min(cfg.living_width[1], 0.45 * W)))
        t = _thickness(rng, cfg)
        if rng.random() < 0.5:
            living, rest = _cut(rest, 0, lw + t / 2, t)
        else:
            rest, living = _cut(rest, 0, W - lw - t / 2, t)
        pieces.append(("room", living))
    rw, rd = rest[2] - rest[0], rest[3] - rest[1]
    long_axis = 0 if rw >= rd else 1
    short = min(rw, rd)
    wc_lo, wc_hi = cfg.corridor_width
    if max(rw, rd) >= 6.0 and short >= 2 * m + wc_lo + 2 * tmax and rng.random() < cfg.corridor_prob:
        wc = _snap(_uni(rng, wc_lo, wc_hi))
        t1, t2 = _thickness(rng, cfg), _thickness(rng, cfg)
        s0 = rest[1] if long_axis == 0 else rest[0]
        band1 = _snap(_uni(rng, m, short - wc - t1 - t2 - m))
        c1 = s0 + band1 + t1 / 2
        lower, upper = _cut(rest, 1 - long_axis, c1, t1)
        c2 = c1 + t1 / 2 + wc + t2 / 2
        corridor, upper = _cut(upper, 1 - long_axis, c2, t2)
        pieces.append(("corridor", corridor))
        for band in (lower, upper):
            pieces += [("room", p) for p in _split_row(rng, band, long_axis, cfg)]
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
                if a1 - a0 >= 2 * m + tmax:
                    t = _thickness(rng, cfg)
                    at = _snap(a0 + (a1 - a0) * _uni(rng, 0.35, 0.65))
                    at = min(max(at, a0 + m + t / 2), a1 - m - t / 2)
                    todo[k:k + 1] = list(_cut(p, ax, at, t))
                    break
            else:
                break
        pieces += [("room", p) for p in todo]
    # closets: a strip along an exterior side of a room
    out: list[tuple[str, list]] = []
    c_lo, c_hi = cfg.closet_depth
    for kind, p in pieces:
        if kind != "room" or rng.random() >= cfg.closet_prob:
            out.append((kind, p))
            continue
        sides = [s for s, ok in (("xmin", p[0] == 0.0), ("xmax", p[2] == W), ("ymin", p[1] == 0.0),
                                 ("ymax", p[3] == D)) if ok]
        # room enough for the strip and a room of >= 2.6 m behind it, and a strip >= 2 m long
        # (two closets side by side at most: a strip of at most 6.4 m)
        sides = [s for s in sides if (p[2] - p[0] if s[0] == "x" else p[3] - p[1]) >= c_hi + tmax + 2.6
                 and 2.0 <= (p[3] - p[1] if s[0] == "x" else p[2] - p[0]) <= 6.4]
        if not sides:
            out.append((kind, p))
            continue
        side = sides[int(rng.integers(len(sides)))]
        depth = _snap(_uni(rng, c_lo, c_hi))
        t = _thickness(rng, cfg)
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
            a, b = _cut(strip, 1 - ax, _snap((s_lo + s_hi) / 2), _thickness(rng, cfg))
            out += [("closet", a), ("closet", b)]
        else:
            out.append(("closet", strip))
    return (W, D), out


def _heights(rng, kinds_boxes, cfg: PlanConfig) -> list[float]:
    hs = []
    for kind, p in kinds_boxes:
        area = (p[2] - p[0]) * (p[3] - p[1])
        if kind == "room" and area > cfg.tall_room_min_area and rng.random() < cfg.tall_room_prob:
            hs.append(_snap(_uni(rng, *cfg.tall_room_height)))
        elif kind == "room":
            hs.append(_snap(rng.choice(list(cfg.room_heights))))
        else:
            hs.append(_snap(_uni(rng, *cfg.other_height)))
    return hs


def _notches(rng, spaces: list[Space], W: float, D: float, cfg: PlanConfig) -> list[Space]:
    """Cut corners of the footprint out of the rooms that hold them (w.p. cfg.notch_prob per
    such corner): the room becomes L-shaped (or T-shaped with two). The notch is outdoors, so no
    neighbour changes; each arm left is at least cfg.notch_min_arm wide."""
    out = []
    for s in spaces:
        cuts = []
        if s.kind == "room":
            for cx, cy in ((s.x0, s.y0), (s.x1, s.y0), (s.x1, s.y1), (s.x0, s.y1)):
                if cx not in (0.0, W) or cy not in (0.0, D) or rng.random() >= cfg.notch_prob:
                    continue
                w, d, _ = s.size
                nw = _snap(_uni(rng, cfg.notch_size[0], min(cfg.notch_size[1], w - cfg.notch_min_arm)))
                nd = _snap(_uni(rng, cfg.notch_size[0], min(cfg.notch_size[1], d - cfg.notch_min_arm)))
                if w - nw < cfg.notch_min_arm - 1e-9 or d - nd < cfg.notch_min_arm - 1e-9 or min(nw, nd) < cfg.notch_size[0]:
                    continue
                box = (cx if cx == s.x0 else _r(cx - nw), cy if cy == s.y0 else _r(cy - nd),
                       _r(cx + nw) if cx == s.x0 else cx, _r(cy + nd) if cy == s.y0 else cy)
                # two notches must leave a band between them on a shared side
                if any(not (box[2] + cfg.notch_min_arm <= c[0] or c[2] + cfg.notch_min_arm <= box[0]
                            or box[3] + cfg.notch_min_arm <= c[1] or c[3] + cfg.notch_min_arm <= box[1]) for c in cuts):
                    continue
                cuts.append(box)
        out.append(Space(id=s.id, kind=s.kind, x0=s.x0, y0=s.y0, x1=s.x1, y1=s.y1, height=s.height,
                         notches=tuple(cuts)))
    return out


# ---------------------------------------------------------------- adjacency and passageways
def _shared_walls(spaces: list[Space], tmax: float) -> list[tuple[int, int, int, float, float, float, float]]:
    """Pairs of spaces facing each other across one interior wall: (i, j, axis, centre coord,
    lo, hi of the shared interval, thickness), i < j, with i on the low side. Spaces tile the
    footprint with walls between them, so two faces at most `tmax` apart are one wall's sides."""
    out = []
    for i, a in enumerate(spaces):
        for j, b in enumerate(spaces):
            if j == i:
                continue
            gx = _r(b.x0 - a.x1)
            if 0 < gx <= tmax + 1e-6:
                lo, hi = max(a.wall_extent("wall_xmax")[0], b.wall_extent("wall_xmin")[0]), \
                    min(a.wall_extent("wall_xmax")[1], b.wall_extent("wall_xmin")[1])
                if hi - lo > 0.9:
                    out.append((i, j, 0, _r(a.x1 + gx / 2), lo, hi, gx))
            gy = _r(b.y0 - a.y1)
            if 0 < gy <= tmax + 1e-6:
                lo, hi = max(a.wall_extent("wall_ymax")[0], b.wall_extent("wall_ymin")[0]), \
                    min(a.wall_extent("wall_ymax")[1], b.wall_extent("wall_ymin")[1])
                if hi - lo > 0.9:
                    out.append((i, j, 1, _r(a.y1 + gy / 2), lo, hi, gy))
    return sorted(out)


def _passageways(rng, spaces: list[Space], cfg: PlanConfig) -> list[Opening]:
    walls = _shared_walls(spaces, cfg.wall_thickness[1])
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
        i, j, axis, c, lo, hi, t = walls[e]
        a, b = spaces[i], spaces[j]
        kinds = {a.kind, b.kind}
        hmin = min(a.height, b.height)
        L = hi - lo
        if "closet" in kinds:
            kind, w = "door", _uni(rng, *cfg.closet_door_width)
        elif "corridor" in kinds:
            kind = "door" if rng.random() < cfg.corridor_door_prob else "arch"
            w = _uni(rng, *cfg.door_width) if kind == "door" else _uni(rng, *cfg.corridor_arch_width)
        else:
            kind = "arch" if rng.random() < cfg.arch_prob else "door"
            w = _uni(rng, *cfg.door_width) if kind == "door" else _uni(rng, *cfg.arch_width)
        w = math.floor(min(w, L - 0.3) * 100) / 100
        if w < 0.6:
            continue
        top = min(_uni(rng, *cfg.door_top), hmin - 0.15) if kind == "door" else hmin - _uni(rng, *cfg.arch_drop)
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


def _exterior_faces(s: Space, W: float, D: float) -> list[str]:
    """The space's outer walls that are exterior walls of the footprint."""
    return [f for f, ok in (("wall_xmin", s.x0 == 0.0), ("wall_xmax", s.x1 == W),
                            ("wall_ymin", s.y0 == 0.0), ("wall_ymax", s.y1 == D)) if ok]


def _windows(rng, spaces: list[Space], W: float, D: float, te: float, glazed: bool, cfg: PlanConfig) -> list[Opening]:
    out = []
    for s in spaces:
        p_side = dict(zip(("room", "corridor", "closet"), cfg.window_prob))[s.kind]
        for face in WALL_FACES:
            if face not in _exterior_faces(s, W, D) or rng.random() >= p_side:
                continue
            out += _windows_on(rng, s, face, te, glazed, len(out), cfg)
    if not out:  # every home has daylight: a window in the largest space with an exterior wall
        for s in sorted(spaces, key=lambda s: -s.area):
            faces = _exterior_faces(s, W, D)
            if faces:
                out += _windows_on(rng, s, faces[0], te, glazed, 0, cfg, force=True)
                break
    return out


def _windows_on(rng, s: Space, face: str, te: float, glazed: bool, start: int, cfg: PlanConfig,
                force: bool = False) -> list[Opening]:
    lo, hi = s.wall_extent(face)
    L = hi - lo
    n = 2 if L > 4.0 and rng.random() < cfg.two_windows_prob else 1
    axis, plane, inward = s.wall_plane(face)
    coord = _r(plane - inward * te / 2)  # the exterior wall's centre line, outside the room
    out = []
    slot = L / n
    for k in range(n):
        wmax = min(cfg.window_width[1], slot - 0.5)
        if wmax < cfg.window_width[0]:
            break
        w = _snap(_uni(rng, cfg.window_width[0], wmax), 0.01)
        u0 = _snap(lo + k * slot + _uni(rng, 0.25, slot - w - 0.25), 0.01)
        style = rng.random()
        h = s.height
        if style < cfg.french_prob and not force:  # french window, almost to the floor
            sill, head = _uni(rng, 0.05, 0.3), h - _uni(rng, 0.1, 0.4)
        elif style < cfg.french_prob + cfg.clerestory_prob and not force:  # high clerestory window
            sill = _uni(rng, 1.4, 1.6)
            head = sill + _uni(rng, 0.4, 0.6)
        else:
            sill, head = _uni(rng, *cfg.window_sill), _uni(rng, *cfg.window_head)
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


def _lights(rng, spaces: list[Space], openings: list[Opening], cfg: PlanConfig) -> list[Light]:
    out: list[Light] = []

    def add(kind, s, face, u0, u1, v0, v1, strength, temp):
        if face == "ceiling":  # laid out on the main box (no notch): shift to the face's own corner
            mx0, my0 = s.main_box()[:2]
            u0, u1, v0, v1 = u0 + mx0 - s.x0, u1 + mx0 - s.x0, v0 + my0 - s.y0, v1 + my0 - s.y0
        out.append(Light(id=f"l{len(out)}", kind=kind, space=s.id, face=face, u0=_r(u0), u1=_r(u1), v0=_r(v0),
                         v1=_r(v1), strength=_r(strength, 1),
                         colour=tuple(_r(c, 4) for c in blackbody_rgb(temp)), temperature_k=temp))

    for s in spaces:
        mb = s.main_box()
        w, d, h = mb[2] - mb[0], mb[3] - mb[1], s.height
        kinds = ("room", "corridor", "closet")
        none_p = dict(zip(kinds, cfg.unlit_prob))[s.kind]
        r = rng.random()
        temp = _temperature(rng)
        strength = _uni(rng, *LIGHT_STRENGTH)
        spots_p = dict(zip(kinds, cfg.downlight_prob))[s.kind]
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
            n_panels = 1 if rng.random() < 1.0 - cfg.two_panels_prob else 2
            frac = math.exp(_uni(rng, math.log(cfg.panel_coverage[0]), math.log(cfg.panel_coverage[1])))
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
        if s.kind == "room" and rng.random() < cfg.wall_lamp_prob:
            for _ in range(int(rng.integers(1, 3))):
                face = WALL_FACES[int(rng.integers(4))]
                lo, hi = s.wall_extent(face)
                base = s.wall_origin(face)
                holes = [(o.lo - base, o.hi - base, o.bottom, o.top) for o in openings
                         for sid, f in zip(o.spaces, o.faces) if sid == s.id and f == face]
                holes += [(li.u0, li.u1, li.v0, li.v1) for li in out if li.space == s.id and li.face == face]
                lw, lh = _uni(rng, 0.15, 0.35), _uni(rng, 0.15, 0.4)
                vc = _uni(rng, 1.6, min(2.0, h - 0.35))
                for _try in range(10):
                    uc = _uni(rng, lo - base + 0.3 + lw / 2, hi - base - 0.3 - lw / 2)
                    if _rect_free(uc - lw / 2, uc + lw / 2, vc - lh / 2, vc + lh / 2, holes):
                        add("wall_lamp", s, face, uc - lw / 2, uc + lw / 2, vc - lh / 2, vc + lh / 2,
                            _uni(rng, LIGHT_STRENGTH[0], 30000.0), _temperature(rng))
                        break
    return out


def _extra_fixtures(rng, spaces: list[Space], openings: list[Opening], out: list[Light], cfg: PlanConfig) -> None:
    """Append the harder fixtures to `out` (ids continue after the plain ones, which keep theirs):
    per room or corridor, w.p. 0.5 one to three small downlights on the ceiling; per room w.p.
    0.35 a strip along a ceiling edge; per room w.p. 0.3 a shaded lamp on a wall. Nothing is
    placed where it would touch another fixture or an opening (10 cm gap)."""
    def add(kind, s, face, u0, u1, v0, v1, strength, temp):
        if face == "ceiling":  # laid out on the main box (no notch): shift to the face's own corner
            mx0, my0 = s.main_box()[:2]
            u0, u1, v0, v1 = u0 + mx0 - s.x0, u1 + mx0 - s.x0, v0 + my0 - s.y0, v1 + my0 - s.y0
        out.append(Light(id=f"l{len(out)}", kind=kind, space=s.id, face=face, u0=_r(u0), u1=_r(u1), v0=_r(v0),
                         v1=_r(v1), strength=_r(strength, 1),
                         colour=tuple(_r(c, 4) for c in blackbody_rgb(temp)), temperature_k=temp))

    def holes(s, face):
        got = [(li.u0, li.u1, li.v0, li.v1) for li in out if li.space == s.id and li.face == face]
        if face == "ceiling":  # in main-box coordinates, as the candidates
            mx0, my0 = s.main_box()[:2]
            got = [(u0 - (mx0 - s.x0), u1 - (mx0 - s.x0), v0 - (my0 - s.y0), v1 - (my0 - s.y0)) for u0, u1, v0, v1 in got]
        else:
            base = s.wall_origin(face)
            got += [(o.lo - base, o.hi - base, o.bottom, o.top) for o in openings
                    for sid, f in zip(o.spaces, o.faces) if sid == s.id and f == face]
        return got

    for s in spaces:
        mb = s.main_box()
        w, d, h = mb[2] - mb[0], mb[3] - mb[1], s.height
        if s.kind in ("room", "corridor") and rng.random() < cfg.small_downlight_prob:
            temp = _temperature(rng)
            for _ in range(int(rng.integers(1, 4))):
                side = _uni(rng, *SMALL_DOWNLIGHT_SIDE)
                for _try in range(10):
                    cu, cv_ = _uni(rng, 0.3, w - 0.3), _uni(rng, 0.3, d - 0.3)
                    r = (cu - side / 2, cu + side / 2, cv_ - side / 2, cv_ + side / 2)
                    if _rect_free(*r, holes(s, "ceiling")):
                        add("small_spot", s, "ceiling", *r, _uni(rng, 30000.0, LIGHT_STRENGTH[1]), temp)
                        break
        if s.kind == "room" and rng.random() < cfg.strip_prob:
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
        if s.kind == "room" and rng.random() < cfg.shaded_lamp_prob:
            face = WALL_FACES[int(rng.integers(4))]
            lo, hi = s.wall_extent(face)
            base = s.wall_origin(face)
            lw, lh = _uni(rng, 0.25, 0.4), _uni(rng, 0.2, 0.3)
            vc = _uni(rng, 1.2, min(1.7, h - 0.4))
            for _try in range(10):
                uc = _uni(rng, lo - base + 0.3 + lw / 2, hi - base - 0.3 - lw / 2)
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
            n = 1 + int(s.area > 8.0) + int(s.area > 20.0)
        return min(n, cfg.max_panos_per_space)

    def margin(s: Space) -> float:
        return min(0.5, min(s.size[:2]) / 2 - 0.1)

    def height(s: Space) -> float:
        return _snap(_uni(rng, cfg.camera_height[0], min(cfg.camera_height[1], s.height - 0.3)), 0.01)

    def free(s: Space, x: float, y: float) -> bool:
        return all(math.dist((x, y), c.position[:2]) >= cfg.camera_spacing for c in per_space[s.id])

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
            dist = _uni(rng, min(cfg.camera_wall_distance[0], reach), min(cfg.camera_wall_distance[1], reach))
            lat = (p.lo + p.hi) / 2 + _uni(rng, -cfg.camera_off_axis, cfg.camera_off_axis)
            lo, hi = s.wall_extent(face)
            lat = min(max(lat, lo + m), hi - m)
            n_coord = plane + inward * dist
            x, y = (n_coord, lat) if axis == 0 else (lat, n_coord)
            x = min(max(x, s.x0 + m), s.x1 - m)
            y = min(max(y, s.y0 + m), s.y1 - m)
            if s.inside(x, y, m) and free(s, x, y):
                add(s, x, y, p.id)
    for s in spaces:
        m = margin(s)
        for _try in range(50):
            if len(per_space[s.id]) >= target(s):
                break
            x, y = _uni(rng, s.x0 + m, s.x1 - m), _uni(rng, s.y0 + m, s.y1 - m)
            if s.inside(x, y, m) and free(s, x, y):
                add(s, x, y, None)
        if not per_space[s.id]:  # tiny spaces: the centre (of the main box: inside a notched room)
            mb = s.main_box()
            add(s, (mb[0] + mb[2]) / 2, (mb[1] + mb[3]) / 2, None)
    cams = []
    for s in spaces:
        for c in per_space[s.id]:
            cams.append(Camera(id=f"pano{len(cams):02d}", space=c.space, position=c.position, yaw=c.yaw,
                               facing=c.facing))
    return cams


def _furniture(rng, spaces: list[Space], passages: list[Opening], windows: list[Opening],
               lights: list[Light], cameras: list[Camera], cfg: PlanConfig) -> list[Furniture]:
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
                lo = s.wall_origin(li.face)
                a, b = sorted((plane, plane + inward * 0.6))
                box = (a, lo + li.u0 - 0.2, b, lo + li.u1 + 0.2) if axis == 0 else (lo + li.u0 - 0.2, a, lo + li.u1 + 0.2, b)
                keep_out.append((*box, li.v0 - 0.1))
        for c in cameras:
            if c.space == s.id:
                x, y, _ = c.position
                keep_out.append((x - 0.6, y - 0.6, x + 0.6, y + 0.6, 0.0))
        for n in s.notches:  # outdoors: nothing stands there
            keep_out.append((n[0] - 0.1, n[1] - 0.1, n[2] + 0.1, n[3] + 0.1, 0.0))
        for _ in range(int(rng.integers(cfg.furniture_per_room[0], cfg.furniture_per_room[1] + 1))):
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


# ---------------------------------------------------------------- door leaves, skirting, tilt, imperfect plans
def _seg_point_dist(p, a, b) -> float:
    """Distance (m) from point p to the segment a-b (2D)."""
    p, a, b = (np.asarray(v, dtype=np.float64) for v in (p, a, b))
    ab = b - a
    t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def _door_leaves(rng, spaces: list[Space], passages: list[Opening], cameras: list[Camera],
                 furniture: list[Furniture], cfg: PlanConfig) -> list[DoorLeaf]:
    """Per door, w.p. cfg.door_leaf_prob, a leaf hinged 2 cm inside one jamb and 5 mm off the wall
    plane, swung into one of the door's spaces: open (cfg.door_open_deg) or, w.p.
    cfg.half_open_prob, half-open (cfg.door_half_open_deg). A leaf that would come within 0.35 m
    of a panorama's centre, touch furniture or another leaf, or leave its space tries the other
    hinge and the other space; if all four fail the door has no leaf."""
    by_id = {s.id: s for s in spaces}
    out: list[DoorLeaf] = []
    placed: list[tuple[str, tuple, tuple]] = []
    for p in passages:
        if p.kind != "door" or rng.random() >= cfg.door_leaf_prob:
            continue
        half = bool(rng.random() < cfg.half_open_prob)
        ang = _r(_uni(rng, *(cfg.door_half_open_deg if half else cfg.door_open_deg)), 2)
        first, hinge_hi = int(rng.integers(2)), bool(rng.random() < 0.5)
        done = False
        for k in (first, 1 - first):
            if done:
                break
            s = by_id[p.spaces[k]]
            axis, plane, inward = s.wall_plane(p.faces[k])
            for hi_side in (hinge_hi, not hinge_hi):
                u_h = p.hi - 0.02 if hi_side else p.lo + 0.02
                length = (p.hi - p.lo) - 0.05
                n_h = plane + inward * 0.005
                du = (-1.0 if hi_side else 1.0) * math.cos(math.radians(ang)) * length
                dn = inward * math.sin(math.radians(ang)) * length

                def pt(u, n):
                    return (n, u) if axis == 0 else (u, n)

                a, b = pt(u_h, n_h), pt(u_h + du, n_h + dn)
                samples = [(a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f) for f in np.linspace(0, 1, 21)]
                ok = s.inside(*b, 0.05)
                ok = ok and all(_seg_point_dist(c.position[:2], a, b) >= 0.35 for c in cameras if c.space == s.id)
                ok = ok and not any(f.x0 - 0.05 < x < f.x1 + 0.05 and f.y0 - 0.05 < y < f.y1 + 0.05
                                    for f in furniture if f.space == s.id for x, y in samples)
                ok = ok and all(min(_seg_point_dist(q, qa, qb) for q in samples) >= 0.05
                                for sid, qa, qb in placed if sid == s.id)
                if not ok:
                    continue
                z0, z1 = 0.01, _r(p.top - 0.01)
                corners = ((_r(a[0]), _r(a[1]), z0), (_r(b[0]), _r(b[1]), z0), (_r(b[0]), _r(b[1]), z1),
                           (_r(a[0]), _r(a[1]), z1))
                out.append(DoorLeaf(id=f"d{len(out)}", passageway=p.id, space=s.id,
                                    state="half_open" if half else "open", angle_deg=ang, corners=corners))
                placed.append((s.id, a, b))
                done = True
                break
    return out


def _tilted(rng, cameras: list[Camera], cfg: PlanConfig, world_yaw: float) -> list[Camera]:
    """The cameras with hand-held pitch and roll (uniform in +-cfg.tilt_max_deg) and the home's
    world yaw."""
    out = []
    for c in cameras:
        t = math.radians(cfg.tilt_max_deg)
        pitch, roll = _r(_uni(rng, -t, t), 6), _r(_uni(rng, -t, t), 6)
        out.append(Camera(id=c.id, space=c.space, position=c.position, yaw=c.yaw, facing=c.facing, pitch=pitch,
                          roll=roll, frame_yaw=world_yaw))
    return out


def _plan_heights(rng, spaces: list[Space], cfg: PlanConfig) -> dict:
    """home.json's (floor_z, ceiling_z) per space: the true 0 and height, each off by a uniform
    draw in +-cfg.plan_height_error (empty when it is 0: the plan is exact)."""
    if cfg.plan_height_error <= 0:
        return {}
    m = cfg.plan_height_error
    return {s.id: (_r(_uni(rng, -m, m)), _r(s.height + _uni(rng, -m, m))) for s in spaces}


# ---------------------------------------------------------------- the generator
def generate_home(seed: int, index: int, cfg: PlanConfig = STANDARD) -> HomePlan:
    """The index-th home of a dataset with seed `seed`: a pure function of (seed, index, cfg)."""
    if int(seed) < 0 or int(index) < 0:
        raise ValueError(f"seed and index must be >= 0, got seed={seed}, index={index}")
    g = _rngs(seed, index)
    te = _snap(_uni(g["layout"], *cfg.exterior_thickness), 0.01)
    (W, D), boxes = _layout(g["layout"], cfg)
    hs = _heights(g["layout"], boxes, cfg)
    spaces = [Space(id=f"r{k}", kind=kind, x0=_r(p[0]), y0=_r(p[1]), x1=_r(p[2]), y1=_r(p[3]), height=h)
              for k, ((kind, p), h) in enumerate(zip(boxes, hs))]
    spaces = _notches(g["shapes"], spaces, W, D, cfg)
    thicknesses = tuple(sorted({w[6] for w in _shared_walls(spaces, cfg.wall_thickness[1])}))
    passages = _passageways(g["passageways"], spaces, cfg)
    glazed = bool(g["windows"].random() < cfg.glazed_prob)
    windows = _windows(g["windows"], spaces, W, D, te, glazed, cfg)
    materials = _materials(g["materials"], spaces, passages, windows, cfg)
    lights = _lights(g["lights"], spaces, passages + windows, cfg)
    if cfg.extra_fixtures:
        _extra_fixtures(g["fixtures"], spaces, passages + windows, lights, cfg)
    for li in lights:
        materials[li.id] = Material("emission", colour=li.colour, strength=li.strength)
    sky = _sky(g["sky"], cfg)
    cameras = _cameras(g["cameras"], spaces, passages, cfg)
    furnished = bool(g["furniture"].random() < cfg.furniture_prob)
    furniture = _furniture(g["furniture"], spaces, passages, windows, lights, cameras, cfg) if furnished else []
    for f in furniture:
        materials[f.id] = Material("diffuse", albedo=_albedo(g["furniture"], "furniture"))
    leaves = _door_leaves(g["doors"], spaces, passages, cameras, furniture, cfg)
    for d in leaves:
        materials[d.id] = Material("diffuse", albedo=_albedo(g["doors"], "furniture"))
    skirting = {}
    if g["skirting"].random() < cfg.skirting_prob:
        hk, dk = _r(_uni(g["skirting"], *cfg.skirting_height), 3), _r(_uni(g["skirting"], *cfg.skirting_depth), 3)
        skirting = {sp.id: (hk, dk) for sp in spaces}
        materials["skirting"] = Material("diffuse", albedo=_albedo(g["skirting"], "ceiling"))
    world_yaw = _r(math.radians(_uni(g["frame"], *cfg.world_yaw_deg)), 6)
    cameras = _tilted(g["tilt"], cameras, cfg, world_yaw)
    return HomePlan(id=home_id(index), seed=int(seed), index=int(index),
                    wall_thickness=max(thicknesses, default=cfg.wall_thickness[0]), exterior_thickness=te,
                    footprint=(W, D), spaces=tuple(spaces), passageways=tuple(passages), windows=tuple(windows),
                    lights=tuple(lights), furniture=tuple(furniture), cameras=tuple(cameras), materials=materials,
                    sky=sky, variant="furnished" if furnished else "plain", world_yaw=world_yaw,
                    door_leaves=tuple(leaves), skirting=skirting, plan_heights=_plan_heights(g["plan_errors"], spaces, cfg),
                    wall_thicknesses=thicknesses)
