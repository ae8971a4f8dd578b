"""`cuboidmaps bench accuracy-time [--json] [--quick] [--out DIR]`: what accuracy costs in time,
knob by knob, for every stage that has one.

Renders (Blender children; the bench process never imports bpy):
- dataset renders (`synth`): one panorama of a glossy, glazed standard home (a room with its
  own light) and one of a space lit only through a passageway, at DATASET_WIDTH; per knob
  (samples, adaptive threshold, denoiser, diffuse / glossy / transparent bounces, light tree,
  path guiding, resolution) the scene's selection with that knob changed, everything else as
  selected. Error: the labels' error (`settings.label_error`: relative RMS over the faces'
  ambient of the camera's space and over the fixtures' strengths, the larger) against a
  full-effects reference (`settings.reference`, REFERENCE_SAMPLES, same seed), and the image's
  relative mean absolute error where the sizes match. Path guiding is also rendered twice with
  one seed: `guiding_deterministic` says whether the bytes match.
- object renders (`harness`, `metrics.render`): the diffuse and the glossy sphere of
  `bench render`'s scene at OBJECT_SIZE, per knob (samples, adaptive threshold, denoiser,
  diffuse / glossy bounces, light tree, path guiding, resolution) against the object at
  REFERENCE_OBJECT_SAMPLES; error: the relative RMSE over the object's pixels (resolution: the
  relative error of the object's mean). Environment-map resolution: the map downsampled
  (area average) to ENVMAP_WIDTHS and rendered at the same seed against the full-width map:
  the composite's relative MSE.
Other stages (no Blender):
- labelling resolution: light detection (`labeling.lights.detect_emitters`) on `bench label`'s
  synthetic panorama box-filtered to LABEL_WIDTHS against the largest: emitters found,
  direction and energy-share differences, CPU seconds;
- the cuboid model's input size and epochs: `cuboidmaps bench train-sweep`'s code
  (`baselines.cuboid.bench.run_sweep`) on --dataset or a generated analytic dataset, in its
  quick shape (input 64, 1 and 2 epochs) unless --train-budget S is given (then its full grid,
  new milestones stopped after S seconds);
- the NI++ mesh resolution: `cuboidmaps bench warp`'s code (`baselines.ni.bench.run`) on the
  same dataset (every sixth query).
Writes under --out (default <tmp>/cuboidmaps-accuracy-time): one Pareto plot per knob (<knob>.png: error
against seconds, dataset renders and object renders side by side, the front drawn),
summary.md (the tables) and accuracy_time.json. Seconds: for the dataset renders the Blender
child's CPU seconds of the render (every thread; another process's load does not inflate it),
wall beside it; for the object renders wall seconds of the render alone (2 threads); the
1-minute load average is recorded beside them.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from cuboidmaps import blender, durable, hdrio, schema

DATASET_WIDTH = 128
REFERENCE_SAMPLES = 256
OBJECT_SIZE = (80, 60)
REFERENCE_OBJECT_SAMPLES = 512
ENVMAP_WIDTHS = (16, 32, 64, 128)
LABEL_WIDTHS = (512, 1024, 2048, 4096)
JOB = "cuboidmaps.datasets.synthetic.render_job:render_variants"


def pareto_front(points: list[tuple[float, float]]) -> list[bool]:
    """Per (seconds, error) point: True when no other point is at most as slow and at most as
    wrong with one of the two strictly better (lower error is better)."""
    out = []
    for i, (s, e) in enumerate(points):
        dominated = any(s2 <= s and e2 <= e and (s2 < s or e2 < e) for j, (s2, e2) in enumerate(points) if j != i)
        out.append(not dominated)
    return out


# ---------------------------------------------------------------- dataset renders
def _with(sel: dict, **cycles) -> dict:
    s = json.loads(json.dumps(sel))
    s["cycles"].update(cycles)
    c = s["cycles"]
    c["max_bounces"] = c["diffuse_bounces"] + c["glossy_bounces"] + c["transmission_bounces"]
    return s


def dataset_knobs(sel_at, quick: bool) -> list[dict]:
    """Variants {"name", "knob", "value", "settings", "resolution"?} of one panorama's
    selection (`sel_at(samples)` gives it at a sample count): one knob changed at a time."""
    base_spp = 16
    sel = sel_at(base_spp)
    spp = (4, 16, 64) if quick else (4, 8, 16, 32, 64)
    v = [{"knob": "samples", "value": n, "settings": sel_at(n)} for n in spp]
    for t in ((0.1, 0.01) if quick else (0.1, 0.05, 0.02, 0.01)):
        v.append({"knob": "adaptive_threshold", "value": t,
                  "settings": _with(sel_at(64), use_adaptive_sampling=True, adaptive_threshold=t, adaptive_min_samples=8)})
    for n in ((8, 32) if quick else (4, 8, 16, 32)):
        for dn in (False, True):
            v.append({"knob": "denoiser", "value": f"{n} spp {'on' if dn else 'off'}",
                      "settings": _with(sel_at(n), use_denoising=dn)})
    for b in ((2, 8) if quick else (1, 2, 4, 8, 16)):
        v.append({"knob": "diffuse_bounces", "value": b, "settings": _with(sel, diffuse_bounces=b)})
    for b in ((0, 2) if quick else (0, 1, 2, 8)):
        v.append({"knob": "glossy_bounces", "value": b, "settings": _with(sel, glossy_bounces=b)})
    for b in ((0, 4) if quick else (0, 1, 4, 16)):
        v.append({"knob": "transparent_bounces", "value": b, "settings": _with(sel, transparent_max_bounces=b)})
    for n in ((16,) if quick else (16, 64)):
        for on in (False, True):
            v.append({"knob": "light_tree", "value": f"{n} spp {'on' if on else 'off'}",
                      "settings": _with(sel_at(n), use_light_tree=on)})
            v.append({"knob": "path_guiding", "value": f"{n} spp {'on' if on else 'off'}",
                      "settings": _with(sel_at(n), use_guiding=on, use_surface_guiding=True,
                                        use_deterministic_guiding=True, guiding_training_samples=min(n, 16))})
    width = sel["facts"]["resolution"]
    for w in [x for x in ((32, 128) if quick else (32, 64, 256)) if x != width]:
        v.append({"knob": "resolution", "value": w, "settings": sel, "resolution": w})
    v.append({"knob": "resolution", "value": None, "settings": sel, "same_as": "samples", "same_value": base_spp})
    for i, x in enumerate(v):
        x["name"] = f"k{i:02d}_{x['knob']}"
    return v


def _image_rel_mae(d: Path, name: str, ref: str) -> float | None:
    a, r = hdrio.read_rgb(d / f"{name}.exr"), hdrio.read_rgb(d / f"{ref}.exr")
    if a.shape != r.shape:
        return None
    return float(np.abs(a - r).mean() / max(float(r.mean()), 1e-12))


def dataset_section(tmp: Path, quick: bool) -> dict:
    """The dataset renders' knobs on two panoramas (see the module docstring)."""
    from cuboidmaps.datasets.synthetic import settings as ST
    from cuboidmaps.datasets.synthetic.bench import _find_home, label_values_of
    from cuboidmaps.datasets.synthetic.plan import STANDARD, generate_home
    from cuboidmaps.datasets.synthetic.render_job import label_items

    width = 64 if quick else DATASET_WIDTH
    high = 128 if quick else REFERENCE_SAMPLES
    scenes = [("lit_room", *_find_home(True))]
    lit = None
    for i in range(60):  # a panorama in a space lit only through a passageway
        p = generate_home(0, i, STANDARD)
        k = next((k for k in range(len(p.cameras)) if ST.scene_facts(p, k)["lit_only_indirectly"]), None)
        if k is not None:
            lit = (i, k)
            break
    if lit is not None and not quick:
        scenes.append(("lit_through_passageway", *lit))
    rows, guiding_det, info = [], {}, {}
    for label, index, cam in scenes:
        plan = generate_home(0, index, STANDARD)
        sel_at = lambda n, plan=plan, cam=cam: ST.select(plan, n, camera=cam, resolution=width)  # noqa: E731
        knobs = dataset_knobs(sel_at, quick)
        if label != "lit_room":  # the passageway-lit space: the knobs about light transport only
            knobs = [x for x in knobs if x["knob"] in ("samples", "diffuse_bounces", "path_guiding")]
        variants = [{"name": "ref", "settings": ST.reference(high)}]
        variants += [{"name": x["name"], "settings": x["settings"], **({"resolution": x["resolution"]}
                                                                       if "resolution" in x else {})}
                     for x in knobs if "same_as" not in x]
        g = next(x for x in knobs if x["knob"] == "path_guiding" and str(x["value"]).endswith("on"))
        variants.append({"name": "guiding_again", "settings": g["settings"]})
        d = tmp / f"dataset_{label}"
        res = blender.run_job(JOB, {"index": index, "seed": 0, "plan_config": STANDARD.to_json(), "camera": cam,
                                    "resolution": width, "variants": variants, "out_dir": str(d)}, threads=2)
        secs, cpu = res["seconds"], res["cpu_seconds"]
        faces, lights = label_items(plan, cam)
        ref = label_values_of(d, "ref", faces, lights)
        same = {}
        for x in knobs:
            name = x["name"]
            if "same_as" in x:  # the base resolution is the samples knob's base render
                name = next(y["name"] for y in knobs if y["knob"] == x["same_as"] and y["value"] == x["same_value"])
                x = {**x, "value": width}
            same[x["name"]] = name
            rows.append({"stage": "synth", "scene": label, "knob": x["knob"], "value": x["value"],
                         "seconds": round(cpu[name], 3), "wall_seconds": round(secs[name], 3),
                         "label_rel_err": None if (e := ST.label_error(label_values_of(d, name, faces, lights), ref))
                         is None else round(e, 5),
                         "image_rel_mae": None if (m := _image_rel_mae(d, name, "ref")) is None else round(m, 5)})
        guiding_det[label] = _bytes(d / f"{g['name']}.exr") == _bytes(d / "guiding_again.exr")
        info[label] = {"home": plan.id, "camera": plan.cameras[cam].id, "facts": ST.scene_facts(plan, cam),
                       "reference_cpu_seconds": round(cpu["ref"], 2)}
    return {"rows": rows, "guiding_deterministic": guiding_det, "scenes": info, "width": width,
            "reference_samples": high}


