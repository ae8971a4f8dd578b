"""`cuboidmaps bench synth`: what a synthetic panorama costs, what the scene-driven settings buy
and lose, and how the generator scales.

Five measurements, each in Blender children (the bench process never imports bpy):
- cost: render seconds of one panorama (one thread, scene built, kernels warm) on a grid of
  resolutions x samples; a least-squares fit t = a + b * pixels * samples projects the paper
  preset (8192 x 4096) per panorama and for the thesis's 16000 panoramas;
- effects: on a plain home (no glossy material) and a glossy, glazed one, for every effect the
  selection turned off and every approximation it keeps (8 diffuse bounces, the indirect
  clamp): its bias (a high-sample render with the effect off against one with it on,
  everything else as in the reference, both unclamped and undenoised, with the same seed so
  that their difference is mostly the effect's; the noise floor is the reference with another
  seed), the time it saves at the dataset's samples, and the
  error of a dataset-samples render with it on; on the glossy home also what dropping the
  effects it keeps on (glossy bounces, reflective caustics) would cost; plus the total error of the dataset's own render
  (selected settings at the preset's samples) against the reference, with and without
  denoising; and the panoramas on glossy floors of two glossy homes with and without Cycles'
  glossy filter (the evidence for blur_glossy 0). These renders use 2 threads; the cost grid 1. Errors: relative mean absolute error over the image,
  and the mean relative error of the per-face ambient (the thesis's rule) that labelling uses;
- selected: on panoramas of the demo homes, the scene-selected settings with a noise target
  (the fixed preset's error) against the fixed preset: CPU time fraction, errors, the pilots'
  predicted noise beside the measured, the selection's bias (`_selected`);
- homes: one serial run of several small homes, the time at which each home completes, and a
  linear fit against homes and against panoramas;
- executors: the same homes with Ray (2 workers) and serially, wall times, speed-up, and
  whether the files are bit-identical.
"""
from __future__ import annotations

import hashlib
import tempfile
import time
from pathlib import Path

import numpy as np

from cuboidmaps import blender, hdrio
from cuboidmaps import schema

from . import settings as settings_mod
from .generate import generate, resolve_config
from .plan import STANDARD, generate_home
from .render_job import FACES_CHANNEL, FACES_EXR, panorama_seed
from .scene import legend

JOB = "cuboidmaps.datasets.synthetic.render_job:render_variants"
THESIS_PANORAMAS = 16000
#: The selected-vs-fixed section: the first cameras of the first demo homes (a full-effects
#: 256-spp reference each: the bench's costliest renders).
SELECTED_HOMES = 3
SELECTED_CAMERAS = 2


def _find_home(want_glossy: bool, seed: int = 0) -> tuple[int, int]:
    """(home index, camera index) of the first STANDARD home whose glossiness is `want_glossy`
    (glossy homes also glazed) with windows, and of its first camera facing a passageway."""
    for i in range(200):
        p = generate_home(seed, i, STANDARD)
        if p.has_glossy != want_glossy or not p.windows or (want_glossy and not p.has_glass):
            continue
        if any(m.kind == "glossy" for m in p.materials.values()) != want_glossy:
            continue
        for k, c in enumerate(p.cameras):
            if c.facing is not None and p.space(c.space).kind == "room" and any(
                    li.space == c.space for li in p.lights):
                return i, k
    raise RuntimeError("no suitable home in the first 200")


def _variants(index, camera, resolution, variants, out, threads=1) -> dict:
    return blender.run_job(JOB, {"index": index, "seed": 0, "plan_config": STANDARD.to_json(), "camera": camera,
                                 "resolution": resolution, "variants": variants, "out_dir": str(out)},
                           threads=threads)["seconds"]


def _errors(out: Path, name: str, ref: str, leg: dict) -> dict:
    """Relative MAE over the image and mean relative per-face ambient error of out/name
    against out/ref (channel means; faces of spaces with >= 20 pixels and a non-zero ambient)."""
    a = hdrio.read_rgb(out / f"{name}.exr").mean(axis=2, dtype=np.float64)
    r = hdrio.read_rgb(out / f"{ref}.exr").mean(axis=2, dtype=np.float64)
    m = hdrio.read_channel(out / f"{ref}.{FACES_EXR}", FACES_CHANNEL).astype(np.int64)
    rel = []
    for i in np.unique(m):
        e = leg.get(int(i))
        sel = m == i
        if e is None or e["kind"] != "space_face" or sel.sum() < 20:
            continue
        va, vr = a[sel], r[sel]
        keep = vr <= schema.THESIS_THRESHOLDS.ambient_max
        if keep.sum() < 20 or vr[keep].mean() <= 0:
            continue
        rel.append(abs(va[keep].mean() - vr[keep].mean()) / vr[keep].mean())
    return {"image_rel_mae": round(float(np.abs(a - r).mean() / r.mean()), 5),
            "face_ambient_rel_err": round(float(np.mean(rel)), 5) if rel else None}


