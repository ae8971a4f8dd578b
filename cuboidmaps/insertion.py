"""Virtual-object insertion, shared by the render harness (cuboidmaps.metrics.render) and the
synthetic truth renders (cuboidmaps.datasets.synthetic.truth_renders): the objects and their
materials, the Cycles settings each object calls for (with the reasons, recorded per render),
the query camera, the shadow-catcher plane, and the bpy-side helpers that put them in a scene.

Pure Python and numpy at import; the helpers whose names start with `add_` / `set_` import bpy
at call time and run only inside a `cuboidmaps.blender` child process.

Geometry (world metres, z up; conventions of cuboidmaps.conventions):
- an object of radius r at `point` rests on the floor: its centre is floor_z + r (the caller's
  point), the shadow-catcher plane lies at floor_z;
- the camera is a pinhole at `position` looking along (yaw, pitch) with horizontal field of view
  `fov` (radians), exactly the rays of `cuboidmaps.geometry.perspective_directions` (yaw counter-
  clockwise from +x, pitch up positive, pixel centres at (j + 0.5) / W): the Blender camera is
  built from that basis, so a background cropped with `geometry` and a Cycles render line up.
"""
from __future__ import annotations

import copy
import errno
import math
import os
from dataclasses import dataclass, field

import numpy as np

from . import geometry

#: Pass index of the inserted object (its mask is the Object Index pass equal to this).
OBJECT_PASS_INDEX = 1
#: Pass index of the shadow-catcher plane.
PLANE_PASS_INDEX = 2
#: The shadow catcher's material (METHOD.md section 7, thesis A.1): a glossy BSDF of roughness 0.4.
PLANE_ROUGHNESS = 0.4
#: Half-size of the shadow-catcher plane in object radii: a light 10 degrees above the horizon
#: throws a shadow about 5.7 radii long. Not more: the plane's pixels are most of a render's cost
#: (12 radii took 1.7 times as long as 4 at 160x120; beyond the plane the background shows unshadowed).
PLANE_HALF_SIZE_RADII = 6.0


@dataclass(frozen=True)
class ObjectSpec:
    """One insertable object: its shape ("sphere" or "suzanne"), its material ("diffuse": a
    Diffuse BSDF of `albedo`; "glossy": a metallic Principled BSDF of `albedo` and `roughness`),
    and the Cycles bounces it needs with the reason for each."""

    name: str
    shape: str
    material: str
    albedo: tuple[float, float, float]
    roughness: float
    bounces: dict = field(hash=False)
    reasons: dict = field(hash=False)
    description: str = ""
    #: the denoiser by default (a job may say otherwise), and why: `cuboidmaps bench render`
    denoise: bool = False
    denoise_reason: str = ""


#: The objects the harness and the truth renders insert, by name (contract 7).
OBJECTS: dict[str, ObjectSpec] = {
    "diffuse-sphere": ObjectSpec(
        "diffuse-sphere", "sphere", "diffuse", (0.8, 0.8, 0.8), 1.0,
        bounces={"diffuse_bounces": 0, "glossy_bounces": 0, "transmission_bounces": 0,
                 "transparent_max_bounces": 0, "volume_bounces": 0, "caustics_reflective": False,
                 "caustics_refractive": False},
        reasons={"glossy_bounces": "a Diffuse BSDF has no glossy lobe: 0 glossy bounces is exact for the "
                                   "sphere; the catcher's shadow ratio is direct light, which needs none",
                 "diffuse_bounces": "0: a convex object lit by a map sees only the map (the plane is "
                                    "invisible to indirect rays): direct light is exact",
                 "caustics_reflective": "no glossy lobe on the object: no caustic path exists"},
        description="grey Lambertian sphere (albedo 0.8): the irradiance the map gives",
        denoise=True, denoise_reason="halves the object's error at 32 spp (7.0 % -> 3.9 % relative RMSE against "
                                     "512 spp; 64 spp without it: 4.8 % at 1.8 times the time)"),
    "glossy-sphere": ObjectSpec(
        "glossy-sphere", "sphere", "glossy", (0.9, 0.9, 0.9), 0.15,
        bounces={"diffuse_bounces": 0, "glossy_bounces": 2, "transmission_bounces": 0,
                 "transparent_max_bounces": 0, "volume_bounces": 0, "caustics_reflective": True,
                 "caustics_refractive": False},
        reasons={"glossy_bounces": "2: the map's light off the metal sphere onto the glossy plane and to "
                                   "the camera (the sphere itself, convex, sees only the map)",
                 "diffuse_bounces": "0: no diffuse lobe on the object, the plane is glossy",
                 "caustics_reflective": "the metal sphere focuses the map's light onto the plane"},
        description="metallic sphere (roughness 0.15): the map's detail, its lights' positions",
        denoise=False, denoise_reason="buys nothing on a mirror-like sphere (6.8 % -> 6.6 % at 32 spp) for 1.6 "
                                      "times the time"),
    "suzanne": ObjectSpec(
        "suzanne", "suzanne", "diffuse", (0.8, 0.8, 0.8), 1.0,
        bounces={"diffuse_bounces": 2, "glossy_bounces": 0, "transmission_bounces": 0,
                 "transparent_max_bounces": 0, "volume_bounces": 0, "caustics_reflective": False,
                 "caustics_refractive": False},
        reasons={"glossy_bounces": "a Diffuse BSDF has no glossy lobe",
                 "diffuse_bounces": "2: the mesh's concavities (eyes, ears) light each other",
                 "caustics_reflective": "no glossy lobe on the object"},
        description="Blender's Suzanne, diffuse grey, turned to face the camera",
        denoise=False, denoise_reason="little on the mesh's detail (9.4 % -> 8.4 % at 32 spp) for 1.8 times "
                                      "the time"),
}


