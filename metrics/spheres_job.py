"""The bpy side of the sphere protocols (metrics.spheres): runs only in a `cuboidmaps.blender`
child process, one child per batch of environment maps (Blender's start-up costs seconds).

The scene is built once per protocol and per sphere material; only the world's image changes
between maps. Every render is written as our RGBA EXR (float32, alpha = Cycles' coverage),
atomically, so an interrupted batch leaves only whole files behind (the driver's cache).
"""
from __future__ import annotations

import os
import time

import numpy as np

from cuboidmaps import blender, hdrio


def _world_from_map(world, exr_path: str):
    """World lit by an equirect map exactly as the protocols' scripts wire it: Texture
    Coordinate (Generated) -> Mapping (no rotation) -> Environment Texture -> Background. Our
    world-aligned equirect convention is Blender's own, so the map goes in unchanged. Returns the
    Environment Texture node (the batch swaps its image per map)."""
    import bpy

    nt = world.node_tree
    bg = next(n for n in nt.nodes if n.bl_idname == "ShaderNodeBackground")
    bg.inputs["Strength"].default_value = 1.0
    coord = nt.nodes.new("ShaderNodeTexCoord")
    mapping = nt.nodes.new("ShaderNodeMapping")
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    nt.links.new(coord.outputs["Generated"], mapping.inputs["Vector"])
    nt.links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    nt.links.new(env.outputs["Color"], bg.inputs["Color"])
    env.image = _load_map(exr_path)
    return env


def _load_map(exr_path: str):
    import bpy

    img = bpy.data.images.load(str(exr_path), check_existing=False)
    img.colorspace_settings.name = "Non-Color"  # the values as stored: scene-linear, no transform
    return img


def _principled(name: str, p: dict):
    """A material with one Principled BSDF (Blender 5 socket names; the scripts' 'Specular' is
    'Specular IOR Level' now, the same F0 at IOR 1.5)."""
    mat = blender.empty_material(name)
    nt = mat.node_tree
    bsdf = nt.nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.inputs["Base Color"].default_value = tuple(p["base_color"]) + (1.0,)
    bsdf.inputs["Metallic"].default_value = p["metallic"]
    bsdf.inputs["Roughness"].default_value = p["roughness"]
    bsdf.inputs["Specular IOR Level"].default_value = p["specular"]
    bsdf.inputs["IOR"].default_value = p["ior"]
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


def _diffuse(name: str, rgb):
    mat = blender.empty_material(name)
    nt = mat.node_tree
    d = nt.nodes.new("ShaderNodeBsdfDiffuse")
    d.inputs["Color"].default_value = tuple(rgb) + (1.0,)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(d.outputs["BSDF"], out.inputs["Surface"])
    return mat


def _uv_sphere(name: str, location, radius: float, segments: int, rings: int, subdivision: int):
    """A smooth sphere: the StyleLight scripts' create_smooth_sphere (a UV sphere of `segments` x
    `rings` under `subdivision` Catmull-Clark levels), built so that two builds are the same bytes.

    Blender's subdivision is not repeatable (three fresh builds of the same subdivided 64 x 32
    sphere gave three different vertex hashes: the evaluation is threaded), and neither are its
    lazily computed normals (docs/rendering.md); either moved lit pixels between fresh runs. So the
    UV sphere is built directly at the subdivided density (`segments` x 2^subdivision by `rings`
    x 2^subdivision, bmesh's create_uvsphere) with the exact sphere's normals as free normals
    (`insertion.smooth_mesh_from_bmesh`): the same smooth sphere to the eye, its silhouette on the
    true sphere rather than Catmull-Clark's slightly shrunken one."""
    import bmesh
    import bpy

    from cuboidmaps.insertion import smooth_mesh_from_bmesh

    density = 2 ** int(subdivision)
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=int(segments) * density, v_segments=int(rings) * density,
                              radius=radius)
    obj = bpy.data.objects.new(name, smooth_mesh_from_bmesh(name, bm, sphere=True))
    obj.location = tuple(location)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _set_cycles(sc, s: dict) -> None:
    c = s["cycles"]
    sc.cycles.samples = int(c["samples"])
    sc.cycles.use_denoising = bool(c["denoise"])
    if c["denoise"]:
        sc.cycles.denoiser = "OPENIMAGEDENOISE"
    for k in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
              "volume_bounces", "transparent_max_bounces"):
        setattr(sc.cycles, k, int(c[k]))
    sc.cycles.use_adaptive_sampling = bool(c["adaptive_sampling"])
    sc.cycles.use_light_tree = bool(c["light_tree"])
    sc.render.film_transparent = bool(s["film_transparent"])
    sc.view_settings.view_transform = "Standard"
    sc.render.use_persistent_data = True  # keep the BVH and kernels between the batch's renders