def _cost(tmp: Path, quick: bool) -> dict:
    index, camera = _find_home(False)
    plan = generate_home(0, index, STANDARD)
    grid = [(128, 8), (128, 32), (256, 8), (256, 32)] if quick else \
        [(128, 16), (128, 64), (256, 16), (256, 64), (512, 16), (512, 32)]
    variants = [{"name": f"w{w}_s{s}", "resolution": w, "settings": settings_mod.select(plan, s)} for w, s in grid]
    secs = _variants(index, camera, grid[0][0], variants, tmp / "cost")
    rows = [{"section": "cost", "resolution": f"{w}x{w // 2}", "samples": s,
             "seconds": round(secs[f"w{w}_s{s}"], 3)} for w, s in grid]
    x = np.array([w * (w // 2) * s for w, s in grid], dtype=np.float64)
    y = np.array([secs[f"w{w}_s{s}"] for w, s in grid])
    b, a = np.polyfit(x, y, 1)
    def proj(w, s):
        return float(a + b * w * (w // 2) * s)
    paper = resolve_config("paper")
    per = proj(paper.resolution, paper.samples)
    per128 = proj(paper.resolution, 128)
    return {"rows": rows, "fit_seconds": {"a": round(float(a), 4), "b_per_pixel_sample": float(f"{b:.4g}")},
            "home": plan.id, "camera": plan.cameras[camera].id,
            "paper_projection": {
                "resolution": [paper.resolution, paper.resolution // 2], "samples": paper.samples,
                "core_seconds_per_panorama": round(per, 1),
                "core_hours_for_16000_panoramas": round(per * THESIS_PANORAMAS / 3600, 0),
                "days_on_1000_cores": round(per * THESIS_PANORAMAS / 1000 / 86400, 2),
                "at_128_samples_core_hours": round(per128 * THESIS_PANORAMAS / 3600, 0),
                "note": "one CPU thread per panorama, this machine's cores; linear in pixels x samples"}}


def _effects(tmp: Path, quick: bool, samples: int) -> dict:
    width = 64 if quick else 128
    high = 128 if quick else 256
    out_rows, detail = [], {}
    for label, glossy in (("plain", False), ("glossy_glazed", True)):
        index, camera = _find_home(glossy)
        plan = generate_home(0, index, STANDARD)
        leg = {e["id"]: e for e in legend(plan)}
        sel_hi = settings_mod.select(plan, high)
        sel_hi["cycles"].update(use_denoising=False, use_adaptive_sampling=False, sample_clamp_indirect=0.0)
        ref = settings_mod.reference(high)
        off = sel_hi["effects_off"] + sel_hi["approximations"]
        variants = [{"name": "ref", "settings": ref}, {"name": "ref_seed2", "settings": ref, "seed": 12345}]
        for e in off:  # the reference with only this effect turned off
            variants.append({"name": f"off_{e}", "settings": settings_mod.without_effect(ref, e, sel_hi)})
        sel = settings_mod.select(plan, samples)
        # effects this home needs, which a plain home would drop: what dropping them would cost
        kept_on = [e for e in ("glossy", "reflective_caustics") if e not in sel["effects_off"]]
        dropped = {"cycles": {"glossy_bounces": 0, "caustics_reflective": False}}
        for e in kept_on:
            variants.append({"name": f"off_{e}", "settings": settings_mod.without_effect(ref, e, dropped)})
        variants.append({"name": "selected", "settings": sel})
        for e in off + ["denoising_off"]:
            variants.append({"name": f"selected_with_{e}", "settings": settings_mod.with_effect(sel, e)})
        for e in kept_on:
            variants.append({"name": f"selected_without_{e}", "settings": settings_mod.without_effect(sel, e, dropped)})
        secs = _variants(index, camera, width, variants, tmp / f"effects_{label}", threads=2)
        d = tmp / f"effects_{label}"
        noise = _errors(d, "ref_seed2", "ref", leg)
        for e in off:
            err = _errors(d, f"off_{e}", "ref", leg)
            on = _errors(d, f"selected_with_{e}", "ref", leg)
            kind = "effect_off" if e in sel_hi["effects_off"] else "approximation"
            out_rows.append({"section": kind, "home": label, "effect": e, **err,
                             "dataset_spp_with_effect_image": on["image_rel_mae"],
                             "dataset_spp_with_effect_face": on["face_ambient_rel_err"],
                             "noise_floor_image": noise["image_rel_mae"],
                             "noise_floor_face": noise["face_ambient_rel_err"],
                             "seconds_saved": round(secs[f"selected_with_{e}"] - secs["selected"], 3),
                             "seconds_selected": round(secs["selected"], 3)})
        for e in kept_on:
            out_rows.append({"section": "effect_kept_on", "home": label, "effect": e,
                             **_errors(d, f"off_{e}", "ref", leg),
                             "noise_floor_image": noise["image_rel_mae"],
                             "noise_floor_face": noise["face_ambient_rel_err"],
                             "seconds_saved": round(secs["selected"] - secs[f"selected_without_{e}"], 3),
                             "seconds_selected": round(secs["selected"], 3)})
        tot = _errors(d, "selected", "ref", leg)
        nodn = _errors(d, "selected_with_denoising_off", "ref", leg)
        out_rows.append({"section": "selected_vs_reference", "home": label, "effect": f"all, {samples} spp", **tot,
                         "noise_floor_image": noise["image_rel_mae"], "noise_floor_face": noise["face_ambient_rel_err"],
                         "seconds_selected": round(secs["selected"], 3),
                         "reference_seconds": round(secs["ref"], 3)})
        out_rows.append({"section": "selected_vs_reference", "home": label, "effect": "same, not denoised", **nodn,
                         "seconds_denoising_costs": round(secs["selected"] - secs["selected_with_denoising_off"], 3)})
        detail[label] = {"home": plan.id, "camera": plan.cameras[camera].id, "effects_off": sel_hi["effects_off"],
                         "approximations": sel_hi["approximations"],
                         "reference_samples": high, "resolution": [width, width // 2]}
    return {"rows": out_rows, "homes": detail}


def _glossy_filter(tmp: Path, quick: bool, samples: int) -> dict:
    """The evidence for blur_glossy 0: panoramas on glossy floors of several glossy homes, the
    dataset's settings with and without Cycles' glossy filter, against a reference."""
    width, high = (64, 128) if quick else (128, 256)
    n_homes, rows, seen = (1 if quick else 2), [], 0
    for i in range(200):
        plan = generate_home(0, i, STANDARD)
        cams = [k for k, c in enumerate(plan.cameras) if plan.materials[f"{c.space}/floor"].kind == "glossy"][:2]
        if not cams:
            continue
        leg = {e["id"]: e for e in legend(plan)}
        sel = settings_mod.select(plan, samples)
        filt = {**sel, "cycles": {**sel["cycles"], "blur_glossy": 1.0}}
        for k in cams:
            d = tmp / f"glossy_filter_{i}_{k}"
            secs = _variants(i, k, width, [{"name": "ref", "settings": settings_mod.reference(high)},
                                           {"name": "unfiltered", "settings": sel},
                                           {"name": "filtered", "settings": filt}], d, threads=2)
            a, b = _errors(d, "unfiltered", "ref", leg), _errors(d, "filtered", "ref", leg)
            rows.append({"section": "glossy_filter", "home": plan.id, "camera": plan.cameras[k].id,
                         "unfiltered_face": a["face_ambient_rel_err"], "filtered_face": b["face_ambient_rel_err"],
                         "unfiltered_image": a["image_rel_mae"], "filtered_image": b["image_rel_mae"],
                         "seconds_saved": round(secs["unfiltered"] - secs["filtered"], 3)})
        seen += 1
        if seen >= n_homes:
            break
    mean = {k: round(float(np.mean([r[k] for r in rows if r[k] is not None])), 5)
            for k in ("unfiltered_face", "filtered_face", "unfiltered_image", "filtered_image")}
    return {"rows": rows, "mean": mean, "panoramas": len(rows), "samples": samples, "reference_samples": high}


def label_values_of(d: Path, name: str, faces, lights, min_pixels: int = 20) -> dict:
    """render_job.label_values of a bench variant's files d/<name>.exr and d/<name>.faces.exr."""
    from .render_job import label_values
    rgb = hdrio.read_rgb(d / f"{name}.exr")
    m = np.rint(hdrio.read_channel(d / f"{name}.{FACES_EXR}", FACES_CHANNEL)).astype(np.int32)
    return label_values(rgb, m, faces, lights, min_pixels)


def fixed_preset(plan, samples: int) -> dict:
    """The settings every panorama of a home got before the selection was per panorama (issue
    16): the home's selection with 8 diffuse bounces and the light tree on."""
    return settings_mod.with_cycles(settings_mod.select(plan, samples), diffuse_bounces=settings_mod.DIFFUSE_BASE,
                                    use_light_tree=True)


#: Renders a side (the fixed preset and the selection) with independent seeds, the j-th seed
#: the panorama's + j x SEED_STEP: each side's error is the RMS over them. One render's error
#: over six faces scatters by about a third from seed to seed, and a 63-pixel face by +-11..18 %
#: per render; with two a side the error ratio itself scattered by a fifth, and with six the
#: same selection's section moved by 0.03 in time fraction between two runs (CPU timing and the
#: small faces' heavy tails). They are cheap beside the 256-spp references (about 1 CPU-s
#: against 10 each at 128 x 64): twelve add about 25 s to the bench.
RENDERS_PER_SIDE = 12
QUICK_RENDERS_PER_SIDE = 2
SEED_STEP = 7919
#: The seeds of the full-effects references (and of the high-sample renders paired with them).
REFERENCE_SEEDS = (12345, 54321)


def side_seeds(index: int, camera: int, n: int) -> list[int]:
    """The n seeds a side renders panorama `camera` of demo home `index` with: the panorama's
    own seed, then + j x SEED_STEP."""
    return [(panorama_seed(0, index, camera) + j * SEED_STEP) & 0x7FFFFFFF for j in range(n)]


def rms(values) -> float:
    """Root mean square of `values` (the RMS of per-render errors a side reports)."""
    return float(np.sqrt(np.mean(np.square(values))))


def _selected(tmp: Path, quick: bool, samples: int, first_home: int = 0) -> dict:
    """The scene-selected settings against the fixed preset, per panorama of the demo homes.

    Per panorama (first SELECTED_CAMERAS cameras of SELECTED_HOMES demo homes from `first_home`,
    seed 0; other homes than the default 0.. give a held-out check of what was calibrated on
    these): a full-effects reference (settings.reference at `high` spp, its own seed); the fixed preset
    (`fixed_preset` at the preset's `samples`) rendered with RENDERS_PER_SIDE seeds, its error
    against the reference (settings.label_error, RMS over them); then the selection with that
    error as its noise target, as many times (the same panorama seeds; its pilots take seed + 1
    and + 2):
    its pilots choose the samples (pixel-wise estimate, render_job.pilot_noise), capped at 2 x
    the preset's. Time fraction = the selection's CPU seconds (the Blender child's, every
    thread, pilots included; mean over its renders) over the fixed render's (the same); wall
    seconds beside them. The selection's bias against the reference: the selection's settings
    at `high` spp, undenoised, rendered with each of the two references' seeds, and
    settings.paired_bias of the two (selection, reference) pairs (raw: the first pair's error;
    the reference against itself with another seed beside it). The selection's measured noise,
    to set beside the pilots' prediction: sqrt(error^2 - raw^2), floored at 0 (raw holds the bias and the
    reference's noise that the error against the reference also holds)."""
    from .render_job import label_items
    width, high = (64, 128) if quick else (128, 256)
    homes = 1 if quick else SELECTED_HOMES
    demo = resolve_config("demo")
    rows = []
    for index in range(first_home, first_home + homes):
        plan = generate_home(demo.seed, index, demo.plan)
        for cam in range(min(SELECTED_CAMERAS, len(plan.cameras))):
            d = tmp / f"selected_{index}_{cam}"
            seeds = side_seeds(index, cam, QUICK_RENDERS_PER_SIDE if quick else RENDERS_PER_SIDE)
            # the settings a noise target selects (the target's value does not change them)
            sel_hi = settings_mod.select(plan, high, camera=cam, resolution=width,
                                         noise_target=settings_mod.NOISE_TARGET)
            sel_hi["cycles"].update(use_denoising=False, use_adaptive_sampling=False)
            fixed = fixed_preset(plan, samples)
            seed1, seed2 = REFERENCE_SEEDS
            v1 = [{"name": "ref", "settings": settings_mod.reference(high), "seed": seed1},
                  {"name": "ref_seed2", "settings": settings_mod.reference(high), "seed": seed2},
                  {"name": "selected_hi", "settings": sel_hi, "seed": seed1},
                  {"name": "selected_hi_seed2", "settings": sel_hi, "seed": seed2}]
            v1 += [{"name": f"fixed{j}", "settings": fixed, "seed": sd} for j, sd in enumerate(seeds)]
            job = {"index": index, "seed": 0, "plan_config": demo.plan.to_json(), "camera": cam, "resolution": width,
                   "out_dir": str(d)}
            r1 = blender.run_job(JOB, {**job, "variants": v1}, threads=2)
            faces, lights = label_items(plan, cam)
            ref = label_values_of(d, "ref", faces, lights)
            fixed_errs = [settings_mod.label_error(label_values_of(d, f"fixed{j}", faces, lights), ref)
                          for j in range(len(seeds))]
            fixed_err = rms(fixed_errs)
            hi1 = label_values_of(d, "selected_hi", faces, lights)
            ref2 = label_values_of(d, "ref_seed2", faces, lights)
            raw_bias = settings_mod.label_error(hi1, ref)
            floor = settings_mod.label_error(ref2, ref)
            # two (selection, reference) pairs, each sharing a seed: E[d1 d2] = bias^2. Where the
            # selection samples like the reference (the light tree on), a pair's common random
            # numbers cancel in d, and subtracting an independent noise floor from raw_bias (the
            # earlier estimate) over-corrected it to 0 (home0002 r0: 0.0 % against 1.2..2.4 %
            # measured with 6 seeds a side)
            bias = settings_mod.paired_bias(hi1, ref, label_values_of(d, "selected_hi_seed2", faces, lights), ref2)
            cap = settings_mod.select(plan, 2 * samples, camera=cam, resolution=width, noise_target=fixed_err)
            r = blender.run_job(JOB, {**job, "variants": [
                {"name": f"selected{j}", "settings": cap, "noise_target": fixed_err, "seed": sd}
                for j, sd in enumerate(seeds)]}, threads=2)
            sel_errs = [settings_mod.label_error(label_values_of(d, f"selected{j}", faces, lights), ref)
                        for j in range(len(seeds))]
            sel_err = rms(sel_errs)
            noise = [r["noise"][f"selected{j}"] for j in range(len(seeds))]
            mean = lambda res, pre: float(np.mean([res[f"{pre}{j}"] for j in range(len(seeds))]))  # noqa: E731
            fixed_cpu, sel_cpu = mean(r1["cpu_seconds"], "fixed"), mean(r["cpu_seconds"], "selected")
            fixed_wall, sel_wall = mean(r1["seconds"], "fixed"), mean(r["seconds"], "selected")
            predicted = [x["predicted_error"] for x in noise if x["predicted_error"] is not None]
            rows.append({"section": "selected", "home": plan.id, "camera": plan.cameras[cam].id,
                         "fixed_error": round(fixed_err, 5), "selected_error": round(sel_err, 5),
                         "fixed_errors": [round(x, 5) for x in fixed_errs],
                         "selected_errors": [round(x, 5) for x in sel_errs],
                         "selected_samples": [x["samples"] for x in noise],
                         "pilot_error": [x["pilot_error"] for x in noise],
                         "predicted_noise": round(rms(predicted), 5) if predicted else None,
                         "measured_noise": round(float(np.sqrt(max(sel_err ** 2 - raw_bias ** 2, 0.0))), 5),
                         "light_tree": bool(cap["cycles"]["use_light_tree"]),
                         "diffuse_bounces": cap["cycles"]["diffuse_bounces"],
                         "fixed_cpu_s": round(fixed_cpu, 3), "selected_cpu_s": round(sel_cpu, 3),
                         "fixed_seconds": round(fixed_wall, 3), "selected_seconds": round(sel_wall, 3),
                         "pilot_seconds": [x["pilot_seconds"] for x in noise],
                         "time_fraction": round(sel_cpu / fixed_cpu, 4),
                         "wall_time_fraction": round(sel_wall / fixed_wall, 4),
                         "error_ratio": round(sel_err / fixed_err, 4),
                         "selected_bias": None if bias is None else round(bias, 5), "selected_vs_reference_raw": round(raw_bias, 5),
                         "reference_noise": round(floor, 5), "reference_seconds": round(r1["seconds"]["ref"], 3)})
    med = lambda k: round(float(np.median([x[k] for x in rows])), 4)  # noqa: E731
    return {"rows": rows, "selected_time_fraction": med("time_fraction"), "time_fraction_target": 0.6,
            "selected_error_rel": med("selected_bias"), "error_rel_target": 0.01,
            "wall_time_fraction": med("wall_time_fraction"), "selected_vs_reference_raw": med("selected_vs_reference_raw"),
            "reference_noise": med("reference_noise"), "median_error_ratio": med("error_ratio"),
            "median_fixed_error": med("fixed_error"), "median_selected_error": med("selected_error"),
            "panoramas": len(rows), "resolution": [width, width // 2], "reference_samples": high,
            "fixed_samples": samples, "renders_per_side": len(seeds)}


def _tree_hash(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted((root / schema.HOMES_DIR).rglob("*")) if p.is_file()}


def _scaling(tmp: Path, quick: bool) -> dict:
    n = 3 if quick else 4
    cfg = resolve_config("tiny", homes=n, resolution=128, samples=8)
    done_at = []
    t0 = time.perf_counter()
    out_serial = tmp / "serial"
    s = generate(out_serial, cfg, executor="serial", workers=2, progress=False,
                 on_result=lambda r: done_at.append((time.perf_counter() - t0, r.result["panoramas"])))
    t = np.array([a for a, _ in done_at])
    homes = np.arange(1, len(t) + 1)
    panos = np.cumsum([p for _, p in done_at])
    slope, icpt = np.polyfit(homes, t, 1)
    r2 = float(np.corrcoef(homes, t)[0, 1] ** 2) if len(t) > 2 else 1.0
    slope_p, icpt_p = np.polyfit(panos, t, 1)
    r2_p = float(np.corrcoef(panos, t)[0, 1] ** 2) if len(t) > 2 else 1.0
    rows = [{"section": "homes", "homes": int(h), "panoramas": int(p), "seconds": round(float(x), 2)}
            for h, p, x in zip(homes, panos, t)]
    t1 = time.perf_counter()
    r = generate(tmp / "ray", cfg, executor="ray", workers=2, progress=False)
    ray_wall = time.perf_counter() - t1
    ident = _tree_hash(out_serial) == _tree_hash(tmp / "ray")
    rows.append({"section": "executors", "executor": "serial (2 threads)", "homes": n, "seconds": s["seconds"]})
    rows.append({"section": "executors", "executor": "ray (2 workers x 1 thread)", "homes": n,
                 "seconds": round(ray_wall, 2)})
    res = {"rows": rows,
           "seconds_per_home": round(float(slope), 3), "intercept_seconds": round(float(icpt), 3), "r2_homes": round(r2, 4),
           "seconds_per_panorama": round(float(slope_p), 3), "r2_panoramas": round(r2_p, 4),
           "serial_seconds": s["seconds"], "ray_seconds_including_init": round(ray_wall, 2),
           "ray_seconds_in_jobs": r["seconds"], "ray_speedup_vs_serial": round(s["seconds"] / ray_wall, 3),
           "ray_identical_to_serial": ident}
    if not quick:
        t2 = time.perf_counter()
        generate(tmp / "local", cfg, executor="local", workers=2, progress=False)
        local_wall = time.perf_counter() - t2
        rows.append({"section": "executors", "executor": "local (2 workers x 1 thread)", "homes": n,
                     "seconds": round(local_wall, 2)})
        res["local_seconds"] = round(local_wall, 2)
        res["local_identical_to_serial"] = _tree_hash(out_serial) == _tree_hash(tmp / "local")
    return res


def run(args) -> dict:
    """The bench (see the module docstring); --quick shrinks every grid (a smoke run)."""
    quick = bool(getattr(args, "quick", False))
    demo = resolve_config("demo")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="cuboidmaps-bench-synth-") as tmp:
        tmp = Path(tmp)
        cost = _cost(tmp, quick)
        effects = _effects(tmp, quick, demo.samples)
        glossy_filter = _glossy_filter(tmp, quick, demo.samples)
        selected = _selected(tmp, quick, demo.samples)
        scaling = _scaling(tmp, quick)
    table = (cost.pop("rows") + effects.pop("rows") + glossy_filter.pop("rows") + selected.pop("rows")
             + scaling.pop("rows"))
    return {"quick": quick, "selected_time_fraction": selected["selected_time_fraction"],
            "selected_error_rel": selected["selected_error_rel"], "cost": cost, "effects": effects,
            "glossy_filter": glossy_filter, "selected": selected, "scaling": scaling,
            "bench_seconds": round(time.perf_counter() - t0, 1), "table": table}
