"""Tiny analytic datasets for tests (no Blender): two box rooms joined by a door, with
panoramas whose depth is exact (ray-box intersection) and whose colour is a smooth function of
direction. Every stage's tests can build one in a temporary folder in milliseconds.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import conventions as cv
from . import geometry, hdrio, schema

#: Two rooms side by side along x, sharing the wall x = 4 (zero thickness), with a door.
TINY_HOME = {
    "format_version": cv.FORMAT_VERSION,
    "home_id": "h0000",
    "floors": [{
        "id": "f0",
        "rooms": [
            {"id": "r0", "kind": "room", "polygon": [[0, 0], [4, 0], [4, 3], [0, 3], [0, 0]],
             "floor_z": 0.0, "ceiling_z": 2.6},
            {"id": "r1", "kind": "room", "polygon": [[4, 0], [7, 0], [7, 3], [4, 3], [4, 0]],
             "floor_z": 0.0, "ceiling_z": 2.6},
        ],
        "passageways": [{"id": "d0", "kind": "door", "rooms": ["r0", "r1"],
                         "segment": [[4, 1.0], [4, 1.9]], "bottom_z": 0.0, "top_z": 2.1, "thickness": 0.0}],
        "windows": [{"id": "w0", "room": "r0", "segment": [[1, 0], [2.5, 0]], "sill_z": 0.9, "head_z": 2.0}],
    }],
    "panoramas": [{"id": "k0", "floor": "f0", "room": "r0"}, {"id": "k1", "floor": "f0", "room": "r1"}],
}
TINY_CAMERAS = {"k0": ((2.0, 1.5, 1.5), 0.0), "k1": ((5.5, 1.5, 1.4), 0.7)}


def dataset_meta_json(name: str = "tiny") -> dict:
    return {"format_version": cv.FORMAT_VERSION, "name": name, "source": "synthetic", "units": cv.UNITS,
            "hdr_scale": 1.0, "thresholds": schema.Thresholds().__dict__.copy()}


def box_panorama(room_min, room_max, camera_to_world, height: int, width: int, *, openings=(), lights=()):
    """(rgb (H, W, 3) float32, depth (H, W) float32) of a camera inside an axis-aligned box:
    depth is the exact distance to the box wall along each ray; colour = 500 + 400 * |d| per
    axis of the world direction (smooth, positive).

    openings: [(exit_face, lo (3,), hi (3,), beyond)] — where a ray leaves through `exit_face`
    (0..5 as geometry.ray_box) at a point inside the box lo..hi, it goes on: `beyond` is None
    (outdoors: depth inf, sky colour 2000) or (box_min, box_max) of the room behind, or
    (box_min, box_max, lights) with that room's lights (as `lights`), which the opening shows.
    lights: [(exit_face, lo (3,), hi (3,), rgb (3,))] — rectangles on the box's faces that show
    `rgb` (an emitter flush with the face: depth unchanged).
    """
    o, d = geometry.equirect_rays(height, width, camera_to_world, dtype=np.float64)
    _, t_exit, _, face = geometry.ray_box(o, d, room_min, room_max)
    rgb = (500.0 + 400.0 * np.abs(d)).astype(np.float32)
    depth = t_exit.copy()
    p_exit = o + d * t_exit[..., None]
    for exit_face, lo, hi, value in lights:
        on = (face == exit_face) & np.all((p_exit >= np.asarray(lo) - 1e-9) & (p_exit <= np.asarray(hi) + 1e-9), axis=-1)
        rgb[on] = np.asarray(value, dtype=np.float32)
    for exit_face, lo, hi, beyond in openings:
        p = o + d * t_exit[..., None]
        through = (face == exit_face) & np.all((p >= np.asarray(lo) - 1e-9) & (p <= np.asarray(hi) + 1e-9), axis=-1)
        if beyond is None:
            depth[through] = np.inf
            rgb[through] = 2000.0
        else:
            _, t2, _, face2 = geometry.ray_box(o, d, beyond[0], beyond[1])
            depth[through] = t2[through]
            rgb[through] *= 0.5
            p2 = o + d * t2[..., None]
            for exit2, lo2, hi2, value in (beyond[2] if len(beyond) > 2 else ()):
                on = through & (face2 == exit2) & np.all((p2 >= np.asarray(lo2) - 1e-9)
                                                         & (p2 <= np.asarray(hi2) + 1e-9), axis=-1)
                rgb[on] = np.asarray(value, dtype=np.float32)
    return rgb, depth.astype(np.float32)


#: A ceiling panel in r0 (1 x 0.8 m centred at (2, 1.5), warm) and a wall lamp on r1's far wall.
TINY_LIGHTS = {
    "r0": [(5, (1.5, 1.1, 2.6), (2.5, 1.9, 2.6), (36000.0, 30000.0, 24000.0))],
    "r1": [(1, (7, 1.2, 1.5), (7, 1.8, 2.0), (20000.0, 20000.0, 20000.0))],
}
#: Openings of the tiny home, per room: the door on x = 4 and the window on y = 0 of r0.
TINY_OPENINGS = {
    "r0": [(1, (4, 1.0, 0.0), (4, 1.9, 2.1), ((4, 0, 0), (7, 3, 2.6))),
           (2, (1, 0, 0.9), (2.5, 0, 2.0), None)],
    "r1": [(0, (4, 1.0, 0.0), (4, 1.9, 2.1), ((0, 0, 0), (4, 3, 2.6)))],
}
#: The room behind the door of each room of the tiny home (TINY_OPENINGS), whose lights it shows.
TINY_BEYOND = {"r0": "r1", "r1": "r0"}


def make_tiny_dataset(root: str | Path, *, height: int = 32, width: int = 64, homes: int = 1,
                      with_lights: bool = True) -> Path:
    """Write a valid tiny dataset (dataset.json, homes/h000k/...) under `root`; returns root.
    With `with_lights`, r0 has a ceiling panel and r1 a wall lamp (TINY_LIGHTS), each seen through
    the door from the other room too."""
    root = Path(root)
    schema.write_json(root / schema.DATASET_JSON, dataset_meta_json())
    for h in range(homes):
        home = dict(TINY_HOME, home_id=f"h{h:04d}")
        hd = root / schema.HOMES_DIR / home["home_id"]
        schema.write_json(hd / schema.HOME_JSON, home)
        rooms = {r["id"]: r for r in home["floors"][0]["rooms"]}
        for ref in home["panoramas"]:
            pos, yaw = TINY_CAMERAS[ref["id"]]
            pose = cv.pose_from_position_yaw(pos, yaw)
            room = rooms[ref["room"]]
            poly = np.asarray(room["polygon"], dtype=float)
            lo = [poly[:, 0].min(), poly[:, 1].min(), room["floor_z"]]
            hi = [poly[:, 0].max(), poly[:, 1].max(), room["ceiling_z"]]
            openings = [(f, a, b, beyond if beyond is None or not with_lights
                         else (*beyond, TINY_LIGHTS[TINY_BEYOND[ref["room"]]]))
                        for f, a, b, beyond in TINY_OPENINGS[ref["room"]]]
            rgb, depth = box_panorama(lo, hi, pose, height, width, openings=openings,
                                      lights=TINY_LIGHTS[ref["room"]] if with_lights else ())
            pd = hd / schema.PANOS_DIR / ref["id"]
            hdrio.write_rgb(pd / schema.RGB_EXR, rgb)
            hdrio.write_depth(pd / schema.DEPTH_EXR, depth)
            schema.write_json(pd / schema.POSE_JSON, schema.pose_json(pose))
    return root
