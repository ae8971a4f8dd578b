"""The insertion render harness, driver side (never imports bpy): `render_insertions` and
`background_view` (contract 7).

Jobs are validated, each one's digest computed (the job, its map's and background's bytes, the
render version); a job whose out_dir/<id>/result.json carries the same digest is reused whole.
The rest are sorted so that jobs sharing a scene (one query and object, every method's map) are
neighbours and cut into batches; each batch is one Blender child (`insertion_job.render_batch`)
through `cuboidmaps.executor.run_jobs`, which swaps only the world texture between such jobs.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import executor as ex
from cuboidmaps import geometry, hdrio, insertion, schema
from cuboidmaps.errors import CuboidmapsError, Problem

JOB_TARGET = "cuboidmaps.metrics.render.insertion_job:render_batch"
#: Jobs per Blender child at most: enough to pay for the child's start (about 2 s for bpy),
#: few enough that the progress bar moves and a crash loses little.
BATCH_JOBS = 40


def _batches(jobs: list[dict], workers: int) -> list[list[int]]:
    """Indices of `jobs` cut into batches: sorted by scene (neighbours share it), at least
    `workers` batches when there are as many jobs, at most BATCH_JOBS each."""
    from .insertion_job import scene_key

    order = sorted(range(len(jobs)), key=lambda i: (repr(scene_key(jobs[i])), jobs[i]["id"]))
    n = max(min(workers, len(order)), math.ceil(len(order) / BATCH_JOBS))
    size = math.ceil(len(order) / n) if order else 1
    return [order[k:k + size] for k in range(0, len(order), size)]


def run_batched(jobs: list[dict], digests: list[str], out_dir: Path, target: str, batches: list[list[int]], *,
                executor: str, workers: int, progress: bool, desc: str) -> list[dict]:
    """Run `target(jobs=..., digests=..., out_dir=...)` per batch through the executor;
    returns the result dicts in the jobs' order. A failed batch is reported after the others
    finished (CuboidmapsError naming its jobs)."""
    todo = [ex.Job(f"batch{b:04d}", target, {"jobs": [jobs[i] for i in idx], "digests": [digests[i] for i in idx],
                                               "out_dir": str(out_dir)})
            for b, idx in enumerate(batches)]
    results = ex.run_jobs(todo, executor=executor, workers=workers, progress=progress, desc=desc)
    by_id, problems = {}, []
    for r, idx in zip(results, batches):
        if r.ok:
            by_id.update({res["id"]: res for res in r.result["results"]})
        else:
            problems.append(Problem(str(out_dir), "render", f"jobs {', '.join(jobs[i]['id'] for i in idx)} failed "
                                                            f"after {r.attempts} attempt(s): {r.error}"))
    if problems:
        raise CuboidmapsError.from_problems(problems)
    return [by_id[j["id"]] for j in jobs]


def render_insertions(jobs: list[dict], out_dir, *, executor: str = "local", workers: int = 2,
                      progress: bool = True) -> list[dict]:
    """Render each job's object lit only by its environment map, composited over its background.

    jobs: contract-7 dicts (see `cuboidmaps.insertion.check_jobs`: id, envmap, object, point,
    radius, floor_z, camera, background, width, height, samples; optional hdr_scale, denoise,
    white, seed). Returns one result dict per job, in order: {"id", "composite" (EXR (H, W, 3)
    float32 linear, stored units), "png", "mask" (PNG, 255 = object), "object_exr" (RGBA,
    premultiplied), "shadow_exr" (the shadow ratio S), "seconds" (render), "settings", "cached"
    (reused from an earlier run)}. Outputs go to out_dir/<id>/."""
    jobs = insertion.check_jobs(jobs)
    ex.check_options(executor, workers, 0)
    sizes = {}
    for i, j in enumerate(jobs):
        if j["background"] is not None:
            if j["background"] not in sizes:
                sizes[j["background"]] = hdrio.exr_size(j["background"])
            if sizes[j["background"]] != (j["height"], j["width"]):
                raise CuboidmapsError(j["background"], f"jobs[{i}].background",
                                      f"is {sizes[j['background']][1]}x{sizes[j['background']][0]}, the job renders "
                                      f"{j['width']}x{j['height']}")
    out = Path(out_dir)
    digests = [insertion.job_digest(j, "harness") for j in jobs]
    done = {}
    for j, d in zip(jobs, digests):
        c = insertion.cached_result(out, j, d)
        if c is not None:
            done[j["id"]] = c
    todo = [k for k, j in enumerate(jobs) if j["id"] not in done]
    if todo:
        sub = [jobs[k] for k in todo]
        rendered = run_batched(sub, [digests[k] for k in todo], out, JOB_TARGET, _batches(sub, workers),
                               executor=executor, workers=workers, progress=progress, desc="insertion renders")
        done.update({r["id"]: {**r, "cached": False} for r in rendered})
    return [done[j["id"]] for j in jobs]


def background_view(dataset, home: str, pano_id: str, camera: dict, width: int, height: int) -> np.ndarray:
    """The destination panorama `pano_id` of `home` seen through `camera` (contract 7's dict,
    world frame): (height, width, 3) float32 linear, stored units, bilinear. The camera's rays
    (`geometry.perspective_directions`) are turned into the panorama's frame by its pose and
    looked up there, so any pose works; the view is exact when the camera sits at the
    panorama's centre (as the queries place it), else it ignores the parallax."""
    cam = insertion.check_camera(camera)
    pano_dir = Path(dataset) / schema.HOMES_DIR / str(home) / schema.PANOS_DIR / str(pano_id)
    if not pano_dir.is_dir():
        raise CuboidmapsError(pano_dir, "pano", f"no panorama {pano_id!r} in home {home!r}")
    img = hdrio.read_rgb(pano_dir / schema.RGB_EXR)
    pose = schema.load_pose(pano_dir)
    dirs = geometry.perspective_directions(cam["yaw"], cam["pitch"], cam["fov"], int(height), int(width))
    local = cv.rotate(dirs, np.asarray(pose)[:3, :3].T)
    return np.ascontiguousarray(geometry.sample_directions(img, local), dtype=np.float32)


