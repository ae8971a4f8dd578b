"""`cuboidmaps lights PANO [--profile NAME | --dataset DIR] [--json]`: light detection alone on
any equirect panorama, no floor plan or depth needed (docs/labels.md).

Two results, both reported. Emitters: every light (spots, panels, strips, lamps, windows) as one
region each, whatever its size, found by the scale-free energy profile (lights.detect_emitters:
a connected bright region holding a share of the radiant energy over the sphere). Lights: the
labelling profile's rule (thesis by default: 15000 / 80 % / 1.5 %) on the whole panorama, so a
light needs min_light_fraction of the panorama's pixels (`--min-fraction` sets another).
PANO: OpenEXR (.exr) or Radiance (.hdr), scene-linear; or an 8-bit PNG / JPEG, decoded from sRGB
to linear [0, 1]: its strengths are then relative and its lights clipped at 1.0. `--json` prints
{"emitters": [{"bbox", "centroid", "direction", "solid_angle_sr", "energy_share", "rgb",
"peak", ...}], "lights": [{"bbox": [x0, y0, x1, y1], "pixels": n, "strength": [r, g, b], ...}],
"ambient", "warnings", "stray_pixels", ...}; bbox in pixels, ends exclusive, x1 > width when a
light wraps across the seam. Warnings (stray pixels, all-black, saturated) also go to stderr.
Exit 0 with a result (also with warnings), 1 for a file that cannot be read, 2 for usage.
"""
from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from cuboidmaps import hdrio
from cuboidmaps.errors import CuboidmapsError, UsageError

from . import lights as L


def register(sub) -> None:
    p = sub.add_parser("lights", help="detect the lights (and ambient) of one HDR equirect panorama",
                       description=__doc__.split("\n\n")[1])
    p.add_argument("panorama", metavar="PANO", help="equirect panorama: .exr or .hdr (HDR), .png / .jpg (LDR, "
                                                    "strengths relative)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--profile", default=None,
                     help=f"thresholds profile: {', '.join(sorted(L.PROFILES))} (default thesis)")
    src.add_argument("--dataset", metavar="DIR", default=None,
                     help="use the thresholds profile of DIR/dataset.json")
    p.add_argument("--min-fraction", type=float, default=None, metavar="F",
                   help="a light needs at least this fraction of the panorama's pixels (default: "
                        "the profile's min_light_fraction)")
    p.add_argument("--method", choices=L.METHODS, default="fast",
                   help="fast (default) or reference (the thesis's text step by step; same result, slow)")
    p.add_argument("--growth", choices=L.GROWTHS, default="centred",
                   help="patch growth: centred 3x3, 5x5, ... (default) or literal 3x3, 4x4, 5x5, ...")
    p.add_argument("--scalar", choices=L.SCALARS, default="luminance",
                   help="value compared with the thresholds: Rec. 709 luminance (default) or max channel")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=main)


def _thresholds(args):
    if args.dataset is not None:
        from cuboidmaps.schema import load_dataset_meta

        th = load_dataset_meta(args.dataset).thresholds
    else:
        name = args.profile or "thesis"
        try:
            th = L.get_profile(name)
        except CuboidmapsError as e:
            raise UsageError(None, "--profile", e.message) from None
    if args.min_fraction is not None:
        if not 0 < args.min_fraction <= 1:
            raise UsageError(None, "--min-fraction", f"expected a fraction in (0, 1], got {args.min_fraction}")
        th = replace(th, min_light_fraction=args.min_fraction)
    return th


LDR_SUFFIXES = (".png", ".jpg", ".jpeg")
LDR_NOTE = ("8-bit LDR input: decoded from sRGB to linear [0, 1], so strengths and energies are relative "
            "and anything brighter than white is clipped at 1.0")


def read_panorama(path) -> tuple:
    """(rgb (H, W, 3) float32 scene-linear, relative_units) for .exr (cuboidmaps.hdrio), .hdr
    (Radiance RGBE through OpenCV) or .png / .jpg (8-bit sRGB through OpenCV, decoded to linear
    [0, 1]: relative_units True). CuboidmapsError naming the file otherwise."""
    suffix = Path(path).suffix.lower()
    if suffix in LDR_SUFFIXES:
        from cuboidmaps.datasets.converters.common import read_ldr_rgb

        return read_ldr_rgb(Path(path)), True
    if suffix == ".hdr":
        if not Path(path).is_file():
            raise CuboidmapsError(path, "", "no such file")
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None or img.ndim != 3 or img.shape[2] < 3 or img.dtype != np.float32:
            raise CuboidmapsError(path, "", "not a readable Radiance .hdr colour image")
        return np.ascontiguousarray(img[..., 2::-1]), False
    return hdrio.read_rgb(path, allow_nonfinite=True), False


