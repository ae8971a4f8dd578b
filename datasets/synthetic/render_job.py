"""The bpy side of `cuboidmaps synth`: build one home in Blender and render its panoramas.

Runs only inside a `cuboidmaps.blender` child process (the executor starts one per home);
bpy is imported at call time. `render_home` is a pure function of its arguments: it writes
the home into a temporary folder next to its final place and renames it into place when every
file is written, so a home folder under its final name is always complete.

Per panorama it writes rgb.exr ((H, W, 3) float32, stored units = Cycles radiance times
HDR_SCALE), depth.exr ((H, W) float32 metres along the ray), faces.exr ((H, W) float32 channel
"id": the legend id of the surface each pixel shows, exact integers), pose.json and
render.json (the Cycles settings and why). Per home: home.json and truth.json.
"""
from __future__ import annotations

import errno
import os
import shutil
import time
from pathlib import Path

import numpy as np

from cuboidmaps import blender, hdrio, schema
from cuboidmaps import conventions as cv

from . import progress
from . import scene as sc_mod
from . import settings as settings_mod
from .plan import HDR_SCALE, HomePlan, Material, PlanConfig, generate_home

#: Name of the face-index mask file and its channel.
FACES_EXR = "faces.exr"
FACES_CHANNEL = "id"
RENDER_JSON = "render.json"
TMP_PREFIX = progress.TMP_PREFIX


def panorama_seed(seed: int, index: int, k: int) -> int:
    """Cycles' seed for the k-th panorama of home `index`: fixed, distinct per panorama."""
    return int(np.random.SeedSequence([int(seed), int(index), 1000 + int(k)]).generate_state(1)[0] & 0x7FFFFFFF)


# ---------------------------------------------------------------- materials and meshes
def _material(name: str, mat: Material):
    """A bpy material for a plan Material (emission in renderer units: stored / HDR_SCALE)."""
    if mat.kind == "emission":
        rgb = [c * mat.strength / HDR_SCALE for c in mat.colour]
        m = blender.emission_material(name, rgb, 1.0)
        m.cycles.emission_sampling = "FRONT"
        return m
    m = blender.empty_material(name)
    nt = m.node_tree
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    if mat.kind == "diffuse":
        bsdf = nt.nodes.new("ShaderNodeBsdfDiffuse")
        bsdf.inputs["Color"].default_value = (*mat.albedo, 1.0)
        bsdf.inputs["Roughness"].default_value = 0.0
    elif mat.kind == "glossy":
        bsdf = nt.nodes.new("ShaderNodeBsdfPrincipled")
        bsdf.inputs["Base Color"].default_value = (*mat.albedo, 1.0)
        bsdf.inputs["Roughness"].default_value = mat.roughness
        bsdf.inputs["IOR"].default_value = 1.5
    elif mat.kind == "opening":
        bsdf = nt.nodes.new("ShaderNodeBsdfTransparent")
        bsdf.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    elif mat.kind == "thin_glass":
        tr = nt.nodes.new("ShaderNodeBsdfTransparent")
        tr.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        gl = nt.nodes.new("ShaderNodeBsdfGlossy")
        gl.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        gl.inputs["Roughness"].default_value = 0.0
        bsdf = nt.nodes.new("ShaderNodeMixShader")
        bsdf.inputs["Factor"].default_value = mat.reflectance
        nt.links.new(tr.outputs[0], bsdf.inputs[1])
        nt.links.new(gl.outputs[0], bsdf.inputs[2])
    else:
        raise ValueError(f"material {name!r}: unknown kind {mat.kind!r}")
    nt.links.new(bsdf.outputs[0], out.inputs["Surface"])
    return m


