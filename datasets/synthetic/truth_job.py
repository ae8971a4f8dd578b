"""The bpy side of the synthetic truth renders (truth_renders.py): one Blender child per home.

The home's scene is `render_job.build_scene` of the regenerated plan with the synthetic renders'
settings (`settings.select`), and each render goes through `render_job._render` (stored units,
fixture pixels undenoised), so a true map at a panorama's centre is that panorama's render.
"""
from __future__ import annotations

import json
import time
import zlib
from pathlib import Path

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import blender, hdrio, insertion, schema

from . import render_job as rj
from . import settings as settings_mod
from .plan import PlanConfig, generate_home

#: Pass index of the inserted object in a room: above every legend id of the generator, within
#: Blender's pass_index range (a short: 100000 was silently not stored).
PHYSICAL_PASS_INDEX = 32000


def item_seed(seed: int, index: int, item_id: str, stream: int) -> int:
    """Cycles seed of one truth render: fixed per (dataset seed, home, item id or view, kind)."""
    ss = np.random.SeedSequence([int(seed), int(index), int(stream), zlib.crc32(item_id.encode())])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def _scene(seed, index, plan_config, width, height, samples, hdr_scale, object_name=None):
    if abs(float(hdr_scale) - rj.HDR_SCALE) > 1e-9:
        raise ValueError(f"dataset hdr_scale {hdr_scale} is not the generator's {rj.HDR_SCALE}")
    plan = generate_home(seed, index, PlanConfig.from_json(plan_config))
    settings = settings_mod.select(plan, samples)
    if object_name is not None:
        settings["cycles"] = insertion.merge_bounces(settings["cycles"], object_name)
    scene = rj.build_scene(plan, width, settings)
    scene.render.resolution_y = int(height)
    return plan, settings, scene


def sun_transmittance(scene, plan, point) -> float:
    """The fraction of the sun's light that reaches `point` (3,) straight: 0 behind a wall, 1
    through an open window, 1 - reflectance per glazed pane, 0 when overcast. Rays cast with
    Blender's BVH (`scene.ray_cast`), stepping through the transparent surfaces they meet."""
    import bpy
    from mathutils import Vector

    if plan.sky.sun_irradiance <= 0:
        return 0.0
    depsgraph = bpy.context.evaluated_depsgraph_get()
    origin, direction, t = Vector([float(c) for c in point]), Vector(plan.sky.sun_direction).normalized(), 1.0
    for _ in range(16):
        hit, loc, _, face, obj, _ = scene.ray_cast(depsgraph, origin, direction)
        if not hit:
            return t
        mesh = obj.data
        mat = plan.materials.get(mesh.materials[mesh.polygons[face].material_index].name)
        if mat is None or mat.kind not in ("opening", "thin_glass"):
            return 0.0
        if mat.kind == "thin_glass":
            t *= 1.0 - mat.reflectance
        origin = loc + direction * 1e-4
    return 0.0


def add_sun(rgb: np.ndarray, plan, transmittance: float) -> np.ndarray:
    """Add the sun's disc to a world-aligned equirect (H, W, 3) in stored units, in place: its
    irradiance (sun_irradiance x sun_colour x transmittance, stored units on a surface facing it)
    spread over the one pixel its direction falls in (radiance = irradiance / the pixel's solid
    angle), so a surface lit by the map receives the sun's irradiance. Returns rgb."""
    if transmittance <= 0:
        return rgb
    h, w = rgb.shape[:2]
    x, y = cv.direction_to_pixel(np.asarray(plan.sky.sun_direction), h, w)
    i, j = min(int(y), h - 1), int(x) % w
    omega = float(cv.solid_angles(h, w)[i])
    rgb[i, j] += (np.asarray(plan.sky.sun_colour) * (plan.sky.sun_irradiance * transmittance / omega)).astype(np.float32)
    return rgb


