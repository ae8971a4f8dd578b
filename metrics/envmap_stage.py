"""`cuboidmaps envmap`: environment maps from a cuboid map, at a point or along a path, and the
demo stage that shows them on the embedded dataset beside the true maps (Cycles) along a path.

    cuboidmaps envmap CUBOID.json --point X Y Z [--width W] [--yaw RAD] --out MAP.exr
    cuboidmaps envmap CUBOID.json --path PATH.json [--width W] [--reference N] --out DIR

PATH.json (docs/cuboidmaps.md):
    {"points": [[x, y, z], ...]                 world metres, >= 2 points
       or "line": {"start": [x, y, z], "end": [x, y, z], "count": N},
     "yaw": 0.0,                                 optional, radians: the maps' centre azimuth
     "width": 256,                               optional (--width wins)
     "truth": ["gt/0000.exr", ...],             optional ground-truth maps, one per point
     "blend": {"panorama": "rgb.exr", "position": [x, y, z], "yaw": 0.0,
               "pose": 4x4 rows,                 optional: the panorama's whole pose (a tilted
                                                 capture); position and yaw only when absent
               "destination": [x, y, z]}}        optional: the thesis's interpolation
Relative paths are relative to PATH.json's folder. DIR receives frame_NNNN.exr (the cuboid map
at each point), blended/frame_NNNN.exr (with "blend"), reference/ (with --reference),
consistency.json and consistency.png.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import hdrio, schema
from cuboidmaps.cuboidmap import DEFAULT_MARGIN_M, FACE_AXES, CuboidMap, Light, render_envmap, render_envmap_reference
from cuboidmaps.envmap import panorama_as_map, thesis_blend
from cuboidmaps.errors import CuboidmapsError, Problem, UsageError
from cuboidmaps.labeling.classes_to_cuboid import THESIS_BINS
from cuboidmaps.metrics import temporal


# ---------------------------------------------------------------- PATH.json
def load_path(path: str | Path) -> dict:
    """Parse PATH.json (module docstring) into {"points": (T, 3) float64, "yaw": float,
    "width": int | None, "truth": [Path] | None, "blend": dict | None}; every problem is
    reported with its field."""
    p = Path(path)
    v, probs = schema.read_json(p)
    if probs:
        raise CuboidmapsError.from_problems(probs)
    bad: list[Problem] = []

    def err(fld, msg):
        bad.append(Problem(str(p), fld, msg))

    def vec3(x, fld):
        try:
            a = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            err(fld, f"expected [x, y, z] metres, got {x!r}"[:120])
            return None
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            err(fld, f"expected 3 finite numbers (metres), got {x!r}"[:120])
            return None
        return a

    if not isinstance(v, dict):
        raise CuboidmapsError(p, "", f"expected an object, got {type(v).__name__}")
    pts, n_points = None, None
    if "points" in v:
        raw = v["points"]
        n_points = len(raw) if isinstance(raw, list) else None
        if not isinstance(raw, list) or len(raw) < 2:
            err("points", "expected a list of at least 2 points [x, y, z]")
        else:
            got = [vec3(x, f"points[{i}]") for i, x in enumerate(raw)]
            if all(g is not None for g in got):
                pts = np.array(got)
    elif "line" in v and isinstance(v["line"], dict):
        ln = v["line"]
        a, b = vec3(ln.get("start"), "line.start"), vec3(ln.get("end"), "line.end")
        n = ln.get("count")
        if isinstance(n, bool) or not isinstance(n, int) or n < 2:
            err("line.count", f"expected an integer >= 2, got {n!r}")
        else:
            n_points = n
            if a is not None and b is not None:
                pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    else:
        err("points", "expected \"points\": [[x, y, z], ...] or \"line\": {start, end, count}")
    yaw = v.get("yaw", 0.0)
    if isinstance(yaw, bool) or not isinstance(yaw, (int, float)) or not math.isfinite(yaw):
        err("yaw", f"expected a finite number of radians, got {yaw!r}")
    width = v.get("width")
    if width is not None and (isinstance(width, bool) or not isinstance(width, int) or width < 2 or width % 2):
        err("width", f"expected an even integer >= 2, got {width!r}")
    truth = None
    if v.get("truth") is not None:
        t = v["truth"]
        if not isinstance(t, list) or not all(isinstance(x, str) for x in t):
            err("truth", "expected a list of EXR paths, one per point")
        else:
            truth = [(p.parent / x) for x in t]
            if n_points is not None and len(truth) != n_points:
                err("truth", f"{len(truth)} truth maps for {n_points} points")
    blend = None
    if v.get("blend") is not None:
        bl = v["blend"]
        if not isinstance(bl, dict) or not isinstance(bl.get("panorama"), str):
            err("blend", "expected {\"panorama\": EXR, \"position\": [x, y, z], \"yaw\": radians, "
                         "\"destination\": [x, y, z]}")
        else:
            pos = vec3(bl.get("position"), "blend.position")
            dst = vec3(bl["destination"], "blend.destination") if "destination" in bl else None
            byaw = bl.get("yaw", 0.0)
            if isinstance(byaw, bool) or not isinstance(byaw, (int, float)) or not math.isfinite(byaw):
                err("blend.yaw", f"expected a finite number of radians, got {byaw!r}")
            bpose = None
            if bl.get("pose") is not None:
                try:
                    bpose = np.asarray(bl["pose"], dtype=np.float64)
                    why = cv.check_rigid(bpose)
                except (TypeError, ValueError):
                    why = "expected a 4x4 matrix of numbers"
                if why:
                    err("blend.pose", why)
                    bpose = None
            blend = {"panorama": p.parent / bl["panorama"], "position": pos, "yaw": float(byaw)
                     if isinstance(byaw, (int, float)) else 0.0, "pose": bpose, "destination": dst}
    if bad:
        raise CuboidmapsError.from_problems(bad)
    return {"points": pts, "yaw": float(yaw), "width": width, "truth": truth, "blend": blend}


# ---------------------------------------------------------------- the command
def register(sub) -> None:
    p = sub.add_parser("envmap", help="environment maps from a cuboid map, at a point or along a path",
                       description="Render a cuboid map (docs/cuboidmaps.md) to an equirect HDR "
                                   "environment map at a point, or to a sequence along a path with "
                                   "its temporal-consistency metric and plot.")
    p.add_argument("cuboid", help="CUBOID.json (the cuboid-map JSON form)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--point", nargs=3, type=float, metavar=("X", "Y", "Z"), help="world point, metres")
    g.add_argument("--path", help="PATH.json: the points of a sequence (see docs/cuboidmaps.md)")
    p.add_argument("--width", type=int, default=None, help="map width in pixels (height = width / 2; default 256)")
    p.add_argument("--yaw", type=float, default=None, help="map centre azimuth, radians from +x (default 0)")
    p.add_argument("--margin", type=float, default=DEFAULT_MARGIN_M,
                   help=f"points nearer a face than this (m) are moved inside (default {DEFAULT_MARGIN_M})")
    p.add_argument("--reference", type=int, default=0, metavar="N",
                   help="with --path: also render the brute-force reference with N x N rays per pixel "
                        "and report the maps' consistency against it")
    p.add_argument("--out", required=True, help="MAP.exr for --point; a folder for --path")
    p.set_defaults(func=main)


def main(args) -> int:
    if args.width is not None and (args.width < 2 or args.width % 2):
        raise UsageError(None, "--width", f"must be an even integer >= 2, got {args.width}")
    if args.reference < 0:
        raise UsageError(None, "--reference", f"must be >= 0, got {args.reference}")
    if not (math.isfinite(args.margin) and args.margin >= 0):
        raise UsageError(None, "--margin", f"must be a finite number >= 0, got {args.margin}")
    cmap = CuboidMap.load(args.cuboid)
    if args.point is not None:
        width = args.width or 256
        yaw = 0.0 if args.yaw is None else args.yaw
        pt = np.asarray(args.point, dtype=np.float64)
        if not np.all(np.isfinite(pt)):
            raise UsageError(None, "--point", f"must be finite, got {pt.tolist()}")
        used = cmap.clamp_point(pt, args.margin)
        t = time.perf_counter()
        m = render_envmap(cmap, pt, width // 2, width, yaw=yaw, margin=args.margin)
        ms = (time.perf_counter() - t) * 1e3
        hdrio.write_rgb(args.out, m)
        print(json.dumps({"out": str(args.out), "shape": list(m.shape), "point": pt.tolist(),
                          "point_used": used.tolist(), "clamped": bool(np.abs(used - pt).max() > 0),
                          "render_ms": round(ms, 3)}))
        return 0
    spec = load_path(args.path)
    rep = render_path(cmap, spec, Path(args.out), width=args.width, yaw=args.yaw, margin=args.margin,
                      reference=args.reference)
    print(json.dumps(_headline(rep)))
    return 0


def _headline(rep: dict) -> dict:
    """The command's one-line JSON: per sequence its own steadiness and, against a truth, the
    temporal-difference errors (the headline) and the per-frame errors."""
    seqs = {}
    for k, v in rep["consistency"]["sequences"].items():
        seqs[k] = {m: v[m] for m in ("map_change_mean", "irradiance_change_mean", "map_jitter_mean")}
        if "vs_truth" in v:
            seqs[k].update({m: v["vs_truth"][m] for m in ("td_map_error_mean", "td_irradiance_error_mean",
                                                          "map_error_mean", "irradiance_error_mean")})
    return {"out": rep["out"], "frames": rep["frames"], "plot": rep["plot"], "truth": rep["consistency"]["truth"],
            "sequences": seqs}


def render_path(cmap: CuboidMap, spec: dict, out: Path, *, width: int | None = None, yaw: float | None = None,
                margin: float = DEFAULT_MARGIN_M, reference: int = 0, point_sampled: bool = False) -> dict:
    """Render a path (a `load_path` result) under `out`: frames, optional blend / reference
    (`reference` x `reference` rays per pixel, the truth unless truth maps are given) / the
    point-sampled reference (one ray per pixel, no anti-aliasing), consistency.json and
    consistency.png. Returns the report (also in consistency.json)."""
    pts = spec["points"]
    yaw = spec["yaw"] if yaw is None else yaw
    truth = None
    if spec.get("truth"):
        truth = [hdrio.read_rgb(t) for t in spec["truth"]]
        shapes = {g.shape for g in truth}
        if len(shapes) != 1:
            raise CuboidmapsError(spec["truth"][0], "truth", f"truth maps differ in size: {sorted(shapes)}")
        th, tw = truth[0].shape[:2]
        if width is not None and width != tw:
            raise CuboidmapsError(spec["truth"][0], "truth", f"truth maps are {tw} wide; --width {width} differs")
        width = tw
        if th * 2 != tw:
            raise CuboidmapsError(spec["truth"][0], "truth", f"truth maps must be W x W/2, got {tw}x{th}")
    width = width or spec.get("width") or 256
    height = width // 2
    out.mkdir(parents=True, exist_ok=True)
    frames, paths = [], []
    for k, pt in enumerate(pts):
        m = render_envmap(cmap, pt, height, width, yaw=yaw, margin=margin)
        frames.append(m)
        paths.append(str(hdrio.write_rgb(out / f"frame_{k:04d}.exr", m)))
    seqs = {"cuboid": frames}
    if spec.get("blend"):
        bl = spec["blend"]
        pano = hdrio.read_rgb(bl["panorama"])
        # the whole pose when known: a hand-held capture is tilted by a few degrees, and a
        # position-and-yaw pose would turn the panorama's horizon by that much
        pano_pose = bl.get("pose")
        if pano_pose is None:
            pano_pose = cv.pose_from_position_yaw(bl["position"], bl["yaw"])
        pano_map = panorama_as_map(pano, pano_pose, height, width, yaw)
        dest = pts[-1] if bl["destination"] is None else bl["destination"]
        seqs["blended"] = thesis_blend(cmap, pts, yaw, height, width, pano_map, bl["position"], dest)
        for k, m in enumerate(seqs["blended"]):
            hdrio.write_rgb(out / "blended" / f"frame_{k:04d}.exr", m)
    truth_name = None
    if reference:
        seqs["reference"] = [render_envmap_reference(cmap, pt, height, width, yaw=yaw, supersample=reference,
                                                     margin=margin) for pt in pts]
        for k, m in enumerate(seqs["reference"]):
            hdrio.write_rgb(out / "reference" / f"frame_{k:04d}.exr", m)
        truth_name = "reference"
    if point_sampled:
        seqs["point_sampled"] = [render_envmap_reference(cmap, pt, height, width, yaw=yaw, supersample=1,
                                                         margin=margin) for pt in pts]
    if truth is not None:
        seqs["truth"] = truth
        truth_name = "truth"
    report = temporal.compare(seqs, positions=pts, truth=truth_name)
    plot = temporal.plot(report, out / "consistency.png", title=f"cuboid map along {len(pts)} points")
    seq_paths = {"cuboid": paths}
    if "blended" in seqs:
        seq_paths["blended"] = [str(out / "blended" / f"frame_{k:04d}.exr") for k in range(len(pts))]
    if truth is not None:
        seq_paths["truth"] = [str(t) for t in spec["truth"]]
    rep = {"out": str(out), "frames": len(pts), "width": width, "height": height, "yaw": yaw,
           "points": np.asarray(pts).tolist(), "frame_paths": paths, "sequence_paths": seq_paths,
           "plot": str(plot), "consistency": report}
    schema.write_json(out / "consistency.json", rep)
    return rep


# ---------------------------------------------------------------- demo stage
def _room_box(room: schema.Room):
    x0, y0, x1, y1 = room.bbox
    return (np.array([x0, y0, room.floor_z]), np.array([x1, y1, room.ceiling_z]))


def _truth_lights(truth: dict, room_id: str, cmap: CuboidMap) -> tuple[list[Light], int]:
    """Lights and windows of `room_id` from a synthetic truth.json, as Light rectangles on the
    cuboid's faces: each entry's world `corners` (4 x 3) give its rectangle, `rgb` (or strength
    x colour) its strength; windows show `sky_rgb`. Entries that do not parse, or whose face is
    unknown, are skipped and counted (the generator's format may grow)."""
    lights, skipped = [], 0
    entries = [(e, "rgb") for e in truth.get("lights", []) or []]
    entries += [(e, "sky_rgb") for e in truth.get("windows", []) or []]
    for e, key in entries:
        try:
            if e.get("space", e.get("room")) != room_id:
                continue
            face = e["face"]
            if face not in cv.FACE_NAMES:
                skipped += 1
                continue
            rgb = e.get(key)
            if rgb is None and "strength" in e:
                rgb = np.asarray(e.get("colour", e.get("color", (1, 1, 1))), dtype=np.float64) * float(e["strength"])
            rgb = np.broadcast_to(np.asarray(rgb, dtype=np.float64), (3,))
            loc = cmap.to_local(np.asarray(e["corners"], dtype=np.float64).reshape(4, 3))
            sa, ta = FACE_AXES[face]
            lo, hi = loc.min(axis=0), loc.max(axis=0)
            lim = cmap.half
            lo_s, hi_s = max(lo[sa], -lim[sa]), min(hi[sa], lim[sa])
            lo_t, hi_t = max(lo[ta], -lim[ta]), min(hi[ta], lim[ta])
            if hi_s <= lo_s or hi_t <= lo_t or not np.all(np.isfinite(rgb)) or np.any(rgb < 0):
                skipped += 1
                continue
            lights.append(Light(face=face, center=((lo_s + hi_s) / 2, (lo_t + hi_t) / 2),
                                extent=(hi_s - lo_s, hi_t - lo_t), strength=tuple(float(x) for x in rgb)))
        except (KeyError, TypeError, ValueError, AttributeError):
            skipped += 1
    return lights, skipped


#: The demo path's map width (height = width / 2) and the true maps' Cycles samples per preset.
PATH_WIDTH = 128
TRUTH_SAMPLES = {"tiny": 16, "demo": 64}
_PATH_FIGURES = ("map_change_mean", "irradiance_change_mean", "map_jitter_mean")
_TRUTH_FIGURES = ("td_map_error_mean", "td_irradiance_error_mean", "map_error_mean", "irradiance_error_mean")


def _has_generator_scene(dataset) -> bool:
    from cuboidmaps.baselines.references import has_generator_scene  # a lower stage

    return has_generator_scene(Path(dataset))


def demo_stage(ctx) -> dict:
    """Demo: a cuboid map of one room of the demo dataset (its box from home.json, lights and
    windows from truth.json when present, else the box with a constant ambient), an env map at
    the room's first panorama, and a short path across the room with its consistency plot,
    under ctx.out / "envmap": the cuboid map, the blend with the source panorama and the true
    maps (Cycles, `true_envmaps`) along the path, compared by the temporal-difference error.
    Returns a small JSON summary."""
    out = Path(ctx.out) / "envmap"
    homes = schema.home_dirs(ctx.dataset)
    if not homes:
        raise CuboidmapsError(ctx.dataset, "homes", "no homes in the demo dataset (did the synth stage run?)")
    home_dir = homes[0]
    home = schema.load_home(home_dir)
    rooms = home.rooms()
    pano = next((p for p in home.panoramas if p.room in rooms), None)
    room = rooms[pano.room] if pano else next(iter(rooms.values()))
    lo, hi = _room_box(room)
    truth, truth_used = None, False
    tp = home_dir / "truth.json"
    if tp.is_file():
        v, probs = schema.read_json(tp)
        truth = v if not probs and isinstance(v, dict) else None
    # ambient: the room's panorama below the dataset's ambient threshold (lights removed), else
    # the middle ambient bin; one value for all faces (the labelling stage estimates per face)
    pano_img, pano_pose = None, None
    ambient = np.full(3, THESIS_BINS.ambient[1])
    if pano is not None:
        pdir = home_dir / schema.PANOS_DIR / pano.id
        try:
            pano_img = hdrio.read_rgb(pdir / schema.RGB_EXR)
            pano_pose = schema.load_pose(pdir)
            try:
                amax = schema.load_dataset_meta(ctx.dataset).thresholds.ambient_max
            except CuboidmapsError:
                amax = schema.THESIS_THRESHOLDS.ambient_max
            keep = pano_img.max(axis=2) <= amax
            if keep.any():
                om = np.broadcast_to(cv.solid_angles(*pano_img.shape[:2])[:, None], keep.shape)
                ambient = (pano_img[keep] * om[keep][:, None]).sum(0) / om[keep].sum()
        except CuboidmapsError:
            pano_img, pano_pose = None, None
    cmap = CuboidMap.constant(centre=tuple((lo + hi) / 2), size=tuple(hi - lo), ambient=ambient)
    n_lights, skipped = 0, 0
    if truth is not None:
        lights, skipped = _truth_lights(truth, room.id, cmap)
        cmap = cmap.with_lights(lights)
        n_lights, truth_used = len(lights), True
    cmap.save(out / "cuboid.json")
    W = 256
    at = pano_pose[:3, 3] if pano_pose is not None else cmap.to_world([0.0, 0.0, 1.4 - cmap.size[2] / 2])
    yaw = math.atan2(pano_pose[1, 0], pano_pose[0, 0]) if pano_pose is not None else 0.0
    t = time.perf_counter()
    env = render_envmap(cmap, at, W // 2, W, yaw=yaw)
    ms = (time.perf_counter() - t) * 1e3
    hdrio.write_rgb(out / "envmap.exr", env)
    summary = {"home": home.id, "room": room.id, "truth_json": truth_used, "lights": n_lights,
               "lights_skipped": skipped, "size_m": [round(x, 3) for x in cmap.size],
               "envmap": str(out / "envmap.exr"), "envmap_point": np.round(at, 3).tolist(), "render_ms": round(ms, 2)}
    if pano_img is not None:
        as_map = panorama_as_map(pano_img, pano_pose, W // 2, W, yaw)
        summary["vs_panorama"] = {k: round(v, 4) for k, v in temporal.frame_errors([env], [as_map]).items()
                                  if k.endswith("_mean")}
    # a path across the room at 1.4 m above the floor, 12 frames of 128 x 64, world-aligned
    # (yaw 0) as the true maps are
    z = 1.4 - cmap.size[2] / 2
    a_loc, b_loc = np.array([-0.3 * cmap.size[0], -0.3 * cmap.size[1], z]), np.array([0.3 * cmap.size[0], 0.25 * cmap.size[1], z])
    pts = cmap.to_world(a_loc + np.linspace(0, 1, 12)[:, None] * (b_loc - a_loc))
    spec = {"points": pts, "yaw": 0.0, "width": PATH_WIDTH, "truth": None, "blend": None}
    if pano_img is not None:
        hdrio.write_rgb(out / "source_panorama.exr", pano_img)
        spec["blend"] = {"panorama": out / "source_panorama.exr", "position": pano_pose[:3, 3],
                         "yaw": math.atan2(pano_pose[1, 0], pano_pose[0, 0]), "pose": pano_pose,
                         "destination": None}
    # the truth: the true maps along the path, rendered by Cycles in the generator's own scene
    # of this home (contract 6; cached, so a rerun reuses them)
    truth_note = None
    if _has_generator_scene(ctx.dataset):
        from cuboidmaps.datasets.synthetic.truth_renders import true_envmaps

        items = [{"id": f"path_{k:04d}", "home": home.id, "point": [float(v) for v in pt]} for k, pt in enumerate(pts)]
        got = true_envmaps(ctx.dataset, items, out / "truth", width=PATH_WIDTH,
                           samples=TRUTH_SAMPLES.get(ctx.preset, TRUTH_SAMPLES["demo"]), workers=ctx.workers)
        spec["truth"] = [got[it["id"]] for it in items]
    else:
        truth_note = "not a `cuboidmaps synth` dataset: no generator scene, so no true maps"
    rep = render_path(cmap, spec, out / "path")
    seqs = rep["consistency"]["sequences"]
    summary["path"] = {"frames": len(pts), "plot": rep["plot"], "consistency": str(out / "path" / "consistency.json"),
                       "truth_source": "cycles" if spec["truth"] else None, "truth_note": truth_note,
                       **{name: {m: (None if r.get(m) is None else round(r[m], 5)) for m in _PATH_FIGURES}
                          | {m: (None if r.get("vs_truth", {}).get(m) is None else round(r["vs_truth"][m], 5))
                             for m in _TRUTH_FIGURES if "vs_truth" in r}
                          for name, r in seqs.items()}}
    summary["files"] = [str(Path(p).relative_to(ctx.out)) for p in (rep["plot"], out / "envmap.exr")]
    print(f"[envmap] room {room.id}: {n_lights} lights; path of {len(pts)} frames -> {rep['plot']}",
          file=sys.stderr, flush=True)
    return summary