def _bytes(p: Path) -> str:
    """Digest of an EXR's pixels (the file's header holds no date, but compare pixels anyway)."""
    return hashlib.sha256(hdrio.read_rgb(p).tobytes()).hexdigest()


# ---------------------------------------------------------------- object renders
def object_section(tmp: Path, quick: bool) -> dict:
    """The insertion harness's knobs and the environment map's resolution (module docstring)."""
    from cuboidmaps.metrics.render.bench import _scene
    from cuboidmaps.metrics.render.harness import render_insertions

    env, bg, cam, point = _scene(tmp)
    w, h = (40, 30) if quick else OBJECT_SIZE
    bg_small = hdrio.write_rgb(tmp / "bg_small.exr", cv2.resize(hdrio.read_rgb(bg), (w, h), interpolation=cv2.INTER_AREA))
    base = {"envmap": env, "point": point, "radius": 0.15, "floor_z": 0.0, "camera": cam, "background": str(bg_small),
            "width": w, "height": h, "hdr_scale": 1000.0, "white": 2000.0}
    high = 128 if quick else REFERENCE_OBJECT_SAMPLES
    objects = ["diffuse-sphere"] if quick else ["diffuse-sphere", "glossy-sphere"]
    jobs, meta = [], []

    def add(obj, knob, value, **kw):
        jid = f"{obj}-{knob}-{len(jobs)}"
        jobs.append({**base, "id": jid, "object": obj, "samples": 32, "denoise": False, **kw})
        meta.append((jid, obj, knob, value))

    full = hdrio.read_rgb(env)
    maps = {}
    for mw in ENVMAP_WIDTHS:
        if mw < full.shape[1]:
            maps[mw] = str(hdrio.write_rgb(tmp / f"map{mw}.exr", cv2.resize(full, (mw, mw // 2),
                                                                           interpolation=cv2.INTER_AREA)))
    for obj in objects:
        add(obj, "reference", high, samples=high)
        for n in ((8, 32) if quick else (8, 16, 32, 64)):
            add(obj, "samples", n, samples=n)
            add(obj, "denoiser", f"{n} spp on", samples=n, denoise=True)
        for t in ((0.05,) if quick else (0.1, 0.05, 0.02)):
            add(obj, "adaptive_threshold", t, samples=64, cycles_overrides={
                "use_adaptive_sampling": True, "adaptive_threshold": t, "adaptive_min_samples": 8})
        for b in ((0, 2) if quick else (0, 1, 2, 4)):
            add(obj, "diffuse_bounces", b, cycles_overrides={"diffuse_bounces": b, "max_bounces": 16})
            add(obj, "glossy_bounces", b, cycles_overrides={"glossy_bounces": b, "max_bounces": 16})
        add(obj, "light_tree", "off", cycles_overrides={"use_light_tree": False})
        add(obj, "path_guiding", "on", cycles_overrides={"use_guiding": True, "use_surface_guiding": True,
                                                          "use_deterministic_guiding": True,
                                                          "guiding_training_samples": 16})
        for sw, sh in (((20, 15),) if quick else ((40, 30), (160, 120))):
            add(obj, "resolution", f"{sw}x{sh}", width=sw, height=sh,
                background=str(hdrio.write_rgb(tmp / f"bg_{sw}.exr", cv2.resize(hdrio.read_rgb(bg), (sw, sh),
                                                                                interpolation=cv2.INTER_AREA))))
        for mw, p in maps.items():
            add(obj, "envmap_width", mw, envmap=p, samples=64)
        add(obj, "envmap_width", full.shape[1], samples=64)
    res = {r["id"]: r for r in render_insertions(jobs, tmp / "objects", executor="serial", workers=2, progress=False)}
    rows = []
    for obj in objects:
        ref_id = next(j for j, o, k, _ in meta if o == obj and k == "reference")
        ref = hdrio.read_rgb(res[ref_id]["composite"])
        mask = cv2.imread(res[ref_id]["mask"], cv2.IMREAD_UNCHANGED) > 127
        ref_mean = float(ref[mask].mean())
        env_full = next(j for j, o, k, v in meta if o == obj and k == "envmap_width" and v == full.shape[1])
        env_ref = hdrio.read_rgb(res[env_full]["composite"])
        base_id = next(j for j, o, k, v in meta if o == obj and k == "samples" and v == 32)
        defaults = [(base_id, obj, k, "default (32 spp)") for k in ("denoiser", "adaptive_threshold", "light_tree",
                                                                     "path_guiding", "resolution")]
        for jid, o, knob, value in meta + defaults:
            if o != obj or knob == "reference":
                continue
            r = res[jid]
            c = hdrio.read_rgb(r["composite"])
            row = {"stage": "harness", "scene": obj, "knob": knob, "value": value, "seconds": round(r["seconds"], 3)}
            if knob == "envmap_width":
                row["render_rel_mse"] = round(float(np.mean((c - env_ref) ** 2) / np.mean(env_ref ** 2)), 6)
            elif c.shape != ref.shape:
                m = cv2.imread(r["mask"], cv2.IMREAD_UNCHANGED) > 127
                row["object_mean_rel_err"] = round(abs(float(c[m].mean()) - ref_mean) / ref_mean, 5)
            else:
                d = (c - ref)[mask]
                row["object_rel_rmse"] = round(float(np.sqrt(np.mean(d ** 2)) / np.sqrt(np.mean(ref[mask] ** 2))), 5)
                row["object_mean_rel_err"] = round(abs(float(c[mask].mean()) - ref_mean) / ref_mean, 5)
            rows.append(row)
    return {"rows": rows, "size": [w, h], "reference_samples": high, "objects": objects}


# ---------------------------------------------------------------- other stages
def label_section(quick: bool) -> dict:
    """Light detection against the panorama's width (module docstring): `bench label`'s
    panorama drawn at the largest width and box-filtered to the others (the same scene with
    bigger pixels, as `label_bench.emitter_resolution` compares it); CPU seconds of one
    detection (median of 3; every thread of this process)."""
    from cuboidmaps.labeling import label_bench as LB
    from cuboidmaps.labeling import lights as L

    widths = LABEL_WIDTHS[:3] if quick else LABEL_WIDTHS
    full_w = widths[-1]
    rgb = LB.synthetic_panorama(full_w // 2, full_w, seed=0)
    full = L.detect_emitters(rgb)
    rows = []
    for w in widths:
        img = rgb if w == full_w else cv2.resize(rgb, (w, w // 2), interpolation=cv2.INTER_AREA)
        cpu = []
        for _ in range(3):
            t = time.process_time()
            L.detect_emitters(img)
            cpu.append(time.process_time() - t)
        agree = LB.emitter_resolution(full, rgb, [w])[0]
        rows.append({"stage": "label", "scene": "bench label panorama", "knob": "label_width", "value": w,
                     "seconds": round(float(np.median(cpu)), 4), "emitters": agree["emitters"],
                     "same_count": agree["same_count"],
                     "max_direction_diff_deg": agree["max_direction_diff_deg"] and round(agree["max_direction_diff_deg"], 3),
                     "max_energy_rel_diff": agree["max_energy_rel_diff"] and round(agree["max_energy_rel_diff"], 4)})
    return {"rows": rows, "full_width": full_w, "full_emitters": len(full.emitters)}


def _analytic_dataset(tmp: Path) -> tuple[Path, Path]:
    from cuboidmaps.labeling import label_stage, pair_stage
    from cuboidmaps.testing import make_tiny_dataset

    root = make_tiny_dataset(tmp / "analytic", homes=6, height=64, width=128)
    label_stage.label_dataset(root, progress=False)
    pair_stage.pair_dataset(root, progress=False)
    return root, root / pair_stage.DEFAULT_OUT


def train_section(args, dataset: Path, pairs: Path, work: Path) -> dict:
    """`bench train-sweep`'s code on the dataset: quick shape unless --train-budget."""
    from cuboidmaps.baselines.cuboid import bench as CB

    budget = getattr(args, "train_budget", None)
    old = {k: os.environ.get(k) for k in ("CUBOIDMAPS_SWEEP_BUDGET_S", "CUBOIDMAPS_SWEEP_DIR")}
    os.environ["CUBOIDMAPS_SWEEP_DIR"] = str(work)
    if budget:
        os.environ["CUBOIDMAPS_SWEEP_BUDGET_S"] = str(float(budget))
    try:
        r = CB.run_sweep(argparse.Namespace(dataset=str(dataset), pairs=str(pairs), quick=not budget))
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    rows = [{"stage": "train", "scene": "cuboid model", "knob": "input_size_epochs",
             "value": f"{x['input_size']} px, {x['epochs']} ep", "seconds": x["train_cpu_seconds"],
             "mean_accuracy": x["mean_accuracy"], "pareto": x["pareto"]} for x in r["table"]]
    return {"rows": rows, "majority_mean_accuracy": r["majority_mean_accuracy"], "test_pairs": r["test_pairs"],
            "not_reached_within_budget": r["not_reached_within_budget"], "pareto_png": r["pareto_png"]}


def warp_section(dataset: Path, pairs: Path) -> dict:
    """`bench warp`'s code (every sixth query): fidelity against mesh resolution and ms."""
    from cuboidmaps.baselines.ni import bench as NB

    r = NB.run(argparse.Namespace(dataset=str(dataset), pairs=str(pairs), quick=True))
    rows = [{"stage": "ni_warp", "scene": "pairs", "knob": "mesh", "value": x["warp"],
             "seconds": round((x["build_cpu_ms"] or 0) / 1000 + (x["warp_cpu_ms"] or 0) / 1000, 5),
             "median_rel_error": x["median_rel_error"], "coverage": x["coverage"]} for x in r["table"]]
    return {"rows": rows, "queries": r["queries"]}


# ---------------------------------------------------------------- plots and the summary
#: Which column is a row's error (lower is better) per stage / knob.
def _error(row: dict) -> float | None:
    for k in ("label_rel_err", "object_rel_rmse", "render_rel_mse", "object_mean_rel_err", "max_energy_rel_diff",
              "median_rel_error"):
        if row.get(k) is not None:
            return float(row[k])
    if row.get("mean_accuracy") is not None:
        return 1.0 - float(row["mean_accuracy"])
    return None


def _plot(knob: str, rows: list[dict], out: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    order = ("synth", "harness", "label", "train", "ni_warp")
    stages = sorted({r["stage"] for r in rows}, key=lambda st: order.index(st) if st in order else len(order))
    fig, axes = plt.subplots(1, len(stages), figsize=(5 * len(stages), 3.8), squeeze=False)
    for ax, st in zip(axes[0], stages):
        for scene, marker in zip(sorted({r["scene"] for r in rows if r["stage"] == st}), "os^dv"):
            pts = [r for r in rows if r["stage"] == st and r["scene"] == scene and _error(r) is not None]
            if not pts:
                continue
            xs, ys = [r["seconds"] for r in pts], [max(_error(r), 1e-6) for r in pts]
            ax.scatter(xs, ys, marker=marker, label=scene)
            for r, x, y in zip(pts, xs, ys):
                ax.annotate(str(r["value"]), (x, y), fontsize=7, textcoords="offset points", xytext=(3, 3))
            front = sorted(p for p, f in zip(zip(xs, ys), pareto_front(list(zip(xs, ys)))) if f)
            ax.step([p[0] for p in front], [p[1] for p in front], where="post", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("seconds")
        ax.set_ylabel(_ylabel(st))
        ax.set_title(f"{knob}: {st}", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    png = out / f"{knob}.png"
    with durable.atomic_path(png, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return png


def _ylabel(stage: str) -> str:
    return {"synth": "labels' rel. error vs full-effects ref.", "harness": "object rel. RMSE / render rel. MSE",
            "label": "max energy-share rel. diff", "train": "1 - test mean accuracy",
            "ni_warp": "median rel. error"}.get(stage, "error")


def _markdown(rows: list[dict], head: str) -> str:
    lines = [head, ""]
    for knob in dict.fromkeys(r["knob"] for r in rows):
        kr = [r for r in rows if r["knob"] == knob]
        cols = list(dict.fromkeys(c for r in kr for c in r if c != "knob"))
        lines += [f"### {knob}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        lines += ["| " + " | ".join("" if r.get(c) is None else str(r.get(c)) for c in cols) + " |" for r in kr]
        lines.append("")
    return "\n".join(lines)


def run(args) -> dict:
    """The bench (module docstring). --quick: smaller grids and sizes (a smoke run)."""
    quick = bool(getattr(args, "quick", False))
    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    out_arg = getattr(args, "out", None)
    with tempfile.TemporaryDirectory(prefix="cuboidmaps-bench-accuracy-time-") as tmp:
        tmp = Path(tmp)
        out = Path(out_arg) if out_arg else Path(tempfile.gettempdir()) / "cuboidmaps-accuracy-time"
        out.mkdir(parents=True, exist_ok=True)
        ds = dataset_section(tmp, quick)
        ob = object_section(tmp, quick)
        lb = label_section(quick)
        if getattr(args, "dataset", None):
            root = Path(args.dataset)
            pairs = Path(getattr(args, "pairs", None) or root / "derived" / "pairs")
        else:
            root, pairs = _analytic_dataset(tmp)
        # the sweep's checkpoints stay in the temporary folder (hundreds of MB); its table and plot are kept
        tr = train_section(args, root, pairs, tmp / "train_sweep")
        for name in ("sweep.md", "pareto.png"):
            src = tmp / "train_sweep" / name
            if src.exists():
                shutil.copyfile(src, out / f"train_sweep_{name}")
        tr["pareto_png"] = str(out / "train_sweep_pareto.png")
        wa = warp_section(root, pairs)
        rows = ds["rows"] + ob["rows"] + lb["rows"] + tr["rows"] + wa["rows"]
        plots = {}
        for knob in dict.fromkeys(r["knob"] for r in rows):
            plots[knob] = str(_plot(knob, [r for r in rows if r["knob"] == knob], out))
        load1 = os.getloadavg()[0]
        head = (f"# Accuracy against time (cuboidmaps bench accuracy-time{' --quick' if quick else ''})\n\n"
                f"Load average {load0:.1f} at the start, {load1:.1f} at the end (2 cores). Synth: "
                f"{ds['width']} x {ds['width'] // 2}, reference {ds['reference_samples']} spp; harness: "
                f"{ob['size'][0]} x {ob['size'][1]}, reference {ob['reference_samples']} spp. Seconds: synth, the "
                f"render's CPU seconds (2 threads, wall beside); harness, wall seconds of the render (2 threads); "
                f"train: CPU seconds on one thread; NI++: CPU s per query.")
        md = durable.write_text(out / "summary.md", _markdown(rows, head))
        result = {"quick": quick, "out": str(out), "plots": plots, "summary_md": str(md),
                  "guiding_deterministic": ds["guiding_deterministic"], "synth_scenes": ds["scenes"],
                  "synth_width": ds["width"], "synth_reference_samples": ds["reference_samples"],
                  "harness_size": ob["size"], "harness_reference_samples": ob["reference_samples"],
                  "label_full_width": lb["full_width"], "train_majority_mean_accuracy": tr["majority_mean_accuracy"],
                  "train_not_reached": tr["not_reached_within_budget"], "warp_queries": wa["queries"],
                  "load_average_start": round(load0, 2), "load_average_end": round(load1, 2),
                  "bench_seconds": round(time.perf_counter() - t0, 1), "table": rows}
        schema.write_json(out / "accuracy_time.json", result)
    return result