def build_scene(plan: HomePlan, width: int, settings: dict, *, threads: int | None = None):
    """A bpy scene of the home: one object per legend entry (pass_index = its legend id), its
    surfaces (`scene.scene_rects`, home frame) turned into the world by the plan's world_yaw,
    the sky as the world, the sun, a light portal at every window. Returns the scene."""
    import bpy
    from mathutils import Vector

    scene = blender.new_scene(width, width // 2, samples=settings["cycles"]["samples"], seed=0, threads=threads)
    scene.render.use_persistent_data = True  # keep the synced scene between the panoramas
    ids = {e["key"]: e["id"] for e in sc_mod.legend(plan)}
    to_world = plan.to_world[:3, :3]
    by_key: dict[str, list] = {}
    for r in sc_mod.scene_rects(plan):
        by_key.setdefault(r.key, []).append(r)
    mats = {}
    for key, rects in by_key.items():
        verts, faces, mat_idx, slots = [], [], [], []
        for r in rects:
            if r.material not in slots:
                slots.append(r.material)
            base = len(verts)
            verts += [tuple(float(c) for c in p) for p in r.corners() @ to_world.T]
            faces.append((base, base + 1, base + 2, base + 3))
            mat_idx.append(slots.index(r.material))
        mesh = bpy.data.meshes.new(key)
        mesh.from_pydata(verts, [], faces)
        for name in slots:
            if name not in mats:
                mats[name] = _material(name, plan.materials[name])
            mesh.materials.append(mats[name])
        for poly, mi in zip(mesh.polygons, mat_idx):
            poly.material_index = mi
        mesh.update()
        obj = bpy.data.objects.new(key, mesh)
        obj.pass_index = ids[key]
        scene.collection.objects.link(obj)
    # daylight: uniform sky, sun, portals
    world = scene.world
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (*plan.sky.colour, 1.0)
    bg.inputs["Strength"].default_value = plan.sky.radiance / HDR_SCALE
    if plan.sky.sun_irradiance > 0:
        sun = bpy.data.lights.new("sun", "SUN")
        peak = max(plan.sky.sun_colour)  # a light's colour is capped at 1: the peak goes to energy
        sun.energy = plan.sky.sun_irradiance * peak / HDR_SCALE
        sun.color = [c / peak for c in plan.sky.sun_colour]
        sun.angle = np.radians(plan.sky.sun_angle_deg)
        so = bpy.data.objects.new("sun", sun)
        so.rotation_euler = Vector(plan.sky.sun_direction).to_track_quat("Z", "Y").to_euler()
        so.visible_camera = False  # the sky through a window reads the sky's radiance
        scene.collection.objects.link(so)
    for w in plan.windows:
        s = plan.space(w.spaces[0])
        axis, plane, inward = s.wall_plane(w.faces[0])
        pl = bpy.data.lights.new(f"{settings_mod.PORTAL_PREFIX}{w.id}", "AREA")
        pl.cycles.is_portal = True
        pl.shape = "RECTANGLE"
        pl.size, pl.size_y = w.hi - w.lo, w.top - w.bottom
        po = bpy.data.objects.new(f"{settings_mod.PORTAL_PREFIX}{w.id}", pl)
        centre = [0.0, 0.0, (w.bottom + w.top) / 2]
        centre[axis] = plane
        centre[1 - axis] = (w.lo + w.hi) / 2
        po.location = [float(c) for c in to_world @ np.asarray(centre)]
        outward = np.zeros(3)
        outward[axis] = -inward  # the portal emits along its -Z: into the room
        # its local Y (the rectangle's size_y) stays vertical: track Z outward, Y up
        po.rotation_euler = Vector([float(c) for c in to_world @ outward]).to_track_quat("Z", "Y").to_euler()
        scene.collection.objects.link(po)
    settings_mod.apply(scene, settings)  # last: its scene switches act on the objects built above
    return scene


# ---------------------------------------------------------------- one panorama
def _parts(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) renderer units, the undenoised rgb or None without denoising, depth
    (H, W) metres with inf for no hit, index (H, W) int32) from Blender's multi-part EXR,
    decoded once."""
    parts = hdrio.read_exr(path)
    rgb = noisy = depth = index = None
    for pname, chans in parts.items():
        arr = next(iter(chans.values()))
        if pname.endswith(".Combined"):
            rgb = np.ascontiguousarray(arr[..., :3], dtype=np.float32)
        elif pname.endswith(".Noisy Image"):
            noisy = np.ascontiguousarray(arr[..., :3], dtype=np.float32)
        elif pname.endswith(".Depth"):
            depth = np.array(arr, dtype=np.float32)
        elif pname.endswith(".Object Index"):
            index = np.rint(arr).astype(np.int32)
    if rgb is None or depth is None or index is None:
        raise hdrio.ExrError(path, "parts", f"expected Combined, Depth and Object Index, found {sorted(parts)}")
    depth[depth >= cv.BLENDER_BACKGROUND_DEPTH * 0.999] = np.inf
    if not np.isfinite(rgb).all():
        raise hdrio.ExrError(path, "Combined", "the render has non-finite values")
    return rgb, noisy, depth, index


def mask_stats(rgb: np.ndarray, mask: np.ndarray, ambient_max: float) -> dict:
    """Per legend id present in `mask`: {"pixels", "mean" (mean of the channel means),
    "ambient" (the thesis's rule: the mean of channel means <= ambient_max, None if none),
    "max"} on the stored image `rgb` (H, W, 3). Keys are the ids as strings."""
    lum = rgb.mean(axis=2, dtype=np.float64)
    out = {}
    flat_m, flat_l = mask.ravel(), lum.ravel()
    order = np.argsort(flat_m, kind="stable")
    ms, ls = flat_m[order], flat_l[order]
    ids, starts = np.unique(ms, return_index=True)
    ends = np.r_[starts[1:], len(ms)]
    for i, a, b in zip(ids, starts, ends):
        v = ls[a:b]
        keep = v[v <= ambient_max]
        out[str(int(i))] = {"pixels": int(b - a), "mean": round(float(v.mean()), 3),
                            "ambient": round(float(keep.mean()), 3) if len(keep) else None,
                            "max": round(float(v.max()), 3)}
    return out


def _point_camera(scene, pose) -> None:
    """Put the scene's equirect camera (added on first use) at panorama pose `pose` (4, 4)."""
    from mathutils import Matrix

    if scene.camera is None:
        blender.add_equirect_camera(scene, pose)
    else:
        scene.camera.matrix_world = Matrix(cv.blender_camera_matrix_from_pose(pose).tolist())


def _light_ids(plan: HomePlan) -> np.ndarray:
    return np.array([e["id"] for e in sc_mod.legend(plan) if e["kind"] == "light"], dtype=np.int32)


def _render(scene, path: Path, light_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Render the scene to `path` (removed afterwards) and return (rgb (H, W, 3) float32 in
    stored units, depth (H, W), mask (H, W) int32, render seconds). A fixture's emission has
    no sampling noise and the denoiser only adds ringing there (up to +8 % at a panel's edge),
    so the pixels that show a fixture keep the undenoised value."""
    import bpy

    blender.set_multilayer_exr_output(scene, path)
    t = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    seconds = time.perf_counter() - t
    try:
        rgb, noisy, depth, index = _parts(path)
    except hdrio.ExrError:
        # Blender does not report a failed write: a full disk leaves a short file behind
        free = shutil.disk_usage(path.parent).free
        if free < max(path.stat().st_size if path.exists() else 0, 1 << 20):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path)) from None
        raise
    path.unlink()
    if noisy is not None:
        fixture = np.isin(index, light_ids)
        rgb[fixture] = noisy[fixture]
    rgb *= np.float32(HDR_SCALE)
    return rgb, depth, index, seconds


def label_items(plan: HomePlan, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(face ids, light ids) of what panorama k's labels read: the six faces of the camera's
    space and every fixture (legend ids, int32)."""
    space = plan.cameras[k].space
    leg = sc_mod.legend(plan)
    faces = [e["id"] for e in leg if e["kind"] == "space_face" and e["space"] == space]
    return np.array(faces, dtype=np.int32), np.array([e["id"] for e in leg if e["kind"] == "light"], dtype=np.int32)


def label_values(rgb: np.ndarray, index: np.ndarray, faces: np.ndarray, lights: np.ndarray,
                 min_pixels: int = 20) -> dict:
    """{"f<id>": a face's ambient (thesis rule), "l<id>": a fixture's mean} on stored `rgb`
    (H, W, 3) for the items with >= min_pixels pixels: what the noise target is about."""
    st = mask_stats(rgb, index, schema.THESIS_THRESHOLDS.ambient_max)
    out = {}
    for prefix, ids, key in (("f", faces, "ambient"), ("l", lights, "mean")):
        for i in ids:
            e = st.get(str(int(i)))
            if e is not None and e["pixels"] >= min_pixels and e[key]:
                out[f"{prefix}{int(i)}"] = float(e[key])
    return out


def pilot_noise(rgb_a: np.ndarray, rgb_b: np.ndarray, index_a: np.ndarray, index_b: np.ndarray, faces: np.ndarray,
                lights: np.ndarray, min_pixels: int = 5) -> dict:
    """The noise of the labels' values of the mean of two pilots, from their pixel-wise difference.

    `rgb_a`, `rgb_b`: (H, W, 3) stored units, the same view with independent seeds, undenoised;
    `index_a`, `index_b`: (H, W) int32 legend ids of each (the first sample's: they differ at
    edges, where the pixel is left out). Per pixel the channel mean's difference d estimates one
    pilot's variance as d^2 / 2 (one degree of freedom per pixel, thousands per face), so the
    pilots' mean has pixel variance d^2 / 4 and, pixels being independent when undenoised, a
    face's mean over its N pixels has variance sum(d^2) / (4 N^2). Faces: the pixels whose pilots'
    mean is <= ambient_max (the thesis rule); fixtures: all their pixels. Returns {"error": the
    relative standard error, RMS over the items of each group ("f" faces, "l" fixtures) and the
    larger group's (what `settings.label_error` measures against a reference), or None without
    items; "items": {key: relative standard error}} for items with >= min_pixels pixels."""
    la = rgb_a.mean(axis=2, dtype=np.float64)
    lb = rgb_b.mean(axis=2, dtype=np.float64)
    cut = schema.THESIS_THRESHOLDS.ambient_max
    items: dict[str, float] = {}
    for prefix, ids in (("f", faces), ("l", lights)):
        for i in ids:
            sel = (index_a == i) & (index_b == i)
            a, b = la[sel], lb[sel]
            if prefix == "f":
                keep = (a + b) / 2 <= cut
                a, b = a[keep], b[keep]
            n = a.size
            mean = (a.sum() + b.sum()) / (2 * n) if n else 0.0
            if n >= min_pixels and mean > 0:
                items[f"{prefix}{int(i)}"] = float(np.sqrt(((a - b) ** 2).sum() / 4.0) / n / mean)
    return {"error": settings_mod.group_rms(items), "items": items}


def noise_target_samples(scene, plan: HomePlan, k: int, settings: dict, seed: int, scratch: Path,
                         target: float, max_samples: int) -> dict:
    """Two pilot renders of panorama k (settings.pilot_settings at 1 / PILOT_DOWNSCALE of the
    width and height, seeds seed + 1 and seed + 2), the relative standard error of their mean
    over the faces' ambient and fixtures' strengths from their pixel-wise difference
    (`pilot_noise`), scaled by settings.PILOT_NOISE_FACTOR (an allowance for the denoiser's
    bias, which an error target also holds), and the samples that bring it to `target` at full size
    (settings.noise_samples, at most `max_samples`). Returns {"samples", "pilot_samples" (both
    pilots), "pilot_resolution", "pilot_error" (unscaled), "noise_factor", "predicted_error"
    (scaled), "pilot_seconds", "target"}."""
    faces, lights = label_items(plan, k)
    w, h = scene.render.resolution_x, scene.render.resolution_y
    pilot = settings_mod.pilot_settings(settings)
    settings_mod.apply(scene, pilot)
    d = settings_mod.PILOT_DOWNSCALE
    scene.render.resolution_x, scene.render.resolution_y = max(w // d, 2), max(h // d, 1)
    frac = (scene.render.resolution_x * scene.render.resolution_y) / (w * h)
    rgbs, idxs, secs = [], [], 0.0
    try:
        for j in (1, 2):
            scene.cycles.seed = (seed + j) & 0x7FFFFFFF
            rgb, _, index, t = _render(scene, scratch / f"pilot-{k}-{j}.exr", lights)
            rgbs.append(rgb)
            idxs.append(index)
            secs += t
    finally:
        scene.render.resolution_x, scene.render.resolution_y = w, h
    err = pilot_noise(rgbs[0], rgbs[1], idxs[0], idxs[1], faces, lights, min_pixels=max(20 // (d * d), 5))["error"]
    scaled = None if err is None else err * settings_mod.PILOT_NOISE_FACTOR
    n_pilot = 2 * pilot["cycles"]["samples"]
    n = settings_mod.noise_samples(scaled, n_pilot, target, pixel_fraction=frac, hi=max_samples)
    pred = settings_mod.predicted_error(scaled, n_pilot, n, frac)
    return {"target": target, "pilot_samples": n_pilot, "pilot_resolution": [w // d, h // d],
            "pilot_error": None if err is None else round(err, 5), "noise_factor": settings_mod.PILOT_NOISE_FACTOR,
            "samples": n, "predicted_error": None if pred is None else round(pred, 5), "pilot_seconds": round(secs, 4)}


def panorama_settings(plan: HomePlan, k: int, resolution: int, samples: int,
                      noise_target: float | None = None) -> dict:
    """The selection for panorama k (settings.select with its camera, width and noise target)."""
    return settings_mod.select(plan, samples, camera=k, resolution=resolution, noise_target=noise_target)


def render_panorama(scene, plan: HomePlan, k: int, pano_dir: Path, settings: dict, scratch: Path, *,
                    noise_target: float | None = None) -> dict:
    """Render camera k of `plan` into pano_dir; returns {"seconds", "stats", "samples"}.
    `settings` is panorama k's selection; with `noise_target` its samples are the most the
    panorama may take and two pilots choose how many it does take (`noise_target_samples`)."""
    pose = plan.cameras[k].camera_to_world
    _point_camera(scene, pose)
    seed = panorama_seed(plan.seed, plan.index, k)
    h, w = scene.render.resolution_y, scene.render.resolution_x
    noise, max_samples = None, settings["cycles"]["samples"]
    if noise_target is not None:
        noise = noise_target_samples(scene, plan, k, settings, seed, scratch, noise_target,
                                     settings["cycles"]["samples"])
        settings = settings_mod.select(plan, noise["samples"], camera=k, resolution=w, noise_target=noise_target)
    settings_mod.apply(scene, settings)
    scene.cycles.seed = seed
    rgb, depth, index, seconds = _render(scene, scratch / f"render-{k}.exr", _light_ids(plan))
    pano_dir.mkdir(parents=True, exist_ok=True)
    hdrio.write_rgb(pano_dir / schema.RGB_EXR, rgb)
    hdrio.write_depth(pano_dir / schema.DEPTH_EXR, depth)
    hdrio.write_exr(pano_dir / FACES_EXR, {FACES_CHANNEL: index.astype(np.float32)})
    schema.write_json(pano_dir / schema.POSE_JSON, schema.pose_json(pose))
    record = {
        "engine": "CYCLES", "device": "CPU", "resolution": [w, h], "seed": seed, "hdr_scale": HDR_SCALE,
        "cycles": settings["cycles"], "view_layer": settings["view_layer"], "scene": settings["scene"],
        "passes": settings["passes"],
        "reasons": settings["reasons"], "effects_off": settings["effects_off"],
        "approximations": settings["approximations"], "facts": settings["facts"],
        "calibration": settings["calibration"],
        "files": {"rgb.exr": "Combined x hdr_scale", "depth.exr": "Depth", FACES_EXR: "Object Index"},
    }
    cal = settings["calibration"]
    record["time_saved"] = {
        "effects_fraction": round(sum(v.get("time_saved_fraction", 0.0) for v in cal.values() if isinstance(v, dict)), 4),
        "effects_source": cal["source"]}
    if noise is not None:
        record["noise_target"] = noise
        # render time is linear in samples (bench synth's fit t = a + b * pixels * samples, a small):
        # the cap's render would have taken about seconds * cap / samples
        cap = max_samples
        record["time_saved"].update(
            samples_seconds_estimate=round(seconds * (cap / noise["samples"] - 1.0) - noise["pilot_seconds"], 3),
            samples_against=f"{cap} samples (the most allowed), estimated as linear in samples")
    schema.write_json(pano_dir / RENDER_JSON, record)
    total = seconds + (noise["pilot_seconds"] if noise else 0.0)
    return {"seconds": total, "stats": mask_stats(rgb, index, schema.THESIS_THRESHOLDS.ambient_max),
            "samples": settings["cycles"]["samples"]}


def panorama_stats(pano_dir: Path) -> dict:
    """mask_stats of a panorama already on disk (an earlier attempt's), from its rgb.exr and
    faces.exr: the same numbers its render gave (both are stored exactly as rendered)."""
    rgb = hdrio.read_rgb(pano_dir / schema.RGB_EXR)
    index = hdrio.read_channel(pano_dir / FACES_EXR, FACES_CHANNEL)
    return mask_stats(rgb, np.rint(index).astype(np.int32), schema.THESIS_THRESHOLDS.ambient_max)


# ---------------------------------------------------------------- one home (the job)
def render_home(dataset: str, index: int, seed: int, plan_config: dict, resolution: int, samples: int,
                noise_target: float | None = None) -> dict:
    """Job: generate home `index` of the dataset with `seed` and render it into
    dataset/homes/<home id>/ (atomically); each panorama with its own selection
    (settings.select for its camera) and, with `noise_target` (relative RMS error of the faces'
    ambient and fixtures' strengths), the samples its pilots ask for, at most `samples`.
    Returns {"home", "status" ("rendered" or "exists"), "panoramas", "reused" (panoramas an
    earlier attempt had finished), "render_seconds" and "panorama_samples" (per panorama
    rendered now), "build_seconds", "total_seconds"}."""
    t0 = time.perf_counter()
    plan = generate_home(seed, index, PlanConfig.from_json(plan_config))
    homes = Path(dataset) / schema.HOMES_DIR
    final = homes / plan.id
    if final.is_dir():
        return {"home": plan.id, "status": "exists", "panoramas": len(plan.cameras)}
    # progress is per panorama: a retried or resumed home claims the temporary an earlier
    # attempt left and renders only the panoramas it lacks (progress.py)
    tmp, whole = progress.claim(dataset, plan.id)
    scene, build = None, 0.0
    times, stats, spp = [], {}, []
    try:
        for k, cam in enumerate(plan.cameras):
            pdir = tmp / schema.PANOS_DIR / cam.id
            if cam.id in whole:
                try:
                    stats[cam.id] = panorama_stats(pdir)
                    continue
                except hdrio.ExrError:  # damaged after all (the decode is full): render it again
                    shutil.rmtree(pdir)
            if scene is None:  # built only when some panorama is missing
                settings = settings_mod.select(plan, samples)
                scene = build_scene(plan, resolution, settings)
                build = time.perf_counter() - t0
            staging = tmp / schema.PANOS_DIR / f"{TMP_PREFIX}{cam.id}"
            r = render_panorama(scene, plan, k, staging,
                                panorama_settings(plan, k, resolution, samples, noise_target), tmp,
                                noise_target=noise_target)
            progress.finish_panorama(staging, pdir)
            times.append(round(r["seconds"], 4))
            stats[cam.id] = r["stats"]
            spp.append(r["samples"])
        schema.write_json(tmp / schema.HOME_JSON, sc_mod.to_home(plan).to_json())
        schema.write_json(tmp / "truth.json", sc_mod.truth_json(plan, stats))
        status = progress.finish_home(tmp, final)
    except BaseException:
        progress.abandon(tmp)  # keep the whole panoramas, remove the rest
        raise
    return {"home": plan.id, "status": status, "panoramas": len(plan.cameras),
            "reused": len(plan.cameras) - len(times), "render_seconds": times,
            "build_seconds": round(build, 4), "total_seconds": round(time.perf_counter() - t0, 4),
            "pixels": resolution * (resolution // 2), "samples": samples, "panorama_samples": spp}


# ---------------------------------------------------------------- bench jobs (cuboidmaps bench synth)
def _warm_up(scene, scratch: Path, light_ids: np.ndarray) -> None:
    """One untimed 1-spp 32 x 16 render of the scene as it is set (kernels, BVH, a scene
    switch's re-sync); the resolution is put back."""
    w, h, n = scene.render.resolution_x, scene.render.resolution_y, scene.cycles.samples
    scene.render.resolution_x, scene.render.resolution_y = 32, 16
    scene.cycles.samples = 1
    _render(scene, scratch, light_ids)
    scene.render.resolution_x, scene.render.resolution_y, scene.cycles.samples = w, h, n


def render_variants(index: int, seed: int, plan_config: dict, camera: int, resolution: int, variants: list[dict],
                    out_dir: str) -> dict:
    """Bench job: build home `index` once and render camera `camera` under each variant
    {"name", "settings" (settings.select / reference / with_effect output), "resolution"
    (optional, default `resolution`), "seed" (optional), "noise_target" (optional: the
    variant's settings are the pilots' and its samples the cap; the render takes the
    selection at the samples the pilots ask for)}, writing out_dir/<name>.exr (stored units;
    fixture pixels undenoised as in the dataset) and out_dir/<name>.faces.exr. A warm-up
    render first loads the kernels, and another (untimed) follows each change of the settings'
    "scene" switches. Returns {"seconds": {name: render seconds, pilots
    included}, "cpu_seconds": {name: this process's CPU seconds for the variant (all threads,
    pilots and reading the render back included, writing the files not)}, "noise": {name: noise_target_samples' record}}."""
    plan = generate_home(seed, index, PlanConfig.from_json(plan_config))
    scene = build_scene(plan, resolution, variants[0]["settings"])
    _point_camera(scene, plan.cameras[camera].camera_to_world)
    ids = _light_ids(plan)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scratch = out / f"render-{os.getpid()}.exr"
    _warm_up(scene, scratch, ids)  # kernels, BVH
    switches = variants[0]["settings"].get("scene", {})
    seconds, cpu, noise = {}, {}, {}
    for v in variants:
        settings = v["settings"]
        if settings.get("scene", {}) != switches:
            # a change of the scene switches re-syncs the scene (putting the portals back cost
            # about 0.5 CPU-s at 64 x 32, more than a 16-spp render there): untimed, so that each
            # variant is timed as a render after renders of its own kind
            settings_mod.apply(scene, settings)
            _warm_up(scene, scratch, ids)
            switches = settings.get("scene", {})
        c0 = time.process_time()
        w = int(v.get("resolution", resolution))
        scene.render.resolution_x, scene.render.resolution_y = w, w // 2
        pano_seed = int(v.get("seed", panorama_seed(seed, index, camera)))
        pilot_s = 0.0
        if v.get("noise_target") is not None:
            n = noise_target_samples(scene, plan, camera, settings, pano_seed, out, float(v["noise_target"]),
                                     settings["cycles"]["samples"])
            noise[v["name"]], pilot_s = n, n["pilot_seconds"]
            settings = settings_mod.select(plan, n["samples"], camera=camera, resolution=w,
                                           noise_target=float(v["noise_target"]))
        settings_mod.apply(scene, settings)
        scene.cycles.seed = pano_seed
        rgb, _, idx, t = _render(scene, scratch, ids)
        cpu[v["name"]] = time.process_time() - c0  # every thread's CPU: robust to other processes' load
        seconds[v["name"]] = t + pilot_s
        hdrio.write_rgb(out / f"{v['name']}.exr", rgb)
        hdrio.write_exr(out / f"{v['name']}.{FACES_EXR}", {FACES_CHANNEL: idx.astype(np.float32)})
    return {"seconds": seconds, "cpu_seconds": cpu, "noise": noise}
