"""Real indoor captures for emitter detection: bpy's CC0 studio lights (Poly Haven, 1024 x 512
OpenEXR, clamped at 32000; `license.txt` beside them), with their lights annotated by hand from
the tonemapped images, and the figure of docs/labels.md ("Real captures").

`python -m cuboidmaps.labeling.lights_real OUT.png` draws both captures, tonemapped, with the
annotated boxes (green) and the detected emitters (red box and centroid).

The files are located without importing bpy (the driver never imports it): the package folder
comes from importlib's find_spec, the captures from bpy/<version>/datafiles/studiolights/world.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import cv2
import numpy as np

from cuboidmaps import durable, hdrio

from . import lights as L

#: Hand-annotated lights at 1024 x 512: name -> pixel box [x0, y0, x1, y1) around the fixture
#: and its glow (read off the tonemapped image at two exposures). Each must hold exactly one
#: detected emitter's centroid, and every emitter's centroid must lie in one of them.
ANNOTATIONS = {
    # studio_small_01: two globe lamps, a spot, a fluorescent strip; dark curtains, a grey floor
    # (0.14, lit by them: not an emitter) and a white backdrop
    "studio": {
        "left globe": (138, 226, 184, 274),
        "right globe": (682, 220, 732, 268),
        "spot": (372, 160, 402, 192),
        "fluorescent strip": (738, 180, 802, 206),
    },
    # hotel_room: two ceiling downlights, one above the door, one on the right, a wall sconce,
    # the curtained window; and, seen in the mirror above the bed, the window's reflection
    "interior": {
        "downlight left": (248, 84, 274, 104),
        "downlight right": (453, 98, 477, 118),
        "light above the door": (154, 158, 172, 174),
        "light on the right": (928, 146, 946, 162),
        "wall sconce": (22, 156, 70, 194),
        "window": (514, 126, 726, 322),
        # not an emitter but the window's light sent back by a mirror (3.5 against the window's
        # 5.9, 22 x its dark surround): the detector cannot tell a mirror image from a window
        # and reports it; kept apart so that the test says so (docs/labels.md)
        "window in the mirror": (796, 232, 812, 276),
    },
}
#: Annotations that are not emitters but which the detector is known to report (see above).
KNOWN_REFLECTIONS = {"interior": ("window in the mirror",)}


def captures_folder() -> Path | None:
    """bpy's studiolights/world folder, or None when bpy or its datafiles are absent."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        return None
    for base in spec.submodule_search_locations:
        for world in sorted(Path(base).glob("*/datafiles/studiolights/world")):
            if (world / "studio.exr").is_file() and (world / "interior.exr").is_file():
                return world
    return None


def load(folder: Path, name: str, width: int = 1024) -> np.ndarray:
    """(width / 2, width, 3) float32 RGB of one capture of `folder` (captures_folder()): read with
    hdrio, reduced with OpenCV's area filter when width < 1024."""
    rgb = hdrio.read_rgb(folder / f"{name}.exr", allow_nonfinite=True)
    if width != rgb.shape[1]:
        rgb = cv2.resize(rgb, (width, width // 2), interpolation=cv2.INTER_AREA)
    return rgb


def match(det: L.EmitterDetection, name: str) -> tuple[dict[str, list[int]], list[int]]:
    """Annotated box name -> indices of the emitters whose centroid it holds (boxes scaled to the
    detection's width); and the indices of the emitters no box holds."""
    s = det.shape[1] / 1024.0
    inside = {k: [] for k in ANNOTATIONS[name]}
    outside = []
    for i, e in enumerate(det.emitters):
        x, y = e.centroid
        hits = [k for k, (x0, y0, x1, y1) in ANNOTATIONS[name].items() if x0 * s <= x < x1 * s and y0 * s <= y < y1 * s]
        for k in hits:
            inside[k].append(i)
        if not hits:
            outside.append(i)
    return inside, outside


def figure(folder: Path, out: Path, width: int = 1024, shown: int = 768) -> None:
    """Both captures one above the other, tonemapped (white at the 99th percentile of luminance),
    annotated boxes in green, detected emitters' boxes in red with a red centroid dot."""
    from .model_inputs import tone_map

    rows = []
    for name in ANNOTATIONS:
        rgb = load(folder, name, width)
        det = L.detect_emitters(rgb)
        white = float(np.percentile(rgb @ np.asarray(L.LUMINANCE_WEIGHTS, np.float32), 99))
        # detected at `width`, drawn on a `shown`-wide picture (a smaller file for the docs)
        img = cv2.resize(np.ascontiguousarray(tone_map(rgb, white)[..., ::-1]), (shown, shown // 2),
                         interpolation=cv2.INTER_AREA)
        s, k = shown / 1024.0, shown / width
        for x0, y0, x1, y1 in ANNOTATIONS[name].values():
            cv2.rectangle(img, (int(x0 * s), int(y0 * s)), (int(x1 * s) - 1, int(y1 * s) - 1), (0, 200, 0), 1)
        for e in det.emitters:
            x0, y0, x1, y1 = e.bbox
            cv2.rectangle(img, (int((x0 - 1) * k), int((y0 - 1) * k)), (int(min(x1, width) * k), int(y1 * k)),
                          (0, 0, 255), 1)
            cv2.circle(img, (int(e.centroid[0] * k), int(e.centroid[1] * k)), 2, (0, 0, 255), -1)
        cv2.putText(img, f"{name}: {len(det.emitters)} emitters", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(img)
    durable.write_bytes(out, cv2.imencode(".png", np.vstack(rows), [cv2.IMWRITE_PNG_COMPRESSION, 9])[1].tobytes())


if __name__ == "__main__":
    world = captures_folder()
    if world is None:
        sys.exit("bpy's studio-light captures (bpy/<version>/datafiles/studiolights/world) are absent")
    figure(world, Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs/lights_real_captures.png"))
