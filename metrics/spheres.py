"""The sphere protocols: an environment map scored by the spheres it lights (docs/metrics.md).

- "stylelight": StyleLight's three spheres as DiffusionLight-evaluation runs them
  (stylelight/envmap2resize.py, tonemap.py, diffuse.py, matte_silver.py, mirror.py,
  fast_rmse.py): the map resized to 128 x 256 and tone-mapped (metrics.images.stylelight_tonemap),
  then a diffuse, a matte-silver and a mirror sphere rendered by Cycles at 960 x 540 with 5
  samples, denoised, transparent film; scored over the prediction's alpha mask; a method's figure
  is the mean over images, per sphere.
- "weber": Weber et al. 2022's nine diffuse spheres on a diffuse plane seen from above, 256 x 256,
  no tone mapping, no mask (editableindoor/res1_table.py); a method's figure is the median.

`render_protocol` renders a batch of maps in as few Blender children as there are workers
(start-up costs seconds: never one per sphere), cached per map: OUT/<protocol>/<digest>/ holds
<sphere>.exr (RGBA float32), the prepared map (StyleLight) and settings.json; the digest covers
the map file's bytes and the protocol's settings (version and scale included), so a changed map
or setting renders again and nothing else does. `protocol_scores` does the whole thing for one
prediction and its truth. `scale` < 1 shrinks the render resolution for demos (the settings
used are recorded); the protocol's own resolution is the default.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np

from cuboidmaps import hdrio, schema
from cuboidmaps.errors import CuboidmapsError, UsageError
from cuboidmaps.executor import Job, run_jobs
from cuboidmaps.provenance import canonical_json

from . import images

PROTOCOLS = ("stylelight", "weber")
PROTOCOL_VERSION = {"stylelight": 2, "weber": 2}
SPHERES = {"stylelight": ("diffuse", "matte_silver", "mirror"), "weber": ("spheres",)}
PROTOCOL_METRICS = {
    "stylelight": ("stylelight-rmse", "stylelight-si-rmse", "stylelight-angular"),
    "weber": ("weber-rmse", "weber-si-rmse", "weber-angular", "weber-psnr"),
}
JOB_TARGET = "cuboidmaps.metrics.spheres_job:render_batch"

# A lone convex sphere lit by the world: a ray leaving it can only reach the world, so one
# bounce of each kind gives the image every deeper limit gives (Blender's defaults of 12 / 4 / 4
# only cost time); nothing transmits, scatters in a volume or is transparent.
_SPHERE_ALONE_WHY = ("one convex sphere under a world: a reflected ray can only reach the world, so 1 diffuse and "
                     "1 glossy bounce render what Blender's default limits render; no transmission, volume or "
                     "transparent surfaces")
_DIFFUSE_SCENE_WHY = ("diffuse spheres on a diffuse plane: light bounces between them (Blender's default 4 diffuse "
                      "bounces kept); no glossy, transmissive, volume or transparent surface anywhere")

# The protocols' scripts are written for Blender 2.8x-2.9x (the Principled "Specular" socket,
# view_layers[0].cycles.use_denoising), whose Cycles had no light tree (3.5+) and left adaptive
# sampling off by default (on since 3.0); Blender 5 turns both on.
_ERA_WHY = ("adaptive sampling and the light tree off, as in the Blender 2.8x-2.9x the protocols' scripts are "
            "written for (no light tree there, adaptive sampling off by default)")


def _check_scale(scale) -> float:
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not 0 < float(scale) <= 1:
        raise UsageError(None, "scale", f"must be a number in (0, 1], got {scale!r}")
    return float(scale)


def protocol_settings(protocol: str, scale: float = 1.0) -> dict:
    """Everything that defines a protocol's renders at `scale` of its resolution, with the
    reasons for the Cycles limits: recorded with each render (settings.json) and in results."""
    if protocol not in PROTOCOLS:
        raise UsageError(None, "protocol", f"expected one of {', '.join(PROTOCOLS)}, got {protocol!r}")
    scale = _check_scale(scale)
    if protocol == "stylelight":
        return {
            "protocol": "stylelight", "version": PROTOCOL_VERSION["stylelight"], "scale": scale,
            "width": max(8, round(960 * scale)), "height": max(8, round(540 * scale)),
            "envmap_size": [128, 256],
            "tonemap": {"gamma": images.STYLELIGHT_GAMMA, "percentile": images.STYLELIGHT_PERCENTILE,
                        "max_mapping": images.STYLELIGHT_MAX_MAPPING, "clip": False},
            "cycles": {"samples": 5, "seed": 0, "denoise": True, "max_bounces": 1, "diffuse_bounces": 1,
                       "glossy_bounces": 1, "transmission_bounces": 0, "volume_bounces": 0,
                       "transparent_max_bounces": 0, "adaptive_sampling": False, "light_tree": False,
                       "why": _SPHERE_ALONE_WHY + "; " + _ERA_WHY},
            "film_transparent": True,
            "sphere": {"radius": 1.0, "segments": 32, "rings": 16, "subdivision": 1},
            "camera": {"location": [0.0, -16.0, 2.0], "lens": 85.0, "sensor_width": 36.0, "sensor_height": 24.0,
                       "fstop": 0.5, "blades": 11, "focus": "sphere", "track": "sphere"},
            "materials": {
                "diffuse": {"base_color": [0.8, 0.8, 0.8], "metallic": 0.0, "specular": 0.5, "roughness": 0.364,
                            "ior": 1.5},
                "matte_silver": {"base_color": [0.8, 0.8, 0.8], "metallic": 1.0, "specular": 0.0,
                                 "roughness": 0.3271, "ior": 1.5},
                "mirror": {"base_color": [0.8, 0.8, 0.8], "metallic": 1.0, "specular": 0.2, "roughness": 0.0,
                           "ior": 1.5},
            },
            "mask": "prediction alpha > 0", "aggregate": "mean over images, per sphere",
        }
    side = max(8, round(256 * scale))
    return {
        "protocol": "weber", "version": PROTOCOL_VERSION["weber"], "scale": scale, "width": side, "height": side,
        "cycles": {"samples": 64, "seed": 0, "denoise": True, "max_bounces": 4, "diffuse_bounces": 4,
                   "glossy_bounces": 0, "transmission_bounces": 0, "volume_bounces": 0,
                   "transparent_max_bounces": 0, "adaptive_sampling": False, "light_tree": False,
                   "why": _DIFFUSE_SCENE_WHY + "; " + _ERA_WHY},
        "film_transparent": False,
        "grid": {"centres": [-1.0, 0.0, 1.0], "radius": 0.4, "segments": 32, "rings": 16, "subdivision": 1,
                 "sphere_albedo": [0.8, 0.8, 0.8], "plane_albedo": [0.8, 0.8, 0.8], "plane_size": 8.0},
        "camera": {"type": "orthographic", "location": [0.0, 0.0, 10.0], "ortho_scale": 3.2, "looking": "down -z"},
        "mask": "none (the whole image)", "aggregate": "median over images",
    }


def _digest(path: Path, settings: dict) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    h.update(canonical_json(settings))
    return h.hexdigest()[:16]


def prepare_stylelight_map(envmap: np.ndarray) -> tuple[np.ndarray, float]:
    """(H, 2H, 3) linear map -> ((128, 256, 3) float32 tone-mapped map, alpha): resized
    (OpenCV area averaging when shrinking, bilinear when growing; envmap2resize.py uses skylibs'
    resize) then StyleLight's tone map."""
    h, w = envmap.shape[:2]
    interp = cv2.INTER_AREA if h >= 128 else cv2.INTER_LINEAR
    small = cv2.resize(np.asarray(envmap, dtype=np.float32), (256, 128), interpolation=interp)
    return images.stylelight_tonemap(small)