def save_background(path, view: np.ndarray) -> str:
    """Write a background view as a float32 EXR (atomically); returns the path as str."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    return str(hdrio.write_rgb(path, view))


#: The demo's render size and samples (docs/rendering.md, `cuboidmaps bench render`).
DEMO_WIDTH, DEMO_HEIGHT, DEMO_SAMPLES = 160, 120, 32


def query_camera(row) -> dict:
    """The camera dict of a queries.parquet row (contract 2: cam_x/y/z, cam_yaw, cam_pitch, cam_fov)."""
    return {"position": [float(row["cam_x"]), float(row["cam_y"]), float(row["cam_z"])],
            "yaw": float(row["cam_yaw"]), "pitch": float(row["cam_pitch"]), "fov": float(row["cam_fov"])}


def query_jobs(dataset, queries, maps: dict, out_dir, *, objects=("diffuse-sphere",), width: int = DEMO_WIDTH,
               height: int = DEMO_HEIGHT, samples: int = DEMO_SAMPLES) -> list[dict]:
    """Contract-7 jobs for queries.parquet rows (a DataFrame or a list of dicts) and the maps to
    light them with: maps {(method, query_id): EXR path}. Job ids are "<query_id>.<method>.<object>";
    each query's background view is written once to out_dir/backgrounds/<query_id>.exr (reused
    when it exists); hdr_scale is the dataset's. Jobs of one query and object are neighbours, so
    a batch swaps only the world map between methods."""
    rows = queries.to_dict("records") if hasattr(queries, "to_dict") else list(queries)
    by_id = {str(r["query_id"]): r for r in rows}
    hdr_scale = float(schema.load_dataset_meta(dataset).hdr_scale)
    bg_dir = Path(out_dir) / "backgrounds"
    jobs = []
    for (method, qid), path in sorted(maps.items(), key=lambda kv: (str(kv[0][1]), str(kv[0][0]))):
        if str(qid) not in by_id:
            raise CuboidmapsError(None, "maps", f"map for query {qid!r} ({method}): no such query")
        r = by_id[str(qid)]
        cam = query_camera(r)
        bg = bg_dir / f"{qid}.exr"
        if not bg.is_file():
            save_background(bg, background_view(dataset, r["home"], r["dest_pano"], cam, width, height))
        for obj in objects:
            jobs.append({"id": f"{qid}.{method}.{obj}", "envmap": str(path), "object": obj,
                         "point": [float(r["point_x"]), float(r["point_y"]), float(r["point_z"])],
                         "radius": float(r["object_radius"]), "floor_z": float(r["floor_z"]), "camera": cam,
                         "background": str(bg), "width": width, "height": height, "samples": samples,
                         "hdr_scale": hdr_scale})
    return jobs
