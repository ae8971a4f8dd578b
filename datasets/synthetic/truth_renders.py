"""Ground truth rendered in the generator's own scene (contract 6), driver side (no bpy).

Two kinds, both kept:
- `true_envmaps`: the true environment map at a point, a world-aligned equirect rendered by
  Cycles from that point in the home's scene (the thesis's pseudo ground truth: the harness
  lights an object with it);
- `true_insertions`: the object physically inside the room, on the room's floor, seen by the
  query camera: real shadows, the room's light bouncing off the object, near-field effects.

A home's scene is regenerated from dataset.json's generator identity (seed, plan parameters;
the generator version must be this code's) and the home's index, exactly as `cuboidmaps synth`
built it (`render_job.build_scene`, the same `settings.select` Cycles settings), one Blender child
per home. Values are in the dataset's stored units (Cycles radiance x hdr_scale), like rgb.exr.
A dataset that is not a cuboidmaps synth dataset is refused: there is no scene to render.
Outputs are cached: a whole earlier output with the same digest (dataset identity, item, size,
samples, version) is reused.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

from cuboidmaps import executor as ex
from cuboidmaps import insertion, provenance, schema
from cuboidmaps.errors import CuboidmapsError, Problem

from .generate import DATASET_NAME
from .plan import GENERATOR_VERSION

ENVMAP_TARGET = "cuboidmaps.datasets.synthetic.truth_job:render_envmaps"
INSERTION_TARGET = "cuboidmaps.datasets.synthetic.truth_job:render_insertions"
#: Bumped when what the truth jobs write changes (older cached outputs are then redone).
TRUTH_VERSION = 2
_HOME = re.compile(r"^home(\d{4,})$")


def generator_identity(dataset) -> dict:
    """dataset.json's "generator" entry of a cuboidmaps synth dataset made by this code's
    generator version, plus "hdr_scale"; CuboidmapsError (naming dataset.json) otherwise."""
    root = Path(dataset)
    dj = root / schema.DATASET_JSON
    meta = schema.load_dataset_meta(root)
    gen = meta.extra.get("generator")
    if meta.source != "synthetic" or not isinstance(gen, dict) or gen.get("name") != "cuboidmaps synth":
        raise CuboidmapsError(dj, "generator", f"{meta.name!r} (source {meta.source!r}) is not a cuboidmaps synth "
                                               f"dataset: truth renders need the generator's scene, which only "
                                               f"`cuboidmaps synth` datasets ({DATASET_NAME}) can rebuild")
    if gen.get("version") != GENERATOR_VERSION:
        raise CuboidmapsError(dj, "generator.version", f"made by generator version {gen.get('version')}, this code "
                                                       f"is version {GENERATOR_VERSION}: its scenes cannot be rebuilt")
    return {**gen, "hdr_scale": float(meta.hdr_scale)}


def home_index(dataset, home: str) -> int:
    """The generator's index of `home` (home0003 -> 3); CuboidmapsError if the dataset has no
    such home."""
    m = _HOME.match(str(home))
    if not m or not (Path(dataset) / schema.HOMES_DIR / str(home) / schema.HOME_JSON).is_file():
        raise CuboidmapsError(Path(dataset) / schema.HOMES_DIR / str(home), "home", f"no home {home!r} in this dataset")
    return int(m.group(1))


def _check_items(items) -> list[dict]:
    problems, out, seen = [], [], set()
    for i, it in enumerate(items):
        where = f"items[{i}]"
        if not isinstance(it, dict) or not {"id", "home", "point"} <= set(it):
            problems.append(Problem(None, where, "expected a dict with id, home and point"))
            continue
        jid = str(it["id"])
        if not jid or not set(jid) <= insertion._SAFE_ID or jid.startswith(".") or jid in seen:
            problems.append(Problem(None, f"{where}.id", f"{jid!r}: repeated, or not letters, digits, '-', '_', '.', '+'"))
        seen.add(jid)
        try:
            pt = [float(c) for c in it["point"]]
            assert len(pt) == 3 and all(abs(c) < 1e6 for c in pt)
        except (TypeError, ValueError, AssertionError):
            problems.append(Problem(None, f"{where}.point", f"expected 3 finite numbers, got {it['point']!r}"))
            continue
        out.append({"id": jid, "home": str(it["home"]), "point": pt})
    if problems:
        raise CuboidmapsError.from_problems(problems)
    return out


def _run_per_home(dataset: Path, gen: dict, by_home: dict, target: str, out_dir: Path, extra: dict, *,
                  executor: str, workers: int, progress: bool, desc: str) -> dict:
    """One job per home (`target(dataset, index, seed, plan_config, hdr_scale, items, out_dir, **extra)`);
    returns {item id: result}. Failed homes are reported after the others finished."""
    jobs = [ex.Job(home, target, {"dataset": str(dataset), "index": home_index(dataset, home), "seed": gen["seed"],
                                  "plan_config": gen["plan"], "hdr_scale": gen["hdr_scale"], "items": items,
                                  "out_dir": str(out_dir), **extra})
            for home, items in sorted(by_home.items())]
    results = ex.run_jobs(jobs, executor=executor, workers=workers, progress=progress, desc=desc)
    bad = [Problem(str(dataset / schema.HOMES_DIR / r.key), "render", f"failed after {r.attempts} attempt(s): {r.error}")
           for r in results if not r.ok]
    if bad:
        raise CuboidmapsError.from_problems(bad)
    return {k: v for r in results for k, v in r.result["results"].items()}


def true_envmaps(dataset, items: list[dict], out_dir, *, width: int = 256, samples: int = 64,
                 executor: str = "local", workers: int = 2, progress: bool = True, sun: bool = True) -> dict[str, Path]:
    """The true environment map at each item's point: {id: out_dir/<id>.exr}, each (width / 2,
    width, 3) float32, world-aligned equirect (cuboidmaps.conventions: the centre column looks
    along world +x), stored units, rendered in the generator's scene of the item's home with
    the synthetic renders' Cycles settings at `samples` spp. items: [{"id", "home", "point":
    [x, y, z] world metres}]. sun: add the sun's disc where the sun reaches the point (the
    generator hides its sun lamp from cameras, as the panoramas show it; without the disc an
    object lit by the map misses the direct sunlight `true_insertions` gives it; docs/rendering.md).
    out_dir/<id>.json records what made each map (its digest)."""
    root = Path(dataset)
    gen = generator_identity(root)
    items = _check_items(items)
    if isinstance(width, bool) or not isinstance(width, int) or width < 8 or width % 2:
        raise CuboidmapsError(None, "width", f"must be an even integer >= 8, got {width!r}")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise CuboidmapsError(None, "samples", f"must be an integer >= 1, got {samples!r}")
    ex.check_options(executor, workers, 0)
    out = Path(out_dir)
    ident = provenance.dataset_identity(root)["digest"]
    paths, todo = {}, {}
    for it in items:
        home_index(root, it["home"])
        it["digest"] = provenance.config_digest({**it, "dataset": ident, "width": width, "samples": samples,
                                                 "sun": bool(sun), "version": TRUTH_VERSION})
        exr, js = out / f"{it['id']}.exr", out / f"{it['id']}.json"
        v, probs = schema.read_json(js) if js.is_file() else (None, ["missing"])
        if not probs and isinstance(v, dict) and v.get("digest") == it["digest"] and exr.is_file():
            paths[it["id"]] = exr
        else:
            todo.setdefault(it["home"], []).append(it)
    if todo:
        done = _run_per_home(root, gen, todo, ENVMAP_TARGET, out, {"width": width, "samples": samples, "sun": bool(sun)},
                             executor=executor, workers=workers, progress=progress, desc="true envmaps")
        paths.update({k: Path(v) for k, v in done.items()})
    return {it["id"]: paths[it["id"]] for it in items}


def true_insertions(dataset, jobs: list[dict], out_dir, *, executor: str = "local", workers: int = 2,
                    progress: bool = True) -> list[dict]:
    """The object physically in the synthetic room, seen by the query camera: one result dict
    per job, in order, with render_insertions' keys ("composite" is the physical render itself,
    "object_exr" the object's pixels with coverage, "shadow_exr" the room with / without the
    object outside it, "mask" the object's pixels) plus "background_exr" (the room without the
    object). jobs: render_insertions' job dicts plus "home" (the envmap is not used: the room
    lights the object); the object rests at its point as given."""
    root = Path(dataset)
    gen = generator_identity(root)
    jobs = insertion.check_jobs(jobs, need_envmap=False)
    bad = [Problem(None, f"jobs[{i}].home", "missing (the home the object goes into)")
           for i, j in enumerate(jobs) if not j.get("home")]
    if bad:
        raise CuboidmapsError.from_problems(bad)
    ex.check_options(executor, workers, 0)
    out = Path(out_dir)
    ident = provenance.dataset_identity(root)["digest"]
    done, todo = {}, {}
    for j in jobs:
        home_index(root, j["home"])
        j["envmap"] = None
        digest = provenance.config_digest({"job": insertion.job_digest(j, "physical"), "dataset": ident,
                                           "version": TRUTH_VERSION})
        c = insertion.cached_result(out, j, digest)
        if c is not None and os.path.isfile(c.get("background_exr", "")):
            done[j["id"]] = c
        else:
            todo.setdefault(j["home"], []).append({**j, "digest": digest})
    if todo:
        res = _run_per_home(root, gen, todo, INSERTION_TARGET, out, {}, executor=executor, workers=workers,
                            progress=progress, desc="true insertions")
        done.update({k: {**v, "cached": False} for k, v in res.items()})
    return [done[j["id"]] for j in jobs]