def _stylelight_scene(sc, s: dict):
    """The sphere at the origin and the 85 mm camera at (0, -16, 2) tracking it, depth of field
    focused on it (the scripts' set_camera_params). Returns the sphere object."""
    import bpy

    sph = s["sphere"]
    obj = _uv_sphere("sphere", (0.0, 0.0, 0.0), sph["radius"], sph["segments"], sph["rings"], sph["subdivision"])
    cam_s = s["camera"]
    data = bpy.data.cameras.new("camera")
    data.lens = cam_s["lens"]
    data.sensor_fit = "HORIZONTAL"
    data.sensor_width = cam_s["sensor_width"]
    data.sensor_height = cam_s["sensor_height"]
    data.dof.use_dof = True
    data.dof.focus_object = obj
    data.dof.aperture_fstop = cam_s["fstop"]
    data.dof.aperture_blades = cam_s["blades"]
    cam = bpy.data.objects.new("camera", data)
    cam.location = tuple(cam_s["location"])
    sc.collection.objects.link(cam)
    track = cam.constraints.new(type="TRACK_TO")
    track.target = obj
    track.track_axis = "TRACK_NEGATIVE_Z"
    track.up_axis = "UP_Y"
    sc.camera = cam
    return obj


def _weber_scene(sc, s: dict):
    """Nine diffuse spheres in a 3 x 3 grid resting on a diffuse plane, an orthographic camera
    looking straight down. Returns the list of objects."""
    import bpy
    from mathutils import Vector

    g = s["grid"]
    r = g["radius"]
    sphere_mat = _diffuse("sphere", g["sphere_albedo"])
    objs = []
    for i, x in enumerate(g["centres"]):
        for j, y in enumerate(g["centres"]):
            o = _uv_sphere(f"sphere_{i}{j}", (x, y, r), r, g["segments"], g["rings"], g["subdivision"])
            o.data.materials.append(sphere_mat)
            objs.append(o)
    half = g["plane_size"] / 2.0
    mesh = bpy.data.meshes.new("plane")
    mesh.from_pydata([(-half, -half, 0.0), (half, -half, 0.0), (half, half, 0.0), (-half, half, 0.0)], [],
                     [(0, 1, 2, 3)])
    plane = bpy.data.objects.new("plane", mesh)
    sc.collection.objects.link(plane)
    plane.data.materials.append(_diffuse("plane", g["plane_albedo"]))
    cam_s = s["camera"]
    data = bpy.data.cameras.new("camera")
    data.type = "ORTHO"
    data.ortho_scale = cam_s["ortho_scale"]
    data.clip_end = 1000.0
    cam = bpy.data.objects.new("camera", data)
    cam.location = Vector(cam_s["location"])  # looking down -z: the default camera orientation
    sc.collection.objects.link(cam)
    sc.camera = cam
    return objs + [plane]


def _render_rgba(sc, out_path: str) -> None:
    """Render the scene and write (H, W, 4) float32 RGBA to out_path (via a temporary
    multilayer EXR beside it)."""
    import bpy

    tmp = f"{out_path}.blender-{os.getpid()}.exr"
    blender.set_multilayer_exr_output(sc, tmp)
    bpy.ops.render.render(write_still=True)
    parts = hdrio.read_exr(tmp)
    rgba = next(a for chans in parts.values() for a in chans.values() if a.ndim == 3 and a.shape[2] == 4)
    hdrio.write_exr(out_path, {"RGBA": np.asarray(rgba, dtype=np.float32)})
    os.unlink(tmp)


def render_batch(protocol: str, settings: dict, items: list) -> dict:
    """Render every item's spheres: items = [{"envmap": EXR path, "outputs": {sphere: EXR path}}];
    settings = spheres.protocol_settings(...) (resolution, Cycles, scene, materials). Renders
    map by map, every sphere of a map before the next map. Returns {"renders": n, "seconds",
    "blender": version string}."""
    import bpy

    t0 = time.perf_counter()
    sc = blender.new_scene(settings["width"], settings["height"], samples=settings["cycles"]["samples"],
                           seed=settings["cycles"]["seed"])
    _set_cycles(sc, settings)
    env = _world_from_map(sc.world, items[0]["envmap"])
    if protocol == "stylelight":
        target = _stylelight_scene(sc, settings)
        materials = {name: _principled(name, p) for name, p in settings["materials"].items()}
    else:
        _weber_scene(sc, settings)
        target, materials = None, {"spheres": None}
    # Any change to the world costs seconds per render in Cycles (measured: ~4 s at 96 x 54,
    # against ~0.6 s for a material swap), so the map is the outer loop: one world change per map.
    n = 0
    for k, it in enumerate(items):
        if k:
            old = env.image
            env.image = _load_map(it["envmap"])
            bpy.data.images.remove(old)
        for sphere, mat in materials.items():
            out = it["outputs"].get(sphere)
            if out is None:
                continue
            if target is not None:
                target.data.materials.clear()
                target.data.materials.append(mat)
            _render_rgba(sc, out)
            n += 1
    return {"renders": n, "seconds": time.perf_counter() - t0, "blender": bpy.app.version_string}
