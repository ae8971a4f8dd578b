"""A cuboid map as an emission-only Cycles scene, rendered with the project's equirect camera
(run through `blender.run_job`; bpy is imported only inside the function, in the child).

The scene: six inward-facing quads emitting their ambient, each light a quad emitting its
strength, `light_offset` metres inside its face (no z-fighting), no bounces, box pixel filter
of width 1 (a pixel is the plain average over its area, as `cuboidmap.render_envmap` defines
it). Camera rays then return exactly the emitted value (Emission strength s, colour c renders
s * c in the Combined pass), so the only noise is where a pixel straddles an edge.
"""
from __future__ import annotations

import os

import numpy as np

from . import blender, conventions as cv, hdrio
from .cuboidmap import FACE_AXES, FACE_NORMAL, CuboidMap


def _quad(face: str, half: np.ndarray, center, extent, inset: float) -> np.ndarray:
    """(4, 3) cuboid-local corners of a rectangle on `face`, `inset` metres inside the box,
    ordered so that the quad's normal points into the box."""
    n, sgn = FACE_NORMAL[face]
    sa, ta = FACE_AXES[face]
    hs, ht = extent[0] / 2, extent[1] / 2
    pts = []
    for ds, dt in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        q = np.zeros(3)
        q[n] = sgn * (half[n] - inset)
        q[sa] = center[0] + ds * hs
        q[ta] = center[1] + dt * ht
        pts.append(q)
    pts = np.array(pts)
    normal = np.cross(pts[1] - pts[0], pts[2] - pts[0])
    if normal[n] * sgn > 0:  # pointing out of the box: reverse the winding
        pts = pts[::-1]
    return pts


def _emitter(name: str, corners_world: np.ndarray, rgb):
    import bpy

    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, c)) for c in corners_world], [], [(0, 1, 2, 3)])
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    rgb = np.asarray(rgb, dtype=np.float64)
    peak = float(rgb.max())
    colour = rgb / peak if peak > 0 else np.zeros(3)
    obj.data.materials.append(blender.emission_material(name, colour, strength=peak))
    return obj


def render_cuboid_frames(cuboid: dict, points: list, out_dir: str, width: int, height: int,
                         samples: int = 32, yaw: float = 0.0, light_offset: float = 1e-3,
                         filter_width: float = 1.0, seed: int = 0) -> dict:
    """Render the cuboid map (its JSON form) from each world point (equirect, pose
    `conventions.pose_from_position_yaw(point, yaw)`) to out_dir/frame_NNNN.exr (our RGB EXR,
    float32). Returns {"frames": [paths], "seconds": float}."""
    import time

    import bpy

    t0 = time.perf_counter()
    cmap = CuboidMap.from_json(cuboid)
    sc = blender.new_scene(width, height, samples=samples, seed=seed)
    sc.cycles.max_bounces = 0
    sc.cycles.use_adaptive_sampling = False
    sc.cycles.pixel_filter_type = "BOX"
    sc.cycles.filter_width = float(filter_width)
    sc.view_settings.view_transform = "Standard"
    half = cmap.half
    for face in cv.FACE_NAMES:
        q = _quad(face, half, (0.0, 0.0), cmap.face_extent(face), 0.0)
        _emitter(f"face_{face}", cmap.to_world(q), cmap.ambient[face])
    for i, lt in enumerate(cmap.lights):
        q = _quad(lt.face, half, lt.center, lt.extent, light_offset * (1 + 0.01 * i))
        _emitter(f"light_{i}", cmap.to_world(q), lt.strength)
    cam = blender.add_equirect_camera(sc, np.eye(4))
    os.makedirs(out_dir, exist_ok=True)
    frames = []
    from mathutils import Matrix

    for k, pt in enumerate(points):
        pose = cv.pose_from_position_yaw(pt, yaw)
        cam.matrix_world = Matrix(cv.blender_camera_matrix_from_pose(pose).tolist())
        tmp = os.path.join(out_dir, f".frame_{k:04d}.blender.exr")
        blender.set_multilayer_exr_output(sc, tmp)
        bpy.ops.render.render(write_still=True)
        path = os.path.join(out_dir, f"frame_{k:04d}.exr")
        hdrio.write_rgb(path, hdrio.read_rgb(tmp))
        os.unlink(tmp)
        frames.append(path)
    return {"frames": frames, "seconds": time.perf_counter() - t0}