def _cache_entry(protocol: str, settings: dict, envmap_path: Path, out_dir: Path) -> dict:
    """The cache folder of one map, preparing the map (StyleLight) if needed; returns
    {"envmap": path the renders use, "renders": {sphere: path}, "folder"}."""
    rgb = hdrio.read_rgb(envmap_path)  # validates (full decode, finite) before anything is rendered
    if rgb.shape[1] != 2 * rgb.shape[0]:
        raise CuboidmapsError(envmap_path, "", f"an equirect environment map is (H, 2H, 3), got {rgb.shape}")
    folder = out_dir / protocol / _digest(envmap_path, settings)
    folder.mkdir(parents=True, exist_ok=True)
    used = envmap_path.resolve()
    if protocol == "stylelight":
        used = folder / "envmap.exr"
        if not used.exists():
            toned, alpha = prepare_stylelight_map(rgb)
            hdrio.write_rgb(used, toned)
            schema.write_json(folder / "tonemap.json", {"alpha": alpha, "source": str(envmap_path)})
    return {"folder": folder, "envmap": used, "renders": {s: folder / f"{s}.exr" for s in SPHERES[protocol]}}


def render_protocol(protocol: str, envmap_paths, out_dir, *, executor: str = "local", workers: int = 2,
                    scale: float = 1.0, progress: bool = True) -> dict[str, dict[str, Path]]:
    """Render the protocol's spheres for every map (cached: only missing renders are made).

    envmap_paths: EXR files, (H, 2H, 3) linear world-aligned equirect. Returns
    {str(path): {sphere: render path}} (render: RGBA float32 EXR). The pending maps are split
    into at most `workers` batches, one Blender child each (executor "serial": one child with
    `workers` threads). Raises CuboidmapsError for an unreadable map or a failed batch.
    """
    settings = protocol_settings(protocol, scale)
    out_dir = Path(out_dir)
    entries = {str(p): _cache_entry(protocol, settings, Path(p), out_dir) for p in envmap_paths}
    pending: dict[Path, dict] = {}
    for e in entries.values():
        missing = {s: str(r) for s, r in e["renders"].items() if not r.exists()}
        if missing:
            pending[e["folder"]] = {"envmap": str(e["envmap"]), "outputs": missing}
    if pending:
        items = list(pending.values())
        n_batches = 1 if executor == "serial" else max(1, min(workers, len(items)))
        batches = [items[i::n_batches] for i in range(n_batches)]
        jobs = [Job(f"{protocol}-batch-{i}", JOB_TARGET, {"protocol": protocol, "settings": settings, "items": b})
                for i, b in enumerate(batches)]
        results = run_jobs(jobs, executor=executor, workers=workers, retries=1, progress=progress,
                           desc=f"{protocol} spheres")
        bad = [r for r in results if not r.ok]
        if bad:
            raise CuboidmapsError(out_dir, protocol, f"{len(bad)} render batch(es) failed: {bad[0].error}")
        blender_version = results[0].result.get("blender", "")
        for folder in pending:
            schema.write_json(folder / "settings.json", dict(settings, renderer=f"Blender {blender_version} Cycles"))
    return {k: dict(e["renders"]) for k, e in entries.items()}


