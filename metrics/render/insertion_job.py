"""The bpy side of the insertion harness: one Blender child renders a batch of jobs.

Runs only inside a `cuboidmaps.blender` child (the executor starts one per batch); bpy is
imported at call time. Consecutive jobs that share their scene (object, placement, camera,
size, samples) reuse it: only the world texture is swapped (persistent data keeps the synced
scene), which is what makes "every method's map of one query" cheap.

Per job, one render of: the object (pass index 1) on a glossy shadow-catcher plane, the world
the job's environment map (stored units / hdr_scale = Cycles radiance) invisible to the camera,
film transparent; passes Combined (the object, premultiplied, with its coverage alpha) and
Shadow Catcher (the plane's ratio lit with / without the object: the shadow on white). Colour
comes back to stored units (x hdr_scale), the composite is METHOD.md section 7's.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cuboidmaps import blender, hdrio, insertion

from .composite import composite


def scene_key(job: dict) -> tuple:
    """Jobs with the same key render in the same scene (only the world map differs)."""
    cam = job["camera"]
    return (job["object"], tuple(job["point"]), job["radius"], job["floor_z"], tuple(cam["position"]), cam["yaw"],
            cam["pitch"], cam["fov"], job["width"], job["height"], job["samples"], job["denoise"], job["seed"],
            repr(sorted((job.get("cycles_overrides") or {}).items())))


def build_scene(job: dict, settings: dict):
    """A fresh bpy scene with the job's object, shadow catcher and camera (no world map yet)."""
    sc = blender.new_scene(job["width"], job["height"], samples=job["samples"], seed=job["seed"])
    sc.render.use_persistent_data = True
    insertion.apply_cycles(sc, settings["cycles"])
    insertion.add_object(sc, job["object"], job["point"], job["radius"], job["camera"])
    insertion.add_shadow_catcher(sc, job["point"], job["radius"], job["floor_z"])
    insertion.add_perspective_camera(sc, job["camera"])
    sc.render.film_transparent = True
    sc.view_layers[0].cycles.use_pass_shadow_catcher = True
    return sc


def harness_settings(job: dict) -> dict:
    """The Cycles settings of a job's render and why (recorded in result.json)."""
    s = insertion.object_settings(job["object"], job["samples"], denoise=job["denoise"])
    # optional "cycles_overrides" {property: value}: the accuracy-time bench's knobs (bounces,
    # light tree, adaptive sampling, path guiding); they are part of the job, so of its digest
    if job.get("cycles_overrides"):
        s["cycles"].update(job["cycles_overrides"])
        s["reasons"]["cycles_overrides"] = "asked by the job: " + ", ".join(sorted(job["cycles_overrides"]))
    s.update(resolution=[job["width"], job["height"]], seed=job["seed"], hdr_scale=job["hdr_scale"],
             world_strength=1.0 / job["hdr_scale"], world_camera_visible=False, film_transparent=True,
             world_sampling="importance map at the map's width (128..1024): AUTOMATIC's finer map cost "
                            "1.4 CPU-s more at every swap",
             plane={"material": "glossy", "roughness": insertion.PLANE_ROUGHNESS,
                    "half_size_radii": insertion.PLANE_HALF_SIZE_RADII},
             passes={"Combined": "object, premultiplied, coverage alpha" + (" (denoised)" if job["denoise"] else ""),
                     "Shadow Catcher": "plane lit with / without the object"
                                       + (" (denoised: Cycles denoises it with Combined)" if job["denoise"] else "")},
             composite="out = O + (1 - alpha) * S^2 * B (METHOD.md section 7)", renderer="harness")
    return s


def read_passes(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(Combined (H, W, 4), Shadow Catcher (H, W, 3)) float32 from Blender's multi-part EXR."""
    parts = hdrio.read_exr(path)
    comb = shadow = None
    for pname, chans in parts.items():
        arr = next(iter(chans.values()))
        if pname.endswith(".Combined"):
            comb = np.ascontiguousarray(arr, dtype=np.float32)
        elif pname.endswith(".Shadow Catcher"):
            shadow = np.ascontiguousarray(arr[..., :3], dtype=np.float32)
    if comb is None or shadow is None:
        raise hdrio.ExrError(path, "parts", f"expected Combined and Shadow Catcher, found {sorted(parts)}")
    return comb, shadow


def render_batch(jobs: list[dict], digests: list[str], out_dir: str) -> dict:
    """Job: render every (normalised, `insertion.check_jobs`) job into out_dir/<id>/ and return
    {"results": [contract-7 result dicts], "seconds": wall seconds of the batch}."""
    import bpy

    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scratch = blender.scratch_file("render.exr")
    results, key, sc = [], None, None
    for job, digest in zip(jobs, digests):
        settings = harness_settings(job)
        if scene_key(job) != key:
            sc, key = build_scene(job, settings), scene_key(job)
        insertion.set_world_map(sc.world, job["envmap"], 1.0 / job["hdr_scale"])
        blender.set_multilayer_exr_output(sc, scratch)
        t = time.perf_counter()
        bpy.ops.render.render(write_still=True)
        seconds = time.perf_counter() - t
        comb, shadow = read_passes(scratch)
        scratch.unlink()
        h, w = comb.shape[:2]
        obj = comb.copy()
        obj[..., :3] *= np.float32(job["hdr_scale"])
        alpha = comb[..., 3]
        # the denoiser smears the object's colour over pixels it does not cover (alpha 0): the
        # object is premultiplied, so there it is nothing
        obj[alpha <= 0] = 0.0
        if job["background"] is not None:
            bg = hdrio.read_rgb(job["background"])
            if bg.shape != (h, w, 3):
                raise hdrio.ExrError(job["background"], "background",
                                     f"expected the camera's size {(h, w, 3)}, got {bg.shape}")
        else:
            bg = np.ones((h, w, 3), np.float32)  # the shadow on white, as the thesis composites it
        comp = composite(obj[..., :3], alpha, shadow, bg)
        white = float(job["white"]) if job["white"] else insertion.white_point(bg if job["background"] else comp)
        results.append(insertion.write_outputs(out, job, digest, composite=comp, object_rgba=obj, shadow=shadow,
                                               alpha=alpha, white=white, seconds=seconds, settings=settings))
    return {"results": results, "seconds": round(time.perf_counter() - t0, 4)}
