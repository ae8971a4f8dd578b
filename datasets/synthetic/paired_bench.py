"""`cuboidmaps bench synth-paired`: configurations of the dataset renders compared with the same
seeds, to say which knob buys what on the labels (issue 16's second pass).

For each panorama of `bench synth`'s selected section (the first 2 cameras of the first 3 demo
homes) and each configuration below, the panorama is rendered with the same SEEDS seeds
(common random numbers: a difference between two configurations is sharper than either's
error); the labels' values (`render_job.label_values`) are scored against one full-effects
reference (`settings.reference` at REFERENCE_SAMPLES spp, its own seed):
- error: the RMS over the seeds of one render's `settings.label_error` (what the noise target
  and the fixed preset's comparison use);
- noise: the faces' RMS of the relative standard deviation over the seeds (one render's);
- mean_bias: `settings.label_error` of the mean over the seeds (what averaging renders keeps:
  bias, plus the reference's own noise and noise / sqrt(seeds));
- cpu_s: the Blender child's CPU seconds of one render (mean; every thread).
Configurations (16 spp): `fixed` (bench.fixed_preset), `selection` (the selection with a
noise target, its samples fixed here), `selection_8_bounces` (its diffuse depth at the old 8),
`tree_on` / `tree_off` (its light tree either way: one of them is the selection),
`prefilter_none` / `prefilter_fast` / `prefilter_accurate` (its denoiser at quality BALANCED
without a prefilter / with the FAST one, the ACCURATE one at HIGH), `undenoised` (the selection
without a denoiser: the labels' bias without the denoiser's part; a label estimator only, since
a dataset keeps a denoised image for people and models), `undenoised_tree_on` (the same
with the light tree on), `blue_noise` (the selection with Cycles' blue-noise sampling pattern,
which spreads each pixel's error as blue noise, in place of settings.SAMPLING_PATTERN). At the demo's width
(WIDE_WIDTH) the panoramas whose camera space has its own fixture or window take `fixed`, the
three prefilters and the tree either way, with WIDE_SEEDS seeds. Per configuration the summary gives the median over panoramas of
error^2 x CPU over the fixed preset's (below 1: a better use of the time), of the CPU fraction
and of the error ratio, and the bound `time_at_fixed_error_over_fixed`: the CPU at which the
configuration would reach the fixed preset's error (`time_at_error`: its noise and bias measured
here, CPU linear in the samples through a 1-spp render of it and the 16-spp ones) over the
fixed preset's, as a sampler that knew each panorama's noise and bias would take it (pilots
left out), and how many panoramas no sample count brings there (`unreachable`: the bias alone
is above the fixed preset's error). Unlike error^2 x CPU, which treats the whole error as noise
falling with the samples, it holds a bias that samples do not lower: it is the score issue 16's
time target asks for. No best-of-configurations per panorama is taken: with SEEDS seeds the
least of eight noisy estimates is biased low (docs/accuracy_time.md, "Fourth pass").

Section `pilots` (at WIDTH): what the noise target's pilots predict against what they are
meant to predict. PILOT_REPS pilot pairs per panorama with their own seeds
(`render_job.noise_target_samples`, the selection's own pilots; the render after them capped
at MIN_SAMPLES so that it costs little), each pair's unscaled estimate carried to the
selection's 16 spp (`settings.predicted_error`), against the `selection` configuration's
measured noise (its faces' spread over the same SEEDS seeds, not its error against the
reference, which also holds the denoiser's bias). The summary gives the median of predicted
over measured over every pair and panorama, and the standard deviation of its logarithm (the
pilots' scatter, the measured noise's own uncertainty with SEEDS seeds included).
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from cuboidmaps import blender
from cuboidmaps.errors import UsageError

from . import settings as settings_mod
from .bench import (JOB, REFERENCE_SEEDS, SELECTED_CAMERAS, SELECTED_HOMES, fixed_preset, label_values_of, rms,
                    side_seeds)
from .generate import resolve_config
from .plan import generate_home
from .render_job import label_items

SEEDS, WIDE_SEEDS = 6, 4
#: Pilot pairs per panorama in section `pilots`, and their seeds' offset from the panorama's
#: (each pair takes seed + 1, + 2 as the dataset's renders do).
PILOT_REPS = 8
PILOT_SEED_OFFSET = 104729
WIDTH, WIDE_WIDTH = 128, 256
REFERENCE_SAMPLES = 256


def configurations(plan, camera: int, width: int, samples: int, wide: bool) -> dict[str, dict]:
    """{name: settings} of one panorama (see the module docstring)."""
    sel = settings_mod.select(plan, samples, camera=camera, resolution=width, noise_target=settings_mod.NOISE_TARGET)
    out = {"fixed": fixed_preset(plan, samples)}
    if not wide:
        out["selection"] = sel
        out["selection_8_bounces"] = settings_mod.with_cycles(sel, diffuse_bounces=settings_mod.DIFFUSE_BASE)
    out["tree_on"] = settings_mod.with_cycles(sel, use_light_tree=True)
    out["tree_off"] = settings_mod.with_cycles(sel, use_light_tree=False)
    out["prefilter_none"] = settings_mod.with_cycles(sel, **settings_mod.NOISE_TARGET_DENOISER)
    out["prefilter_fast"] = settings_mod.with_cycles(sel, denoising_quality="BALANCED", denoising_prefilter="FAST")
    out["prefilter_accurate"] = settings_mod.with_cycles(sel, **settings_mod.FIXED_DENOISER)
    out["undenoised"] = settings_mod.with_cycles(sel, use_denoising=False)
    if not wide:
        out["undenoised_tree_on"] = settings_mod.with_cycles(sel, use_denoising=False, use_light_tree=True)
        out["blue_noise"] = settings_mod.with_cycles(sel, sampling_pattern="BLUE_NOISE")
    return out


def time_at_error(noise: float, mean_bias: float, seeds: int, samples: int, cpu_s: float, cpu_1spp_s: float,
                  target: float) -> tuple[float, float] | None:
    """(samples, CPU seconds) at which a configuration measured at `samples` spp (its faces'
    relative `noise` of one render, the `mean_bias` of its `seeds` renders' mean, CPU seconds
    `cpu_s` there and `cpu_1spp_s` at 1 spp) reaches the relative error `target`, under
    error^2 = B^2 + noise^2 x samples / n with B^2 = mean_bias^2 - noise^2 / seeds (the mean of
    the seeds holds noise / sqrt(seeds); the reference's own noise stays in B, so B is an upper
    bound) held constant in n (the denoiser's part falls slowly with the samples, the thesis
    cut's on an undenoised image about as 1 / n: there n is an upper bound), at least 1 spp; the
    CPU linear in the samples through the two measured renders. None where B >= target: no
    sample count reaches it."""
    b2 = max(mean_bias ** 2 - noise ** 2 / seeds, 0.0)
    if target ** 2 <= b2:
        return None
    n = max(samples * noise ** 2 / (target ** 2 - b2), 1.0)
    return n, cpu_1spp_s + (cpu_s - cpu_1spp_s) * (n - 1.0) / (samples - 1.0)


def config_stats(runs: list[dict], ref: dict) -> dict:
    """error / noise / mean_bias (module docstring) of label values `runs` (one dict per seed,
    keys "f<id>" / "l<id>") against `ref`. Known answers in tests/test_accuracy_time.py."""
    errs = [settings_mod.label_error(v, ref) for v in runs]
    keys = [k for k in ref if all(k in v for v in runs)]
    mean = {k: float(np.mean([v[k] for v in runs])) for k in keys}
    faces = [k for k in keys if k.startswith("f") and mean[k] > 0]
    noise = None
    if faces and len(runs) > 1:
        noise = rms([np.std([v[k] for v in runs], ddof=1) / mean[k] for k in faces])
    return {"error": rms(errs) if None not in errs else None,
            "noise": noise, "mean_bias": settings_mod.label_error(mean, ref)}


def _panorama(tmp: Path, demo, index: int, cam: int, width: int, n_seeds: int, wide: bool,
              ref_samples: int = REFERENCE_SAMPLES) -> list[dict]:
    plan = generate_home(demo.seed, index, demo.plan)
    configs = configurations(plan, cam, width, demo.samples, wide)
    seeds = side_seeds(index, cam, n_seeds)
    variants = [{"name": "ref", "settings": settings_mod.reference(ref_samples), "seed": REFERENCE_SEEDS[0]}]
    variants += [{"name": f"{c}_{j}", "settings": s, "seed": sd} for c, s in configs.items() for j, sd in enumerate(seeds)]
    # each configuration at 1 spp: its fixed costs (the denoiser's, the render's), for time_at_error
    variants += [{"name": f"{c}_1spp", "settings": settings_mod.with_cycles(s, samples=1), "seed": seeds[0]}
                 for c, s in configs.items()]
    pilot_seeds = [] if wide else [s + PILOT_SEED_OFFSET for s in side_seeds(index, cam, PILOT_REPS)]
    if pilot_seeds:  # the selection's pilots; the render after them capped at MIN_SAMPLES (cheap)
        cheap = settings_mod.select(plan, settings_mod.MIN_SAMPLES, camera=cam, resolution=width,
                                    noise_target=settings_mod.NOISE_TARGET)
        variants += [{"name": f"pilot_{j}", "settings": cheap, "noise_target": settings_mod.NOISE_TARGET, "seed": sd}
                     for j, sd in enumerate(pilot_seeds)]
    d = tmp / f"paired_{width}_{index}_{cam}"
    r = blender.run_job(JOB, {"index": index, "seed": 0, "plan_config": demo.plan.to_json(), "camera": cam,
                              "resolution": width, "variants": variants, "out_dir": str(d)}, threads=2)
    faces, lights = label_items(plan, cam)
    ref = label_values_of(d, "ref", faces, lights)
    rows = []
    for c, s in configs.items():
        st = config_stats([label_values_of(d, f"{c}_{j}", faces, lights) for j in range(n_seeds)], ref)
        cpu = float(np.mean([r["cpu_seconds"][f"{c}_{j}"] for j in range(n_seeds)]))
        rows.append({"section": "paired", "width": width, "home": plan.id, "camera": plan.cameras[cam].id,
                     "config": c, "seeds": n_seeds, "samples": s["cycles"]["samples"],
                     "diffuse_bounces": s["cycles"]["diffuse_bounces"], "light_tree": bool(s["cycles"]["use_light_tree"]),
                     "prefilter": s["cycles"]["denoising_prefilter"], "denoised": bool(s["cycles"]["use_denoising"]),
                     "sampling_pattern": s["cycles"]["sampling_pattern"],
                     **{k: None if v is None else round(v, 5) for k, v in st.items()}, "cpu_s": round(cpu, 3),
                     "cpu_1spp_s": round(r["cpu_seconds"][f"{c}_1spp"], 4)})
    if pilot_seeds:
        measured = next(x["noise"] for x in rows if x["config"] == "selection")
        pred = [pilot_prediction(r["noise"][f"pilot_{j}"], width, demo.samples) for j in range(len(pilot_seeds))]
        pred = [p for p in pred if p is not None]
        rows.append({"section": "pilots", "width": width, "home": plan.id, "camera": plan.cameras[cam].id,
                     "pilot_pairs": len(pilot_seeds), "samples": demo.samples, "measured_noise": measured,
                     "predicted_noise": [round(p, 5) for p in pred],
                     "predicted_over_measured": [round(p / measured, 4) for p in pred] if measured else []})
    return rows


def pilot_prediction(record: dict, width: int, samples: int) -> float | None:
    """The noise one pilot pair predicts at `samples` spp and `width` (unscaled, as
    settings.noise_samples reads it before PILOT_NOISE_FACTOR), from a
    `render_job.noise_target_samples` record."""
    if record["pilot_error"] is None:
        return None
    w, h = record["pilot_resolution"]
    frac = (w * h) / (width * (width // 2))
    return settings_mod.predicted_error(record["pilot_error"], record["pilot_samples"], samples, frac)


def summarise(rows: list[dict]) -> dict:
    """Per width and configuration: medians over panoramas of error^2 x CPU over the fixed
    preset's, of CPU over the fixed preset's and of error over the fixed preset's, and where the
    rows carry what it reads `_bound`'s time_at_fixed_error_over_fixed and unreachable; under
    "pilots" (where the section ran) the median and log-sd of predicted over measured noise."""
    out: dict = {}
    pilots = [x for r in rows if r.get("section") == "pilots" for x in r["predicted_over_measured"]]
    if pilots:
        out["pilots"] = {"median_predicted_over_measured": round(float(np.median(pilots)), 3),
                         "log_sd": round(float(np.std(np.log(pilots))), 3), "pairs": len(pilots),
                         "panoramas": sum(r.get("section") == "pilots" for r in rows)}
    rows = [r for r in rows if r.get("section") != "pilots"]
    for width in sorted({r["width"] for r in rows}):
        at = [r for r in rows if r["width"] == width]
        fixed = {(r["home"], r["camera"]): r for r in at if r["config"] == "fixed"}
        per: dict = {}
        for r in at:
            f = fixed[(r["home"], r["camera"])]
            if r["error"] is None or not f["error"]:
                continue
            per.setdefault(r["config"], []).append(
                ((r["error"] ** 2 * r["cpu_s"]) / (f["error"] ** 2 * f["cpu_s"]), r["cpu_s"] / f["cpu_s"],
                 r["error"] / f["error"]))
        out[str(width)] = {c: {"error2_cpu_over_fixed": round(float(np.median([x[0] for x in v])), 3),
                               "cpu_over_fixed": round(float(np.median([x[1] for x in v])), 3),
                               "error_over_fixed": round(float(np.median([x[2] for x in v])), 3),
                               "panoramas": len(v)} for c, v in per.items()}
        for c, v in _bound(at, fixed).items():
            out[str(width)][c].update(v)
    return out


def _bound(rows: list[dict], fixed: dict) -> dict:
    """Per configuration: time_at_error's CPU at the fixed preset's error over the fixed
    preset's CPU, its median over panoramas (None where that median is unreachable) and the
    count of panoramas where it is unreachable. Rows without the fields it reads are left out."""
    need = ("noise", "mean_bias", "seeds", "samples", "cpu_s", "cpu_1spp_s")
    per: dict = {}
    for r in rows:
        f = fixed[(r["home"], r["camera"])]
        if any(r.get(k) is None for k in need) or not f.get("error"):
            continue
        t = time_at_error(r["noise"], r["mean_bias"], r["seeds"], r["samples"], r["cpu_s"], r["cpu_1spp_s"], f["error"])
        per.setdefault(r["config"], []).append(math.inf if t is None else t[1] / f["cpu_s"])
    out = {}
    for c, v in per.items():
        m = float(np.median(v))
        out[c] = {"time_at_fixed_error_over_fixed": None if math.isinf(m) else round(m, 3),
                  "unreachable": sum(math.isinf(x) for x in v)}
    return out


def run(args) -> dict:
    """The bench (module docstring); --quick: one panorama at 64 x 32, two seeds, 64-spp reference.
    --seeds N: seeds a configuration at WIDTH (default SEEDS; the bound's bias estimate tightens
    with them: docs/accuracy_time.md's fourth pass took 16); --homes K: the first K demo homes
    (default SELECTED_HOMES, bench synth's)."""
    quick = bool(getattr(args, "quick", False))
    demo = resolve_config("demo")
    n_seeds, n_homes = getattr(args, "seeds", None), getattr(args, "homes", None)
    if n_seeds is not None and n_seeds < 2:
        raise UsageError(None, "--seeds", f"synth-paired needs at least 2 seeds a configuration (its noise is their "
                                          f"spread), got {n_seeds}")
    if n_homes is not None and not 1 <= n_homes <= demo.homes:
        raise UsageError(None, "--homes", f"synth-paired takes 1 to {demo.homes} demo homes, got {n_homes}")
    seeds = n_seeds or (2 if quick else SEEDS)
    t0 = time.perf_counter()
    rows: list[dict] = []
    ref_samples = 64 if quick else REFERENCE_SAMPLES
    pans = [(0, 0)] if quick else [(i, c) for i in range(n_homes or SELECTED_HOMES) for c in range(SELECTED_CAMERAS)]
    with tempfile.TemporaryDirectory(prefix="cuboidmaps-bench-paired-") as tmp:
        tmp = Path(tmp)
        for index, cam in pans:
            rows += _panorama(tmp, demo, index, cam, 64 if quick else WIDTH, seeds, False, ref_samples)
        for index, cam in ([] if quick else pans):
            if not settings_mod.scene_facts(generate_home(demo.seed, index, demo.plan), cam)["lit_only_indirectly"]:
                rows += _panorama(tmp, demo, index, cam, WIDE_WIDTH, WIDE_SEEDS, True, ref_samples)
    return {"quick": quick, "summary": summarise(rows), "reference_samples": ref_samples,
            "bench_seconds": round(time.perf_counter() - t0, 1), "table": rows}