def read_render(path) -> tuple[np.ndarray, np.ndarray]:
    """A protocol render: (rgb (H, W, 3) float32, alpha (H, W) float32)."""
    rgb, alpha = images.read_image(path)
    if alpha is None:
        alpha = np.ones(rgb.shape[:2], dtype=np.float32)
    return rgb, alpha


def scores_from_renders(protocol: str, pred_renders: dict, gt_renders: dict) -> dict[str, float]:
    """The protocol's metrics on one prediction's renders against the truth's: StyleLight
    {"<metric>/<sphere>": value} for its three spheres (mask = the prediction's alpha > 0),
    Weber {"<metric>": value}."""
    out = {}
    for sphere in SPHERES[protocol]:
        p_rgb, p_alpha = read_render(pred_renders[sphere])
        g_rgb, _ = read_render(gt_renders[sphere])
        pred = np.concatenate([p_rgb, p_alpha[..., None]], axis=2)
        for name in PROTOCOL_METRICS[protocol]:
            key = f"{name}/{sphere}" if protocol == "stylelight" else name
            out[key] = images.compute(name, pred, g_rgb)
    return out


def protocol_scores_many(pairs, out_dir, *, protocol: str, executor: str = "local", workers: int = 2,
                         scale: float = 1.0, progress: bool = True) -> list[dict[str, float]]:
    """protocol_scores for many (prediction map, truth map) pairs, all rendered in one batch."""
    pairs = [(str(p), str(g)) for p, g in pairs]
    paths = list(dict.fromkeys([p for pair in pairs for p in pair]))
    renders = render_protocol(protocol, paths, out_dir, executor=executor, workers=workers, scale=scale,
                              progress=progress)
    return [scores_from_renders(protocol, renders[p], renders[g]) for p, g in pairs]


def protocol_scores(pred_envmap_path, gt_envmap_path, out_dir, *, protocol: str, executor: str = "local",
                    workers: int = 2, scale: float = 1.0, progress: bool = True) -> dict[str, float]:
    """Render both maps' spheres exactly as the protocol defines (cached under out_dir) and
    return {metric name: value} (StyleLight: "<metric>/<sphere>" keys for its three spheres)."""
    return protocol_scores_many([(pred_envmap_path, gt_envmap_path)], out_dir, protocol=protocol,
                                executor=executor, workers=workers, scale=scale, progress=progress)[0]


def split_key(key: str) -> tuple[str, str | None]:
    """"stylelight-rmse/mirror" -> ("stylelight-rmse", "mirror"); "weber-rmse" -> ("weber-rmse", None)."""
    name, _, sphere = key.partition("/")
    return name, sphere or None


__all__ = ["PROTOCOLS", "SPHERES", "PROTOCOL_METRICS", "protocol_settings", "render_protocol", "protocol_scores",
           "protocol_scores_many", "scores_from_renders", "prepare_stylelight_map", "split_key", "read_render"]
