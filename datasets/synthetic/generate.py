"""The `cuboidmaps synth` driver: presets, the identity of an output folder, resume, the executor.

Never imports bpy: each home is one job (`render_job.render_home`) that the executor runs in a
fresh child process. A home appears under its final name only by the durable rename of a
finished temporary folder, with its manifest of file hashes written last (progress.py). A
rerun after a crash, a kill -9 or a full disk checks every finished home against its manifest
(a home that does not match is completed again), keeps the whole panoramas of unfinished homes
and renders only the panoramas they lack; temporaries are judged stale by their owner file
(host, pid, start time: cuboidmaps.owner), never by a pid alone.

The output folder's identity is dataset.json's "generator" entry (a digest of the generator's
code, Blender's and OpenEXR's versions, seed, resolution, samples, plan parameters): a folder
holding another dataset, or one made by other code, is refused before anything is written. The
number of homes is not part of it: home i depends only on (seed, i), so a dataset grows by
rerunning with a larger --homes.
"""
from __future__ import annotations

import functools
import json
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from cuboidmaps import durable, owner, provenance, schema
from cuboidmaps import executor as ex
from cuboidmaps.errors import CuboidmapsError, UsageError, os_error_line

from .plan import GENERATOR_VERSION, HDR_SCALE, LIGHT_STRENGTH, SMALL, STANDARD, PlanConfig, home_id
from . import progress as progress_mod
from .progress import TMP_PREFIX

JOB_TARGET = "cuboidmaps.datasets.synthetic.render_job:render_home"
LOG_NAME = "synth_runs.jsonl"
DATASET_NAME = "cuboidmaps-synthetic"
#: tiny: tests, seconds; demo: the main job, minutes on 2 cores; paper: the thesis's scale
#: (1000 homes, 8K), to run on a cluster (docs/architecture.md, "Synthetic homes").
PRESETS = {
    "tiny": {"homes": 2, "resolution": 128, "samples": 16, "plan": SMALL},
    "demo": {"homes": 8, "resolution": 256, "samples": 16, "plan": replace(STANDARD, plan_height_error=0.2)},
    "paper": {"homes": 1000, "resolution": 8192, "samples": 512, "plan": STANDARD},
}
MAX_RESOLUTION = 16384