def render_envmaps(dataset: str, index: int, seed: int, plan_config: dict, hdr_scale: float, items: list[dict],
                   out_dir: str, width: int, samples: int, sun: bool = True) -> dict:
    """Job: the true world-aligned equirect at each item's point -> out_dir/<id>.exr (and
    <id>.json: digest, settings, the sun's transmittance). The generator's sun lamp is invisible to
    cameras (a window shows the sky, as in the panoramas), so with `sun` the sun's disc is added
    to the render where the sun reaches the point (`add_sun`). Returns {"results": {id: path}}."""
    plan, settings, scene = _scene(seed, index, plan_config, width, width // 2, samples, hdr_scale)
    ids = rj._light_ids(plan)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = {}
    for it in items:
        rj._point_camera(scene, cv.pose_from_position_yaw(it["point"], 0.0))  # world-aligned: yaw 0
        scene.cycles.seed = item_seed(seed, index, it["id"], 3000)
        rgb, _, _, seconds = rj._render(scene, blender.scratch_file("render.exr"), ids)
        sun_t = sun_transmittance(scene, plan, it["point"]) if sun else 0.0
        exr = hdrio.write_rgb(out / f"{it['id']}.exr", add_sun(rgb, plan, sun_t))
        schema.write_json(out / f"{it['id']}.json", {
            "id": it["id"], "home": it["home"], "point": it["point"], "digest": it["digest"], "seconds": round(seconds, 4),
            "resolution": [width, width // 2], "seed": scene.cycles.seed, "hdr_scale": hdr_scale,
            "frame": "world-aligned equirect (centre column = world +x, top row = +z)",
            "sun": {"added": bool(sun), "transmittance": round(sun_t, 4),
                    "irradiance": plan.sky.sun_irradiance, "direction": list(plan.sky.sun_direction)}, "cycles": settings["cycles"], "reasons": settings["reasons"]})
        res[it["id"]] = str(exr)
    return {"results": res}


def render_insertions(dataset: str, index: int, seed: int, plan_config: dict, hdr_scale: float, items: list[dict],
                      out_dir: str) -> dict:
    """Job: each job's object in the room, seen by its camera, and the room without it. Jobs of
    one size and sample count share one scene (every object added, all but the current one
    hidden; bounces the largest any of them needs). Returns {"results": {id: contract-7 result
    dict + "background_exr" (the room without the object) + "total_seconds"}}."""
    import bpy

    out = Path(out_dir)
    res = {}
    groups: dict[tuple, list[dict]] = {}
    for job in items:
        groups.setdefault((job["width"], job["height"], job["samples"]), []).append(job)
    for (w, h, spp), jobs in groups.items():
        plan, settings, scene = _scene(seed, index, plan_config, w, h, spp, hdr_scale)
        for name in sorted({j["object"] for j in jobs}):
            settings["cycles"] = insertion.merge_bounces(settings["cycles"], name)
        insertion.apply_cycles(scene, settings["cycles"])
        objs = []
        for job in jobs:
            o = insertion.add_object(scene, job["object"], job["point"], job["radius"], job["camera"])
            o.pass_index, o.hide_render = PHYSICAL_PASS_INDEX, True
            objs.append(o)
        ids = rj._light_ids(plan)
        rooms: dict[str, np.ndarray] = {}  # camera -> the room alone: every object of a query shares it
        for job, obj in zip(jobs, objs):
            t0 = time.perf_counter()
            view = json.dumps(job["camera"], sort_keys=True)
            insertion.add_perspective_camera(scene, job["camera"])
            # one seed per view: the room alone and each object's render take the same samples
            scene.cycles.seed = item_seed(seed, index, view, 4000)
            d = out / job["id"]
            d.mkdir(parents=True, exist_ok=True)
            scratch = blender.scratch_file("render.exr")
            obj.hide_render = False
            with_obj, _, index_pass, seconds = rj._render(scene, scratch, ids)
            obj.hide_render = True
            if view not in rooms:
                rooms[view] = rj._render(scene, scratch, ids)[0]
            room = rooms[view]
            mask = (index_pass == PHYSICAL_PASS_INDEX).astype(np.float32)
            # the room's own light the object takes away (shadow < 1) or adds (reflections > 1)
            ratio = np.clip(with_obj / np.maximum(room, np.float32(1e-6)), 0.0, 10.0)
            shadow = np.where(mask[..., None] > 0, np.float32(1.0), ratio).astype(np.float32)
            rgba = np.concatenate([with_obj * mask[..., None], mask[..., None]], axis=-1)
            bg = hdrio.write_rgb(d / "background.exr", room)
            white = float(job["white"]) if job["white"] else insertion.white_point(room)
            s = {"cycles": settings["cycles"],
                 "reasons": {**settings["reasons"], **insertion.get_object(job["object"]).reasons},
                 "resolution": [w, h], "seed": scene.cycles.seed, "hdr_scale": hdr_scale, "renderer": "physical",
                 "composite": "the object rendered inside the synthetic room (no compositing)"}
            r = insertion.write_outputs(out, job, job["digest"], composite=with_obj, object_rgba=rgba, shadow=shadow,
                                        alpha=mask, white=white, seconds=seconds, settings=s,
                                        extra={"background_exr": str(bg)})
            res[job["id"]] = {**r, "total_seconds": round(time.perf_counter() - t0, 4)}
        bpy.ops.wm.read_factory_settings(use_empty=True)
    return {"results": res}