def get_object(name: str) -> ObjectSpec:
    """The ObjectSpec named `name`; ValueError naming the known objects otherwise."""
    if name not in OBJECTS:
        import difflib
        near = difflib.get_close_matches(str(name), OBJECTS, n=1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise ValueError(f"unknown object {name!r}; expected one of {', '.join(OBJECTS)}{hint}")
    return OBJECTS[name]


def object_settings(name: str, samples: int, *, denoise: bool) -> dict:
    """Cycles settings for rendering object `name` at `samples` spp: {"cycles": {property:
    value}, "reasons": {property: why}}. No adaptive sampling (every method's render of a query
    then takes the same samples at the same seed: their differences are the maps', not the
    sampler's), no clamping (HDR kept), no glossy filtering."""
    spec = get_object(name)
    b = dict(spec.bounces)
    cyc = {"samples": int(samples), "use_adaptive_sampling": False, "use_denoising": bool(denoise),
           "denoiser": "OPENIMAGEDENOISE", "denoising_input_passes": "RGB_ALBEDO_NORMAL",
           "denoising_prefilter": "ACCURATE", **b,
           "max_bounces": b["diffuse_bounces"] + b["glossy_bounces"] + b["transmission_bounces"],
           "blur_glossy": 0.0, "sample_clamp_direct": 0.0, "sample_clamp_indirect": 0.0,
           "use_light_tree": True}
    reasons = dict(spec.reasons)
    reasons.update({
        "use_adaptive_sampling": "off: every map of a query gets the same samples (common random numbers)",
        "sample_clamp_indirect": "0 (off): HDR kept, a bright light's reflection is not clipped",
        "use_denoising": ("OpenImageDenoise with albedo and normal guides" if denoise else "off")
                         + (f" (the object's default: {spec.denoise_reason})" if denoise == spec.denoise else
                            " (asked by the job)"),
        "transparent_max_bounces": "no transparent surfaces",
    })
    return {"cycles": cyc, "reasons": reasons}


def merge_bounces(room_cycles: dict, name: str) -> dict:
    """Cycles properties for a room scene with object `name` in it: each bounce count the larger
    of the room's and the object's, caustics on where either needs them (a copy)."""
    spec = get_object(name)
    out = copy.deepcopy(room_cycles)
    for k, v in spec.bounces.items():
        out[k] = (bool(out.get(k)) or bool(v)) if isinstance(v, bool) else max(int(out.get(k, 0)), int(v))
    out["max_bounces"] = out["diffuse_bounces"] + out["glossy_bounces"] + out["transmission_bounces"]
    return out


# ---------------------------------------------------------------- the camera
def check_camera(camera) -> dict:
    """The job's camera as {"position": [x, y, z], "yaw", "pitch", "fov"} floats; ValueError
    naming the field that is missing or out of range."""
    if not isinstance(camera, dict):
        raise ValueError(f"camera must be a dict with position, yaw, pitch, fov; got {type(camera).__name__}")
    for k in ("position", "yaw", "pitch", "fov"):
        if k not in camera:
            raise ValueError(f"camera: missing {k!r}")
    pos = [float(c) for c in camera["position"]]
    if len(pos) != 3 or not all(math.isfinite(c) for c in pos):
        raise ValueError(f"camera.position must be 3 finite numbers, got {camera['position']!r}")
    yaw, pitch, fov = float(camera["yaw"]), float(camera["pitch"]), float(camera["fov"])
    if not (0 < fov < math.pi):
        raise ValueError(f"camera.fov must be in (0, pi) radians, got {fov}")
    if not (-math.pi / 2 < pitch < math.pi / 2):
        raise ValueError(f"camera.pitch must be in (-pi/2, pi/2) radians, got {pitch}")
    return {"position": pos, "yaw": yaw, "pitch": pitch, "fov": fov}


def camera_basis(yaw: float, pitch: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) unit vectors (3,) of the pinhole view: the basis
    `geometry.perspective_directions` uses (one definition of a view, geometry's)."""
    return geometry.view_basis(float(yaw), float(pitch))


def blender_camera_matrix(camera: dict) -> np.ndarray:
    """Blender `matrix_world` (4, 4) of a perspective camera rendering exactly the rays of
    `geometry.perspective_directions(yaw, pitch, fov, H, W)` from `position`: Blender's camera
    looks along its local -Z with +X to the right and +Y up."""
    cam = check_camera(camera)
    fwd, right, up = camera_basis(cam["yaw"], cam["pitch"])
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = right, up, -fwd
    m[:3, 3] = cam["position"]
    return m


def project(camera: dict, points, width: int, height: int) -> np.ndarray:
    """Pixel coordinates (x, y) (..., 2) of world points (..., 3) in the camera's image (pixel
    centres at k + 0.5, row 0 at the top); NaN for points behind the camera."""
    cam = check_camera(camera)
    fwd, right, up = camera_basis(cam["yaw"], cam["pitch"])
    p = np.asarray(points, dtype=np.float64) - np.asarray(cam["position"])
    z = p @ fwd
    t = math.tan(cam["fov"] / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (p @ right) / z / t
        b = (p @ up) / z / (t * height / width)
    x = (a + 1.0) * width / 2.0
    y = (1.0 - b) * height / 2.0
    out = np.stack([x, y], axis=-1)
    out[z <= 0] = np.nan
    return out


def object_yaw_to_camera(point, camera: dict) -> float:
    """World azimuth (radians) from the object towards the camera: Suzanne's face turns there."""
    cam = check_camera(camera)
    d = np.asarray(cam["position"], dtype=np.float64) - np.asarray(point, dtype=np.float64)
    return math.atan2(d[1], d[0])


# ---------------------------------------------------------------- bpy side (child processes only)
def vertex_normals(positions, faces, *, sphere: bool = False) -> np.ndarray:
    """Smooth-shading vertex normals, computed in a fixed order: (V, 3) float32 unit vectors.

    positions (V, 3) float, faces a list of vertex-index sequences (polygons, counter-clockwise
    seen from outside). sphere=True: the mesh approximates a sphere centred at the origin, so
    the normal is the exact one, position / |position|. Otherwise Blender's definition: the sum
    over the faces at a vertex of the face normal (Newell) times the face's angle at that
    vertex, normalised. Why not Blender's own: its lazily computed vertex normals differ in the
    last bits between two builds of the same mesh (about 2 % of the sphere's components, pinned
    to one core or not), and that moved lit pixels between fresh runs (docs/rendering.md)."""
    pos = np.asarray(positions, dtype=np.float64)
    if sphere:
        return (pos / np.linalg.norm(pos, axis=1, keepdims=True)).astype(np.float32)
    acc = np.zeros_like(pos)
    for n in sorted({len(f) for f in faces}):
        idx = np.array([f for f in faces if len(f) == n], dtype=np.int64)  # (F, n)
        p = pos[idx]
        nxt = np.roll(p, -1, axis=1)
        fn = np.cross(p, nxt).sum(axis=1)  # Newell: twice the area vector
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
        to_next = nxt - p
        to_prev = np.roll(p, 1, axis=1) - p
        to_next /= np.maximum(np.linalg.norm(to_next, axis=2, keepdims=True), 1e-300)
        to_prev /= np.maximum(np.linalg.norm(to_prev, axis=2, keepdims=True), 1e-300)
        angle = np.arccos(np.clip((to_next * to_prev).sum(axis=2), -1.0, 1.0))  # (F, n)
        np.add.at(acc, idx.ravel(), (angle[..., None] * fn[:, None, :]).reshape(-1, 3))  # in index order
    return (acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-300)).astype(np.float32)


def smooth_mesh_from_bmesh(name: str, bm, *, sphere: bool = False):
    """A smooth-shaded bpy mesh from `bm` (freed) whose vertex normals are `vertex_normals`'
    (free normals: a float `custom_normal` attribute on the points, Blender 5's form), so two
    builds of it render the same bytes."""
    import bpy

    mesh = bpy.data.meshes.new(name)
    bm.to_mesh(mesh)
    bm.free()
    for poly in mesh.polygons:
        poly.use_smooth = True
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    faces = [tuple(poly.vertices) for poly in mesh.polygons]
    normals = mesh.attributes.new("custom_normal", "FLOAT_VECTOR", "POINT")
    normals.data.foreach_set("vector", vertex_normals(co.reshape(-1, 3), faces, sphere=sphere).ravel())
    mesh.update()
    return mesh


def _object_material(spec: ObjectSpec):
    from . import blender

    mat = blender.empty_material(spec.name)
    nt = mat.node_tree
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    if spec.material == "diffuse":
        bsdf = nt.nodes.new("ShaderNodeBsdfDiffuse")
        bsdf.inputs["Color"].default_value = (*spec.albedo, 1.0)
        bsdf.inputs["Roughness"].default_value = 0.0
    elif spec.material == "glossy":
        bsdf = nt.nodes.new("ShaderNodeBsdfPrincipled")
        bsdf.inputs["Base Color"].default_value = (*spec.albedo, 1.0)
        bsdf.inputs["Metallic"].default_value = 1.0
        bsdf.inputs["Roughness"].default_value = spec.roughness
    else:
        raise ValueError(f"object {spec.name!r}: unknown material {spec.material!r}")
    nt.links.new(bsdf.outputs[0], out.inputs["Surface"])
    return mat


def add_object(scene, name: str, point, radius: float, camera: dict | None = None):
    """Add object `name` to a bpy scene: centred at `point` (3,) with bounding radius `radius`
    metres (a sphere of that radius; Suzanne scaled so its largest half-extent is `radius`, its
    bounding box centred on `point`, turned to face `camera`). pass_index OBJECT_PASS_INDEX.
    Returns the object."""
    import bmesh
    import bpy

    spec = get_object(name)
    bm = bmesh.new()
    if spec.shape == "sphere":
        bmesh.ops.create_uvsphere(bm, u_segments=64, v_segments=32, radius=1.0)
    else:
        bmesh.ops.create_monkey(bm)
        bmesh.ops.subdivide_edges(bm, edges=bm.edges[:], cuts=1, use_grid_fill=True, smooth=1.0)
        co = np.array([v.co[:] for v in bm.verts])
        lo, hi = co.min(axis=0), co.max(axis=0)
        centre, half = (lo + hi) / 2, float(((hi - lo) / 2).max())
        for v in bm.verts:
            v.co = [(v.co[k] - centre[k]) / half for k in range(3)]
    mesh = smooth_mesh_from_bmesh(spec.name, bm, sphere=spec.shape == "sphere")
    mesh.materials.append(_object_material(spec))
    obj = bpy.data.objects.new(spec.name, mesh)
    obj.location = [float(c) for c in point]
    obj.scale = (float(radius),) * 3
    if spec.shape == "suzanne" and camera is not None:
        # Suzanne looks along her local -y: turn -y towards the camera's azimuth
        obj.rotation_euler = (0.0, 0.0, object_yaw_to_camera(point, camera) + math.pi / 2)
    obj.pass_index = OBJECT_PASS_INDEX
    scene.collection.objects.link(obj)
    return obj


def add_shadow_catcher(scene, point, radius: float, floor_z: float):
    """A glossy (roughness 0.4) square shadow-catcher plane at z = floor_z under `point`,
    PLANE_HALF_SIZE_RADII radii on each side. Returns the object."""
    import bpy

    from . import blender

    h = PLANE_HALF_SIZE_RADII * float(radius)
    x, y = float(point[0]), float(point[1])
    mesh = bpy.data.meshes.new("catcher")
    z = float(floor_z)
    mesh.from_pydata([(x - h, y - h, z), (x + h, y - h, z), (x + h, y + h, z), (x - h, y + h, z)], [], [(0, 1, 2, 3)])
    mesh.update()
    mat = blender.empty_material("catcher")
    nt = mat.node_tree
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    bsdf = nt.nodes.new("ShaderNodeBsdfGlossy")
    bsdf.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    bsdf.inputs["Roughness"].default_value = PLANE_ROUGHNESS
    nt.links.new(bsdf.outputs[0], out.inputs["Surface"])
    mesh.materials.append(mat)
    obj = bpy.data.objects.new("catcher", mesh)
    obj.is_shadow_catcher = True
    # the map at the point already holds the floor under it: the object sees the map there, not
    # the plane (a white glossy plane reflecting the map's lights onto the object counted the
    # floor's light twice: the diffuse sphere came out 30 % brighter than physically in the room)
    obj.visible_diffuse = obj.visible_glossy = obj.visible_transmission = obj.visible_shadow = False
    obj.pass_index = PLANE_PASS_INDEX
    scene.collection.objects.link(obj)
    return obj


def add_perspective_camera(scene, camera: dict):
    """The query camera as the scene's camera (see `blender_camera_matrix`)."""
    import bpy
    from mathutils import Matrix

    cam = check_camera(camera)
    data = bpy.data.cameras.new("query")
    data.type = "PERSP"
    data.sensor_fit = "HORIZONTAL"
    data.angle = cam["fov"]
    data.clip_start = 0.01
    data.clip_end = 1000.0
    obj = bpy.data.objects.new("query", data)
    obj.matrix_world = Matrix(blender_camera_matrix(cam).tolist())
    scene.collection.objects.link(obj)
    scene.camera = obj
    return obj


def set_world_map(world, exr_path: str, strength: float, *, camera_visible: bool = False):
    """Make `world` the equirect environment map at `exr_path` (our convention: it is
    Blender's, unchanged) times `strength`, invisible to camera rays unless `camera_visible`.
    Reuses the world's Environment Texture node (only the image is swapped on a second call);
    the previous image is freed. Returns the bpy image."""
    import bpy

    world.use_nodes = True
    nt = world.node_tree
    bg = next(n for n in nt.nodes if n.bl_idname == "ShaderNodeBackground")
    env = next((n for n in nt.nodes if n.bl_idname == "ShaderNodeTexEnvironment"), None)
    if env is None:
        env = nt.nodes.new("ShaderNodeTexEnvironment")
        env.interpolation = "Linear"
        env.projection = "EQUIRECTANGULAR"
        nt.links.new(env.outputs["Color"], bg.inputs["Color"])
    old = env.image
    img = bpy.data.images.load(str(exr_path), check_existing=False)
    img.colorspace_settings.name = "Linear Rec.709"
    env.image = img
    if old is not None:
        bpy.data.images.remove(old)
    bg.inputs["Strength"].default_value = float(strength)
    world.cycles_visibility.camera = bool(camera_visible)
    # importance sampling at the map's own width (128..1024): AUTOMATIC builds a much finer
    # sampling map at every swap (measured, 160x120 at 32 spp: 2.3 CPU-s a render with a new map
    # against 0.9 at the map's width; the same map again 1.2 against 0.9)
    world.cycles.sampling_method = "MANUAL"
    world.cycles.sample_map_resolution = int(min(max(img.size[0], 128), 1024))
    return img


def apply_cycles(scene, cycles: dict) -> None:
    """Set every key of `cycles` on scene.cycles."""
    for k, v in cycles.items():
        setattr(scene.cycles, k, v)


# ---------------------------------------------------------------- jobs and their outputs
#: Bumped when what a render job writes changes: older outputs are then redone, not reused.
RENDER_VERSION = 2
#: Default Cycles seed of every insertion render (fixed: same job, same bytes; and every map of a
#: query is sampled with the same random numbers, so their differences are the maps').
SEED = 0
JOB_KEYS = ("id", "envmap", "object", "point", "radius", "floor_z", "camera", "background", "width", "height",
            "samples")
#: Optional job keys and their defaults: hdr_scale (stored units per Cycles unit: dataset.json's),
#: denoise (OpenImageDenoise on the object's colour; None = the object's default), white (PNG white point; None = from the
#: background), seed (Cycles seed), home (true_insertions: the home the object goes into).
JOB_DEFAULTS = {"hdr_scale": 1.0, "denoise": None, "white": None, "seed": SEED, "home": None}
FILES = {"composite": "composite.exr", "png": "composite.png", "mask": "mask.png", "object_exr": "object.exr",
         "shadow_exr": "shadow.exr"}
RESULT_JSON = "result.json"
#: Characters a job id may hold (it names a folder): method names such as "ni++" included.
_SAFE_ID = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.+")


def check_jobs(jobs, *, need_envmap: bool = True) -> list[dict]:
    """Validate contract-7 job dicts; returns normalised copies (floats, lists, defaults filled).
    Raises CuboidmapsError naming `jobs[i].field` for every problem found."""
    from .errors import CuboidmapsError, Problem

    problems, out, seen = [], [], set()
    if not isinstance(jobs, (list, tuple)):
        raise CuboidmapsError(None, "jobs", f"expected a list of job dicts, got {type(jobs).__name__}")
    for i, job in enumerate(jobs):
        where = f"jobs[{i}]"

        def bad(fld, msg):
            problems.append(Problem(None, f"{where}.{fld}", msg))

        if not isinstance(job, dict):
            problems.append(Problem(None, where, f"expected a dict, got {type(job).__name__}"))
            continue
        missing = [k for k in JOB_KEYS if k not in job and not (k == "envmap" and not need_envmap)]
        if missing:
            bad(missing[0], f"missing (a job needs {', '.join(JOB_KEYS)})")
            continue
        j = {**JOB_DEFAULTS, **job}
        jid = str(j["id"])
        if not jid or not set(jid) <= _SAFE_ID or jid.startswith("."):
            bad("id", f"{jid!r}: use letters, digits, '-', '_', '.' and '+' (it names a folder)")
        elif jid in seen:
            bad("id", f"{jid!r} repeated")
        seen.add(jid)
        if j["object"] not in OBJECTS:
            bad("object", f"unknown object {j['object']!r}; expected one of {', '.join(OBJECTS)}")
        for k in ("envmap", "background"):
            if j.get(k) is not None and not os.path.isfile(j[k]):
                bad(k, f"{j[k]}: file not found")
        if need_envmap and j.get("envmap") is None:
            bad("envmap", "missing (the environment map to light the object with)")
        try:
            pt = [float(c) for c in j["point"]]
            if len(pt) != 3 or not all(math.isfinite(c) for c in pt):
                raise ValueError
        except (TypeError, ValueError):
            bad("point", f"expected 3 finite numbers, got {j['point']!r}")
            continue
        for k in ("radius", "hdr_scale"):
            if not (isinstance(j[k], (int, float)) and math.isfinite(j[k]) and j[k] > 0):
                bad(k, f"must be a number > 0, got {j[k]!r}")
        if not (isinstance(j["floor_z"], (int, float)) and math.isfinite(j["floor_z"])):
            bad("floor_z", f"must be a finite number, got {j['floor_z']!r}")
        elif isinstance(j["radius"], (int, float)) and pt[2] - j["radius"] < j["floor_z"] - 1e-6:
            bad("point", f"the object's bottom {pt[2] - j['radius']:.4f} m is below the floor {j['floor_z']} m")
        for k in ("width", "height", "samples"):
            if isinstance(j[k], bool) or not isinstance(j[k], int) or j[k] < 1:
                bad(k, f"must be an integer >= 1, got {j[k]!r}")
        try:
            cam = check_camera(j["camera"])
        except ValueError as e:
            bad("camera", str(e))
            continue
        j.update(id=jid, point=pt, radius=float(j["radius"]), floor_z=float(j["floor_z"]), camera=cam,
                 hdr_scale=float(j["hdr_scale"]), seed=int(j["seed"]),
                 denoise=bool(getattr(OBJECTS.get(j["object"]), "denoise", False)) if j["denoise"] is None
                 else bool(j["denoise"]),
                 envmap=None if j.get("envmap") is None else str(j["envmap"]),
                 background=None if j["background"] is None else str(j["background"]))
        out.append(j)
    if problems:
        raise CuboidmapsError.from_problems(problems)
    return out


def file_digest(path) -> str | None:
    """sha256 (16 hex) of a file's bytes, None for None."""
    if path is None:
        return None
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def job_digest(job: dict, kind: str) -> str:
    """What makes two renders the same: the normalised job (paths excluded), its input files'
    bytes, the renderer `kind` ("harness" / "physical") and RENDER_VERSION."""
    from .provenance import config_digest

    body = {k: v for k, v in job.items() if k not in ("envmap", "background")}
    body.update(envmap_bytes=file_digest(job.get("envmap")), background_bytes=file_digest(job.get("background")),
                kind=kind, version=RENDER_VERSION)
    return config_digest(body)


def job_paths(out_dir, job_id: str) -> dict:
    """{result key: path} of one job's files under out_dir/<id>/ (FILES plus "result_json")."""
    from pathlib import Path

    d = Path(out_dir) / job_id
    return {**{k: d / v for k, v in FILES.items()}, "result_json": d / RESULT_JSON}


def cached_result(out_dir, job: dict, digest: str) -> dict | None:
    """The result dict of a finished earlier render of the same job (same digest, every file
    present), else None: result.json is written last, so its presence means the rest is whole."""
    import json

    paths = job_paths(out_dir, job["id"])
    try:
        res = json.loads(paths["result_json"].read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if res.get("digest") != digest or not all(paths[k].is_file() for k in FILES):
        return None
    return {**res, **{k: str(paths[k]) for k in FILES}, "cached": True}


def tone_png(rgb: np.ndarray, white: float) -> np.ndarray:
    """(H, W, 3) linear -> uint8 RGB for people: clip(x / white, 0, 1) ** (1 / 2.2), the
    dataset's LDR rule (labeling.model_inputs), with one white point per query."""
    x = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float32), nan=0.0, posinf=white) / white, 0.0, 1.0)
    return np.rint(255.0 * x ** (1.0 / 2.2)).astype(np.uint8)


