"""Blender jobs that pin the conventions by rendering (run through blender.run_job; bpy is
imported only inside the functions, in the child process).

- `render_markers`: small emissive spheres in given world directions, seen by an equirect camera
  with a given pose: where each lands in the image checks pixel <-> direction and the pose.
- `render_world_map`: a panorama used as Blender's world (environment texture, equirect), seen
  by an equirect camera with identity rotation: it must reproduce the panorama unchanged.
"""
from __future__ import annotations

import os

import numpy as np

from . import blender, hdrio


def render_markers(out: str, width: int, height: int, camera_to_world: list, markers: list,
                   distance: float = 5.0, size: float = 0.6) -> dict:
    """Emissive spheres at `distance` metres along world directions. markers: [{"direction": [x, y, z] (world), "color": [r, g, b]}]. Writes out (our RGB EXR)."""
    import bpy

    sc = blender.new_scene(width, height, samples=64, seed=0)  # enough for exact edge coverage
    sc.cycles.filter_width = 0.01
    sc.cycles.max_bounces = 0
    cam = blender.add_equirect_camera(sc, camera_to_world)
    origin = np.asarray(camera_to_world, dtype=float)[:3, 3]
    for i, mk in enumerate(markers):
        d = np.asarray(mk["direction"], dtype=float)
        d /= np.linalg.norm(d)
        # spheres, not cubes: a cube seen off-axis projects asymmetrically about its centre
        bpy.ops.mesh.primitive_uv_sphere_add(radius=size / 2, segments=48, ring_count=24,
                                             location=tuple(origin + distance * d))
        obj = bpy.context.active_object
        obj.data.materials.append(blender.emission_material(f"m{i}", mk["color"]))
    rgb = _render_rgb(sc, out)
    return {"camera": cam.name, "shape": list(rgb.shape)}


def render_world_map(out: str, world_exr: str, width: int, height: int) -> dict:
    """Render `world_exr` as the world background through an identity-rotation equirect camera."""
    import bpy

    sc = blender.new_scene(width, height, samples=1, seed=0)
    sc.cycles.filter_width = 0.01
    nt = sc.world.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    tex = nt.nodes.new("ShaderNodeTexEnvironment")
    tex.image = bpy.data.images.load(world_exr)
    tex.interpolation = "Closest"
    bg = nt.nodes.new("ShaderNodeBackground")
    wo = nt.nodes.new("ShaderNodeOutputWorld")
    nt.links.new(tex.outputs["Color"], bg.inputs["Color"])
    nt.links.new(bg.outputs["Background"], wo.inputs["Surface"])
    blender.add_equirect_camera(sc, np.eye(4).tolist())
    rgb = _render_rgb(sc, out)
    return {"shape": list(rgb.shape)}


def _render_rgb(scene, out: str) -> np.ndarray:
    """Render the scene, keep its Combined pass as our one-part RGB EXR at `out`."""
    import bpy

    tmp = out + ".blender.exr"
    blender.set_multilayer_exr_output(scene, tmp)
    bpy.ops.render.render(write_still=True)
    rgb = hdrio.read_rgb(tmp)
    hdrio.write_rgb(out, rgb)
    os.unlink(tmp)
    return rgb