@dataclass(frozen=True)
class SynthConfig:
    """A resolved run: preset name, number of homes, seed (>= 0), panorama width in pixels
    (even, height = width / 2), Cycles samples per pixel, and the plan parameters."""

    preset: str
    homes: int
    seed: int
    resolution: int
    samples: int
    plan: PlanConfig
    #: relative RMS error of the faces' ambient and fixtures' strengths a panorama's render
    #: stops at (settings.py's pilots choose its samples, at most `samples`); None: `samples` each
    noise_target: float | None = None

    def identity(self) -> dict:
        """What makes two runs the same dataset (everything but the number of homes): the
        digest of the code that makes a home's bytes (`generator_source`), the Blender and
        OpenEXR versions that render and write them, and the flags."""
        return {"name": "cuboidmaps synth", "version": GENERATOR_VERSION, "source": generator_source()["digest"],
                "blender": provenance.package_version("bpy"), "openexr": provenance.package_version("OpenEXR"),
                "seed": self.seed,
                "resolution": [self.resolution, self.resolution // 2], "samples": self.samples,
                "plan": self.plan.to_json(),
                # only when set: datasets made without it keep their identity (and bytes)
                **({"noise_target": self.noise_target} if self.noise_target is not None else {})}


#: the modules whose code makes a home's bytes: the render job and all it imports of this
#: package (plan, scene, settings, colour, the kernel's Blender, EXR and JSON writers)
SOURCE_MODULES = ("cuboidmaps.datasets.synthetic.render_job",)


@functools.lru_cache(maxsize=1)
def generator_source() -> dict:
    """{"digest", "files"} of SOURCE_MODULES (provenance.source_digest): part of the identity,
    so a resume after a change of the generator's code cannot mix homes of two generators."""
    return provenance.source_digest(list(SOURCE_MODULES))


def resolve_config(preset: str = "demo", homes: int | None = None, seed: int = 0, resolution: int | None = None,
                   samples: int | None = None, plan_height_error: float | None = None,
                   noise_target: float | None = None) -> SynthConfig:
    """A preset with the given overrides; UsageError for any value out of range.
    plan_height_error: metres, >= 0 (PlanConfig.plan_height_error; default: the preset's).
    noise_target: relative error in (0, 1) (SynthConfig.noise_target; default: none)."""
    if preset not in PRESETS:
        raise UsageError(None, "--preset", f"expected one of {', '.join(PRESETS)}, got {preset!r}")
    p = PRESETS[preset]
    homes = p["homes"] if homes is None else homes
    resolution = p["resolution"] if resolution is None else resolution
    samples = p["samples"] if samples is None else samples
    for flag, v, lo in (("--homes", homes, 1), ("--seed", seed, 0), ("--samples", samples, 1),
                        ("--resolution", resolution, 16)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise UsageError(None, flag, f"must be an integer >= {lo}, got {v!r}")
    if resolution % 2 or resolution > MAX_RESOLUTION:
        raise UsageError(None, "--resolution", f"the panorama width must be even and at most {MAX_RESOLUTION} "
                                               f"(the height is half of it), got {resolution}")
    plan = p["plan"]
    if plan_height_error is not None:
        if isinstance(plan_height_error, bool) or not isinstance(plan_height_error, (int, float)) \
                or not 0 <= plan_height_error <= 1.0:
            raise UsageError(None, "--plan-height-error", f"must be metres in 0..1, got {plan_height_error!r}")
        plan = replace(plan, plan_height_error=float(plan_height_error))
    if noise_target is not None and (isinstance(noise_target, bool) or not isinstance(noise_target, (int, float))
                                     or not 0 < noise_target < 1):
        raise UsageError(None, "--noise-target", f"must be a relative error in (0, 1), e.g. 0.01, got {noise_target!r}")
    return SynthConfig(preset=preset, homes=homes, seed=seed, resolution=resolution, samples=samples, plan=plan,
                       noise_target=None if noise_target is None else float(noise_target))


def dataset_meta(cfg: SynthConfig) -> schema.DatasetMeta:
    """dataset.json for a synthetic dataset: the thesis's thresholds profile, HDR_SCALE and the
    generator identity (so the same flags always give the same bytes)."""
    return schema.DatasetMeta(name=DATASET_NAME, source="synthetic", hdr_scale=HDR_SCALE,
                              thresholds=schema.THESIS_THRESHOLDS, extra={"generator": cfg.identity()})


def check_output(out: Path, cfg: SynthConfig) -> bool:
    """Refuse (UsageError, nothing written) an output path that is a file, a non-empty folder
    without dataset.json, or a folder whose dataset.json describes another dataset. Returns
    whether the folder already holds this dataset."""
    if out.exists() and not out.is_dir():
        raise UsageError(out, "--out", "exists and is not a folder")
    if not out.is_dir():
        return False
    dj = out / schema.DATASET_JSON
    if not dj.exists():
        if any(out.iterdir()):
            raise UsageError(out, "--out", "is not empty and holds no dataset.json; refusing to write a "
                                           "synthetic dataset into it (choose a new or empty folder)")
        return False
    v, probs = schema.read_json(dj)
    if probs:
        raise UsageError(dj, probs[0].field, f"cannot tell which dataset this folder holds: {probs[0].message}")
    want = dataset_meta(cfg).to_json()
    have_gen = v.get("generator") if isinstance(v, dict) else None
    if not isinstance(v, dict) or v.get("source") != "synthetic" or have_gen != want["generator"]:
        diffs = []
        if isinstance(have_gen, dict):
            for k in ("version", "source", "blender", "openexr", "seed", "resolution", "samples"):
                if have_gen.get(k) != want["generator"][k]:
                    diffs.append(f"{k} {json.dumps(have_gen.get(k))} here, {json.dumps(want['generator'][k])} asked")
            have_plan = have_gen.get("plan") if isinstance(have_gen.get("plan"), dict) else {}
            for k, v in want["generator"]["plan"].items():
                if have_plan.get(k) != v:
                    diffs.append(f"plan.{k} {json.dumps(have_plan.get(k))} here, {json.dumps(v)} asked")
        else:
            diffs.append(f"source {v.get('source') if isinstance(v, dict) else None!r}, not a cuboidmaps synth dataset")
        raise UsageError(dj, "generator", "this folder holds a different dataset (" + "; ".join(diffs) +
                                          "); choose another --out, or the same flags as before to resume")
    return True


pid_alive = owner.pid_alive


def remove_stale_temporaries(out: Path) -> list[str]:
    """Tidy the homes/.tmp-<home>-<pid> folders whose owner is gone (cuboidmaps.owner: host,
    pid and start time): the whole panoramas of this dataset's identity are kept for the next
    job of their home, everything else is removed. Returns the names of the folders removed."""
    return progress_mod.tidy_stale(out)["removed"]


def check_homes(out: Path, n_homes: int, verify: str) -> tuple[list[str], dict[str, list[str]]]:
    """(homes that are whole, {home: files that do not match its manifest}) among the first
    n_homes finished homes of `out`. A damaged home is set aside (progress.set_aside) so that
    its job keeps the panoramas that match and renders the rest."""
    whole, damaged = [], {}
    for i in range(n_homes):
        hid = home_id(i)
        if not (out / schema.HOMES_DIR / hid).is_dir():
            continue
        progress_mod.drop_owner_file(out / schema.HOMES_DIR / hid)  # a kill right after the rename
        bad = progress_mod.check_manifest(out / schema.HOMES_DIR / hid, verify)
        if bad:
            damaged[hid] = bad
            progress_mod.set_aside(out, hid, bad)
        else:
            whole.append(hid)
    return whole, damaged


def home_job(out: Path, cfg: SynthConfig, index: int) -> ex.Job:
    """The executor job that renders home `index` of `cfg` into `out`."""
    return ex.Job(home_id(index), JOB_TARGET, {"dataset": str(out.resolve()), "index": index, "seed": cfg.seed,
                                               "plan_config": cfg.plan.to_json(), "resolution": cfg.resolution,
                                               "samples": cfg.samples, "noise_target": cfg.noise_target})


def generate(out: str | os.PathLike, cfg: SynthConfig, *, executor: str = "local", workers: int = 2,
             retries: int = 2, timeout: float | None = None, progress: bool = True, threads: int | None = None,
             verify: str = "hashes", on_result: Callable[[ex.JobResult], None] | None = None) -> dict:
    """Generate (or complete) the dataset `cfg` in `out`. Returns a summary dict: homes asked,
    rendered now, skipped (already complete), failed (keys and errors), retried, panoramas
    rendered now and reused (finished by an earlier attempt), damaged homes found on resume,
    wall seconds and the median render seconds per panorama. Raises CuboidmapsError after the
    other homes completed if any home failed every attempt or the run log could not be written.
    threads: Cycles threads per job (default: the executor's); verify: how finished homes are
    checked against their manifests ("hashes": every file's sha256; "sizes": sizes only).
    on_result: called with each home's JobResult as it ends (after it is logged)."""
    out = Path(out)
    ex.check_options(executor, workers, retries, threads)
    if timeout is not None and not timeout > 0:
        raise UsageError(None, "--timeout", f"must be > 0 seconds, got {timeout}")
    if verify not in progress_mod.VERIFY_MODES:
        raise UsageError(None, "--verify", f"expected one of {', '.join(progress_mod.VERIFY_MODES)}, got {verify!r}")
    check_output(out, cfg)
    # dataset.json before homes/: a kill between the two leaves a folder the rerun recognises
    # (homes/ alone would be "not empty and holds no dataset.json": refused; the fault suite)
    durable.make_dirs(out)
    schema.write_json(out / schema.DATASET_JSON, dataset_meta(cfg).to_json())
    durable.make_dirs(out / schema.HOMES_DIR)
    remove_stale_temporaries(out)
    t0 = time.perf_counter()
    whole, damaged = check_homes(out, cfg.homes, verify)
    skipped = list(whole)
    todo = [home_job(out, cfg, i) for i in range(cfg.homes) if home_id(i) not in whole]
    log = out / LOG_NAME
    log_errors: list[OSError] = []

    def record(r: ex.JobResult) -> None:
        entry = {"time": time.strftime("%Y-%m-%dT%H:%M:%S"), "home": r.key, "ok": r.ok, "attempts": r.attempts,
                 "seconds": round(r.seconds, 3), "executor": executor, "workers": workers,
                 "error": r.error, **({k: r.result[k] for k in ("status", "panoramas", "render_seconds",
                                                                "build_seconds", "pixels", "samples")
                                       if k in r.result} if r.result else {})}
        try:
            durable.append_line(log, json.dumps(entry, sort_keys=True))
        except OSError as e:  # a full disk: the homes matter more than their log; reported at the end
            log_errors.append(e)
        if on_result is not None:
            on_result(r)

    results = ex.run_jobs(todo, executor=executor, workers=workers, threads=threads, retries=retries,
                          timeout=timeout, progress=progress, desc="synth homes", on_result=record)
    kept = progress_mod.tidy_stale(out)["kept"]  # what killed or timed-out attempts left
    failed = [r for r in results if not r.ok]
    per_pano = [s for r in results if r.ok and r.result for s in r.result.get("render_seconds", [])]
    summary = {
        "out": str(out), "homes": cfg.homes,
        "rendered": sum(1 for r in results if r.ok and r.result.get("status") == "rendered"),
        # complete already, or finished meanwhile by another run into the same folder
        "skipped": len(skipped) + sum(1 for r in results if r.ok and r.result.get("status") == "exists"), "failed": [{"home": r.key, "error": r.error} for r in failed],
        "retried": [{"home": r.key, "attempts": r.attempts} for r in results if r.attempts > 1],
        "panoramas_rendered": sum(r.result.get("panoramas", 0) - r.result.get("reused", 0)
                                  for r in results if r.ok and r.result and r.result.get("status") == "rendered"),
        "panoramas_reused": sum(r.result.get("reused", 0) for r in results if r.ok and r.result),
        "damaged": {h: bad[:5] for h, bad in damaged.items()},
        "progress_kept": kept,
        "seconds": round(time.perf_counter() - t0, 2),
        "median_panorama_seconds": round(float(np.median(per_pano)), 3) if per_pano else None,
        "executor": executor, "workers": workers, "threads": threads,
        "resolution": [cfg.resolution, cfg.resolution // 2], "samples": cfg.samples, "seed": cfg.seed,
    }
    problems = [schema.Problem(str(out / schema.HOMES_DIR / r.key), "render",
                               f"failed after {r.attempts} attempt(s): {r.error}"
                               + (f"; its {kept[t]} whole panorama(s) are kept" if (t := _kept_name(kept, r.key)) else "")
                               + ("; the other homes completed" if len(failed) < cfg.homes else "")
                               + "; rerun the same command to retry") for r in failed]
    if log_errors:
        problems.append(schema.Problem(str(log), "", f"cannot be written ({os_error_line(log_errors[0])}); "
                                                     f"{len(log_errors)} attempt record(s) are missing from the log"))
    if problems:
        err = CuboidmapsError.from_problems(problems)
        err.summary = summary
        raise err
    return summary


def _kept_name(kept: dict, home: str) -> str | None:
    return next((name for name in kept if name.startswith(f"{TMP_PREFIX}{home}-")), None)


# ---------------------------------------------------------------- what the renders hold
def calibration(dataset: str | os.PathLike, min_pixels: int = 20) -> dict:
    """Where the stored HDR values of a synthetic dataset fall, from the truth.json mask
    statistics: the ambient of every face of a panorama's own space it shows with at least
    `min_pixels` pixels (the thesis's rule: mean of values <= 15000), and the mean pixel value
    of every fixture it shows with at least `min_pixels` pixels. Percentiles 5/25/50/75/95 and
    the share inside the thesis's ranges (ambient 250..3500, lights 14000..45000)."""
    amb, lights, ratio = [], [], []
    pairs = sees = panos = 0
    for h in schema.home_dirs(dataset):
        tr = json.loads((h / "truth.json").read_text(encoding="utf-8"))
        leg = {str(e["id"]): e for e in tr["legend"]}
        strength = {li["id"]: li["strength"] for li in tr["lights"]}
        pairs += len(tr["pairs"])
        sees += len(tr["sees"])
        for p in tr["panoramas"]:
            panos += 1
            for k, st in p.get("mask_stats", {}).items():
                e = leg[k]
                if st["pixels"] < min_pixels:
                    continue
                if e["kind"] == "space_face" and e["space"] == p["space"] and st["ambient"] is not None:
                    amb.append(st["ambient"])
                elif e["kind"] == "light":
                    lights.append(st["mean"])
                    ratio.append(st["max"] / strength[e["light"]])

    def pct(v):
        return [round(float(x), 1) for x in np.percentile(v, [5, 25, 50, 75, 95])] if v else None

    a, li = np.asarray(amb), np.asarray(lights)
    return {
        "panoramas": panos, "pairs": pairs, "sees": sees,
        "face_ambient_percentiles_5_25_50_75_95": pct(amb),
        "face_ambient_share_in_250_3500": round(float(np.mean((a >= 250) & (a <= 3500))), 3) if len(a) else None,
        "face_ambient_share_dark_mid_bright": [round(float(np.mean(a < 750)), 3),
                                               round(float(np.mean((a >= 750) & (a < 2375))), 3),
                                               round(float(np.mean(a >= 2375)), 3)] if len(a) else None,
        "light_pixel_mean_percentiles_5_25_50_75_95": pct(lights),
        "light_share_in_14000_45000": round(float(np.mean((li >= 14000) & (li <= 45000))), 3) if len(li) else None,
        "light_max_over_strength_median": round(float(np.median(ratio)), 4) if ratio else None,
        "light_strength_range": list(LIGHT_STRENGTH),
    }