def main(args) -> int:
    th = _thresholds(args)
    rgb, relative_units = read_panorama(args.panorama)
    prep = L.prepare(rgb, scalar=args.scalar, path=args.panorama)
    det = L.detect_lights(prep, None, th, method=args.method, growth=args.growth, path=args.panorama)
    em = L.detect_emitters(prep, relative_units=relative_units)
    notes = [LDR_NOTE] if relative_units else []
    for msg in det.warnings:
        print(f"cuboidmaps lights: warning: {args.panorama}: {msg}", file=sys.stderr)
    if args.json:
        out = {"panorama": str(args.panorama), "emitters": [e.to_json() for e in em.emitters],
               "emitter_detection": {k: v for k, v in em.to_json().items() if k not in ("emitters", "stray_pixels",
                                                                                      "warnings", "image")},
               "input_notes": notes} | det.to_json()
        print(json.dumps(out, indent=1, allow_nan=False))
        return 0
    for n in notes:
        print(f"note: {n}")
    print(f"emitters (profile {em.profile.name}: luminance >= {em.threshold or 0:g}, energy share >= "
          f"{100 * em.profile.min_share:g} %):")
    if em.emitters:
        from cuboidmaps.bench import print_table

        print_table([{"#": k + 1, "bbox": str(list(e.bbox)), "pixels": e.pixels,
                      "energy %": f"{100 * e.energy_share:.2f}", "solid angle sr": f"{e.solid_angle_sr:.3g}",
                      "rgb": "(" + ", ".join(f"{v:.4g}" for v in e.rgb) + ")", "peak": f"{e.peak:.4g}",
                      "direction": "(" + ", ".join(f"{v:.3f}" for v in e.direction) + ")",
                      "energy +- %": f"{100 * e.rim_share:.1f}"}
                     for k, e in enumerate(em.emitters)])
        print("(energy +- %: the energy of the light's partly covered edge pixels, its uncertainty "
              "on this pixel grid)")
    else:
        print("no emitters")
    for e in em.lit_surface:
        print(f"not an emitter: bbox {list(e.bbox)}, {100 * e.energy_share:.2f} % of the energy, luminance "
              f"{e.luminance:.4g}: no brighter than a white surface lit by the rest of the panorama")
    print("labelling rule:")
    h, w = det.shape
    t = det.thresholds
    print(f"{args.panorama}: {w}x{h}, profile {th.name}", end="")
    if t is not None:
        print(f" (light_min {t.light_min:g}, grow_fraction {t.grow_fraction:g}, a light needs "
              f"{100 * t.min_light_fraction:g} % of the panorama's pixels, ambient_max {t.ambient_max:g})")
    else:
        print(" (no thresholds could be defined)")
    if det.lights:
        rows = [{"#": k + 1, "bbox": str(list(lt.bbox)), "pixels": lt.pixels,
                 "strength (r, g, b)": "(" + ", ".join(f"{v:.0f}" for v in lt.strength) + ")",
                 "size %": f"{lt.size_pct:.2f}", "aspect": f"{lt.aspect:.2f}",
                 "centroid (x, y)": f"({lt.centroid[0]:.1f}, {lt.centroid[1]:.1f})"}
                for k, lt in enumerate(det.lights)]
        from cuboidmaps.bench import print_table

        print_table(rows)
    else:
        print("no lights")
    for n in det.notes:
        print(f"note: {n}")
    print(f"candidates: {len(det.lights)} lights, {len(det.rejected)} rejected (fewer pixels than "
          f"the minimum fraction)")
    a = det.ambient
    if a is None:
        print("ambient: undefined (no pixel left)")
    else:
        print(f"ambient: ({a.rgb[0]:.1f}, {a.rgb[1]:.1f}, {a.rgb[2]:.1f}), scalar {a.scalar:.1f}, "
              f"over {a.pixels} pixels")
    return 0