def white_point(image: np.ndarray, percentile: float = 99.0) -> float:
    """The `percentile` of an image's channel means (a light in view saturates, the room keeps
    its contrast): the PNG white point of a query. 1.0 for a black image."""
    lum = np.asarray(image, dtype=np.float32).mean(axis=-1)
    w = float(np.percentile(lum, percentile)) if lum.size else 0.0
    return w if w > 0 and math.isfinite(w) else 1.0


def write_outputs(out_dir, job: dict, digest: str, *, composite: np.ndarray, object_rgba: np.ndarray,
                  shadow: np.ndarray, alpha: np.ndarray, white: float, seconds: float, settings: dict,
                  extra: dict | None = None) -> dict:
    """Write one job's files (EXRs float32 in stored units, PNGs, result.json last, each
    atomically) and return the contract-7 result dict.

    composite: (H, W, 3) linear; object_rgba: (H, W, 4) premultiplied object with coverage;
    shadow: (H, W, 3) shadow ratio; alpha: (H, W) coverage in [0, 1] (the mask is round(255 a));
    extra: more JSON-able keys for the result (e.g. paths of further files already written)."""
    import cv2

    from . import durable, hdrio, schema

    paths = job_paths(out_dir, job["id"])
    d = paths["result_json"].parent
    d.mkdir(parents=True, exist_ok=True)
    hdrio.write_rgb(paths["composite"], composite)
    hdrio.write_exr(paths["object_exr"], {"RGBA": object_rgba})
    hdrio.write_rgb(paths["shadow_exr"], shadow)
    for key, img in (("png", tone_png(composite, white)[..., ::-1]),
                     ("mask", np.rint(255.0 * np.clip(alpha, 0.0, 1.0)).astype(np.uint8))):
        with durable.atomic_path(paths[key], suffix=".png") as tmp:  # fsynced, renamed; removed on failure
            if not cv2.imwrite(str(tmp), img):
                raise OSError(errno.EIO, "cannot write the PNG (full disk?)", str(paths[key]))
    res = {"id": job["id"], **{k: str(paths[k]) for k in FILES}, "seconds": round(float(seconds), 4),
           "settings": settings, "white": white, "digest": digest, **(extra or {})}
    schema.write_json(paths["result_json"], res)
    return res
