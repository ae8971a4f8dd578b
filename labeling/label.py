"""`cuboidmaps label DATASET`: a cuboid per room with per-face lights and ambient (thesis §3.1.2).

Per home (`label_home`, a pure job the executor maps; it reads only panoramas, depth, poses,
home.json and dataset.json — never the synthetic truth):
1. every floor's panoramas are fused and the floor plan's alignment checked (floorplan.py); a
   floor that does not align is reported and its rooms are not labelled, the rest is;
2. each panorama is segmented into its room's faces (segmentation.py); the index mask, its legend
   and an overlay picture are written under homes/H/panos/P/;
3. each room's cuboid: plan width and depth, height from depth (cuboids.py);
4. per face of each room: lights (lights.py, the dataset's thresholds profile) on every
   panorama of the room, fused on the face plane (fuse_face_lights: one light seen by several
   panoramas is measured on the one that sees it with most pixels), ambient as the
   pixel-weighted mean over the room's panoramas. A window's pixels belong to its wall (daylight through it is one of the wall's
   lights, as in the thesis); pixels of a passageway (the next room), of an occluder in front of
   the face, or where the scan disagrees with the plan belong to no face.
   Light size is measured on the face itself: each light pixel's ray meets the face's plane,
   giving face coordinates in metres; size = the sum of the lights' box areas as % of the face's
   area (several lights on one face add up, so strength x size keeps the face's emitted power),
   position = their area-weighted centre in [0, 1] face coordinates (u along the wall from its
   left end seen from inside, v up; for the ceiling u along local x, v along local y), aspect =
   width / height of the largest light's box. Strength = mean RGB over all the face's light
   pixels (the thesis: "the average of the detected light values").
Then the dataset: the one split by home (splits.py), bins searched on the training homes only
(bins.py; or a fixed profile), and labels.parquet: one row per room and viewpoint (looking into
the room through each of its passageways, plus one row in the cuboid's own frame), continuous
values and classes side by side, faces named front / back / left / right from that viewpoint.
"""
from __future__ import annotations

import math
import os
import threading
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np

from cuboidmaps import durable
from cuboidmaps import conventions as cv
from cuboidmaps.conventions import HALF_MAX
from cuboidmaps import geometry, hdrio, schema
from cuboidmaps.errors import CuboidmapsError, Problem

from . import cuboids as cb
from . import floorplan as fp
from . import lights as lt
from . import segmentation as sg

LABELS_FORMAT_VERSION = 1
FACES = ("floor", "ceiling") + cb.WALL_FACES
LIT_FACES = ("ceiling",) + cb.WALL_FACES
VIEW_FACES = ("floor", "ceiling", "front", "back", "left", "right")
HOME_LABELS = "labels.json"


# ---------------------------------------------------------------- per panorama
def face_masks(seg: sg.Segmentation, room, cuboid: cb.RoomCuboid) -> dict[str, np.ndarray]:
    """{face name: (H, W) bool} for FACES (windows joined to their wall), through one lookup
    table from mask values to faces (one pass over the mask, then one comparison per face)."""
    names = cb.edge_faces(room, cuboid)
    lut = np.full(int(seg.mask.max()) + 1, -1, np.int8)
    code = {f: i for i, f in enumerate(FACES)}
    lut[sg.FLOOR] = code["floor"]
    lut[sg.CEILING] = code["ceiling"]
    for k, name in enumerate(names):
        if sg.WALL_BASE + k < len(lut):
            lut[sg.WALL_BASE + k] = code[name]
    for e in seg.legend:
        if e["kind"] == "window":
            lut[e["index"]] = code[names[e["edge"]]]
    h, w = seg.mask.shape
    faces = np.empty((h, w), np.int8)
    step = max(1, (1 << 21) // w)  # bands: the index conversion to intp is 8 bytes a pixel
    for r0 in range(0, h, step):
        np.take(lut, seg.mask[r0:r0 + step], out=faces[r0:r0 + step])
    return {f: faces == i for f, i in code.items()}


def light_boxes(det: lt.Detection, cuboid: cb.RoomCuboid, face: str, camera_to_world) -> list[dict]:
    """Each detected light of a face measured on the face plane: [{"box": (u0, v0, u1, v1)
    metres in face coordinates (cuboid.face_frame), "pixels", "rgb" (3,), "scalar"}]; a light
    none of whose rays meets the plane in front of the camera is left out."""
    if not det.lights:
        return []
    h, w = det.shape
    origin, u, v, eu, ev = cuboid.face_frame(face)
    normal = np.cross(u, v)
    pose = np.asarray(camera_to_world, dtype=np.float64)
    cam = pose[:3, 3]
    def on_face(x, y):
        """(u, v) metres on the face of the rays through pixel coordinates x, y (NaN: misses)."""
        dirs = cv.rotate(cv.pixel_to_direction(x, y, h, w), pose[:3, :3])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = float(cv.dot3(origin - cam, normal)) / cv.dot3(dirs, normal)
        t = np.where(np.isfinite(t) & (t > 0), t, np.nan)
        p = cam + dirs * t[..., None] - origin
        return cv.dot3(p, u), cv.dot3(p, v)

    boxes = []
    for light in det.lights:
        pu, pv = on_face(light.cols + 0.5, light.rows + 0.5)
        ok = np.isfinite(pu)
        if not ok.any():
            continue
        # pixel centres span a light's box less half a pixel on each side: widen it by half
        # the footprint of one pixel at the light's centre (from the local Jacobian)
        cx, cy = light.centroid
        qu, qv = on_face(np.array([cx, cx + 1.0, cx]), np.array([cy, cy, cy + 1.0]))
        hu = 0.5 * (abs(qu[1] - qu[0]) + abs(qu[2] - qu[0])) if np.isfinite(qu).all() else 0.0
        hv = 0.5 * (abs(qv[1] - qv[0]) + abs(qv[2] - qv[0])) if np.isfinite(qv).all() else 0.0
        boxes.append({"box": (max(0.0, pu[ok].min() - hu), max(0.0, pv[ok].min() - hv),
                              min(eu, pu[ok].max() + hu), min(ev, pv[ok].max() + hv)),
                      "pixels": light.pixels,
                      # a lights.Light has its strength; an emitter (face_emitters) its rgb
                      "rgb": tuple(float(x) for x in getattr(light, "strength", getattr(light, "rgb", (0, 0, 0)))),
                      "scalar": float(getattr(light, "strength_scalar", getattr(light, "luminance", 0.0)))})
    return boxes


def boxes_geometry(boxes: list[dict], eu: float, ev: float) -> dict:
    """size_pct, position, aspect and boxes_m of a face's light boxes (light_boxes' entries) on a
    face of extent eu x ev metres (module doc); {} for no boxes."""
    if not boxes:
        return {}
    b = np.array([x["box"] for x in boxes], dtype=np.float64)
    area = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    big = int(np.argmax(area))
    wts = area / area.sum() if area.sum() > 0 else np.full(len(b), 1.0 / len(b))
    cu = float(((b[:, 0] + b[:, 2]) / 2 / eu) @ wts)
    cvv = float(((b[:, 1] + b[:, 3]) / 2 / ev) @ wts)
    bw, bh = b[big, 2] - b[big, 0], b[big, 3] - b[big, 1]
    # rounded (to far below what a label needs) so that the last-bit noise of numpy's SIMD
    # transcendental functions never changes the bytes written for the same inputs
    return {"size_pct": round(float(min(100.0, 100.0 * area.sum() / (eu * ev))), 6),
            "position": [round(cu, 6), round(cvv, 6)],
            "aspect": round(float(bw / bh), 6) if bh > 0 else None,
            "boxes_m": [[round(float(x), 4) for x in row] for row in b]}


def light_geometry(det: lt.Detection, cuboid: cb.RoomCuboid, face: str, camera_to_world) -> dict:
    """Size %, position and aspect of one panorama's lights of a face, measured on the face plane
    (module doc)."""
    _, _, _, eu, ev = cuboid.face_frame(face)
    return boxes_geometry(light_boxes(det, cuboid, face, camera_to_world), eu, ev)


def _same_light(a, b) -> bool:
    """Do two boxes (u0, v0, u1, v1) on one face, from two panoramas, show the same light? They
    overlap by at least half of the smaller, or one's centre lies in the other (a small light
    whose boxes are as coarse as the pixels of each view)."""
    iw = min(a[2], b[2]) - max(a[0], b[0])
    ih = min(a[3], b[3]) - max(a[1], b[1])
    area = lambda r: max(r[2] - r[0], 0.0) * max(r[3] - r[1], 0.0)  # noqa: E731
    if iw > 0 and ih > 0 and iw * ih >= 0.5 * min(area(a), area(b)):
        return True
    inside = lambda p, r: r[0] <= p[0] <= r[2] and r[1] <= p[1] <= r[3]  # noqa: E731
    ca, cb_ = ((a[0] + a[2]) / 2, (a[1] + a[3]) / 2), ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)
    return inside(ca, b) or inside(cb_, a)


def fuse_face_lights(per_pano: list[tuple[str, list[dict]]]) -> list[dict]:
    """A face's lights over every panorama of its room: per_pano [(panorama id, light_boxes)].
    Boxes of different panoramas that show the same light (`_same_light`) are one light, measured
    on the panorama that sees it with most pixels (the nearest, least oblique view); a light only
    one panorama sees is kept (a ceiling panel behind a beam in one view, in plain view in the
    next). Returns the chosen boxes, each with its "pano", in a fixed order."""
    items = [dict(b, pano=pid) for pid, boxes in per_pano for b in boxes]
    parent = list(range(len(items)))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(items)):
        for j in range(i + 1, len(items)):
            if items[i]["pano"] != items[j]["pano"] and _same_light(items[i]["box"], items[j]["box"]):
                parent[root(j)] = root(i)
    groups: dict[int, list[dict]] = {}
    for i, it in enumerate(items):
        groups.setdefault(root(i), []).append(it)
    chosen = []
    for g in groups.values():
        # the group's view: the panorama holding most of its pixels (ties: the lower id); all of
        # that view's boxes in the group are kept, so two lamps one view merges and the next
        # view separates stay two
        px: dict[str, int] = {}
        for it in g:
            px[it["pano"]] = px.get(it["pano"], 0) + it["pixels"]
        best = min(px, key=lambda k: (-px[k], k))
        chosen.extend(it for it in g if it["pano"] == best)
    return sorted(chosen, key=lambda x: (x["box"][0], x["box"][1], x["pano"]))


def face_emitters(det: lt.EmitterDetection, mask: np.ndarray, cuboid: cb.RoomCuboid, face: str, camera_to_world,
                  th, n_face: int | None = None) -> list[dict]:
    """The detected emitters (lights.detect_emitters, on the whole panorama) that lie on a face:
    those with most of their pixels in the face's (H, W) bool mask. Each: box_m [u0, v0, u1, v1]
    on the face (metres, as light_geometry's boxes_m), pixels, solid_angle_sr, energy_share,
    rgb, luminance, peak, direction (camera frame), and thesis_rule: whether the thesis's
    labelling profile counts it (peak above light_min and at least min_light_fraction of the
    face's pixels). n_face: the mask's pixel count where the caller has it."""
    n_face = int(np.count_nonzero(mask)) if n_face is None else int(n_face)
    out = []
    for e in det.emitters:
        if 2 * int(np.count_nonzero(mask[e.rows, e.cols])) <= e.pixels:
            continue
        one = SimpleNamespace(shape=det.shape, lights=[e])
        geo = light_geometry(one, cuboid, face, camera_to_world)
        if not geo:
            continue
        out.append({"box_m": geo["boxes_m"][0], "pixels": e.pixels, "solid_angle_sr": round(e.solid_angle_sr, 9),
                    "energy_share": round(e.energy_share, 6), "rgb": [round(v, 4) for v in e.rgb],
                    "luminance": round(e.luminance, 4), "peak": round(e.peak, 4),
                    "direction": [round(v, 6) for v in e.direction],
                    "thesis_rule": bool(e.peak > th.light_min and e.pixels >= th.min_light_fraction * n_face)})
    return out


def panorama_warnings(prep) -> list[str]:
    """What is wrong with a whole panorama for labelling: stray (negative / non-finite) pixels,
    all black, saturated (half or more of its pixels at the maximum), or clipped at the half-float
    maximum. Judged on the panorama, not per face: a face mostly covered by one even light (a
    rendered emitter has one exact value) is not saturation."""
    out = list(prep.stray.messages())
    s = prep.scalar
    valid = prep.valid
    vals = s if valid is None else s[valid]
    if vals.size == 0:
        return out + ["no finite pixel: nothing can be labelled"]
    peak = float(vals.max())
    if peak <= 0:
        out.append("the panorama is all black (no value above 0): no lights, ambient 0")
    else:
        frac = float(np.count_nonzero(vals == np.float32(peak))) / vals.size
        if frac >= 0.5:
            out.append(f"the panorama looks saturated: {100 * frac:.1f} % of its pixels share the maximum "
                       f"{peak:g}; its light and ambient labels are unreliable")
        elif peak == np.float32(HALF_MAX):
            out.append(f"{100 * frac:.2f} % of the panorama's pixels sit at the half-float maximum {peak:g}: "
                       f"clipped; lights there are stronger than their labels")
    return out


#: overlay.png is at most this wide (an 8K panorama's overlay is reduced by an integer factor).
OVERLAY_MAX_WIDTH = 2048


def _overlay_reduced(rgb: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rgb, mask) at the overlay's size: reduced by an integer factor to at most
    OVERLAY_MAX_WIDTH wide (rgb by area, mask by sampling); the inputs themselves when they fit.
    _overlay of the reduced pair is _overlay of the full one (it reduces nothing further), so
    label_home reduces on its own thread and lets the writer thread hold 8 MB, not the 400 MB
    panorama."""
    step = max(1, mask.shape[1] // OVERLAY_MAX_WIDTH)  # a picture to look at, not data
    if step == 1:
        return rgb, mask
    mask = np.ascontiguousarray(mask[step // 2::step, step // 2::step])
    return cv2.resize(rgb, (mask.shape[1], mask.shape[0]), interpolation=cv2.INTER_AREA), mask


def _overlay(rgb: np.ndarray, mask: np.ndarray, white: float) -> np.ndarray:
    """A picture to eyeball a segmentation: tone-mapped panorama blended with a colour per
    index (BGR uint8, as cv2 writes), at most OVERLAY_MAX_WIDTH wide."""
    from .model_inputs import tone_map

    rgb, mask = _overlay_reduced(rgb, mask)
    base = tone_map(rgb, white)[..., ::-1].astype(np.float32)
    rng = np.random.default_rng(7)
    ids = np.flatnonzero(np.bincount(mask.ravel()))  # np.unique's values (>= 0), without its sort
    pal = {int(i): rng.integers(40, 255, 3) for i in ids}
    pal[sg.FLOOR] = np.array([60, 160, 60])
    pal[sg.CEILING] = np.array([200, 120, 40])
    pal[sg.UNKNOWN] = np.array([0, 0, 0])
    lut = np.zeros((int(ids.max()) + 1 if ids.size else 1, 3), np.float32)  # one look-up, not a pass per index
    for i, c in pal.items():
        if i < len(lut):
            lut[i] = c
    col = lut[mask]
    out = 0.55 * base + 0.45 * col
    edges = np.zeros(mask.shape, bool)
    edges[:, 1:] |= mask[:, 1:] != mask[:, :-1]
    edges[1:] |= mask[1:] != mask[:-1]
    out[edges] = 255
    return np.clip(out, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------- per home
def depth_invalid(depth: np.ndarray) -> int:
    """How many depth pixels carry no measurement (NaN, 0 or negative; inf is "no hit")."""
    return int(depth.size - np.count_nonzero(depth > 0))


def _looks_like_float_ldr(prep, th) -> bool:
    """An absolute profile whose light_min the panorama's values cannot reach by orders of
    magnitude, with every value at most 1: display-referred [0, 1] input, not HDR."""
    if th.relative:
        return False
    vals = prep.scalar if prep.valid is None else prep.scalar[prep.valid]
    return bool(vals.size and float(vals.max()) <= 1.0 < th.light_min)


def _with_label_resources(fn):
    """label_home's EXR decoding on label_threads() threads and glibc's freed memory kept
    (_freed_memory_kept) around the call; both put back after."""
    import functools

    @functools.wraps(fn)
    def run(*args, **kwargs):
        threads = label_threads()
        before = hdrio.set_decode_threads(threads if threads > 1 else 0)
        try:
            with _freed_memory_kept():
                return fn(*args, **kwargs)
        finally:
            hdrio.set_decode_threads(before)
    return run


@_with_label_resources
def label_home(dataset: str, home_id: str, out: str, write_masks: bool = True,
               panorama_threads: int = 1, background: bool | None = None) -> dict:
    """Label one home (module doc, steps 1-4); writes out/homes/<home>/labels.json and the
    masks; returns that JSON. Problems are recorded in it, never raised for bad data. EXRs decode
    on label_threads() threads; `panorama_threads` > 1 labels that many of a room's panoramas
    side by side. One at a time is the default: on the 2-core VM two at once cost 1.6 CPU-s more
    per 8K panorama (twice the memory, whose first touch the kernel pays for) and were slower at
    load 3 (docs/labeling.md). `background` (default: label_threads() > 1, a second core):
    the next RGB panorama decoded and prepared, each panorama's emitters detected and its files
    written on background threads while the labelling goes on (_PanoramaIO). The result does not depend on any of these."""
    threads = max(1, int(panorama_threads))
    if background is None:
        background = label_threads() > 1
    root = Path(dataset)
    hdir = root / schema.HOMES_DIR / home_id
    odir = Path(out) / "homes" / home_id
    meta = schema.load_dataset_meta(root)
    th = meta.thresholds
    try:
        home, problems = fp.load_plan(hdir)
    except CuboidmapsError as e:  # a broken home.json: reported, and the other homes go on
        result = {"format_version": LABELS_FORMAT_VERSION, "home": home_id, "rooms": {}, "alignment": {},
                  "panoramas": {}, "problems": [p.to_json() for p in e.problems]}
        schema.write_json(odir / HOME_LABELS, result)
        return result
    # Pixels are read when they are used and dropped after: a home of many 8K panoramas must
    # not hold them all (0.5 GB each). Depth is read twice, once for the floor's fusion (kept
    # strided only inside fuse_floor) and once for its room.
    views = {}
    for ref in home.panoramas:
        pd = hdir / schema.PANOS_DIR / ref.id
        try:
            if not (pd / schema.DEPTH_EXR).exists():
                raise CuboidmapsError(pd / schema.DEPTH_EXR, "", "panorama has no depth: it cannot be segmented "
                                                                 "or lifted; left out")
            views[ref.id] = (ref, pd, schema.load_pose(pd))
        except CuboidmapsError as e:
            problems.extend(e.problems)
    rooms_out = {}
    alignments = {}
    pano_info: dict[str, dict] = {}
    cache, unreadable = _DepthCache(), set()
    # the order _label_pano reads the RGB panoramas in (floors, rooms, panoramas), to read ahead
    order = [(v[0].id, v[1] / schema.RGB_EXR, f"homes/{home.id}/panos/{v[0].id}/rgb.exr")
             for floor in home.floors for room in floor.rooms for v in views.values() if v[0].room == room.id]
    io = _PanoramaIO(order, background)
    try:
        _label_floors(home, hdir, views, th, meta, odir, write_masks, problems, rooms_out, alignments, pano_info,
                      cache, unreadable, threads, io)
        io.flush()  # every panorama's files are written (or their error raised) before labels.json
    finally:
        io.close()
    result = {"format_version": LABELS_FORMAT_VERSION, "home": home_id, "rooms": rooms_out,
              "alignment": alignments, "panoramas": dict(sorted(pano_info.items())),
              "problems": [p.to_json() for p in problems]}
    schema.write_json(odir / HOME_LABELS, result)
    return result


def _label_floors(home, hdir, views, th, meta, odir, write_masks, problems, rooms_out, alignments, pano_info,
                  cache, unreadable, threads, io) -> None:
    """label_home's floors (module doc, steps 1-4), into rooms_out, alignments, pano_info and
    problems."""
    for floor in home.floors:
        fviews = [v for v in views.values() if v[0].floor == floor.id]
        try:
            if not fviews:
                raise CuboidmapsError(hdir / schema.HOME_JSON, f"floors[{floor.id}]", "no panorama with depth on this floor")
            rec = fp.fuse_floor(_fusion_depths(fviews, cache, problems, unreadable), floor, stride=None)
            al = fp.align_floorplan(rec, floor, path=str(hdir / schema.HOME_JSON)).to_json()
            # the plan moved onto the scan (when the correction is worth applying): what the
            # rooms are segmented with, and what the pairs stage reads back from labels.json
            floor = fp.corrected_home(replace(home, floors=(floor,)), {floor.id: al}).floors[0]
            alignments[floor.id] = {**al, "floorplan_iou": round(fp.floorplan_iou(rec, floor), 6)}
            del rec
        except CuboidmapsError as e:
            problems.extend(e.problems)
            continue
        fhome = replace(home, floors=(floor,))
        for room in floor.rooms:
            rviews = [v for v in views.values() if v[0].room == room.id and v[0].id not in unreadable]
            rooms_out[room.id] = _label_room(fhome, room, rviews, th, meta, odir, write_masks, problems, pano_info,
                                             cache, threads, io)


def _read_prepared(path: Path, where: str) -> tuple[np.ndarray, lt.Prepared]:
    """(rgb (H, W, 3) float32 as read, non-finite allowed; lights.prepare of it for detection,
    `where` naming it in messages)."""
    rgb = hdrio.read_rgb(path, allow_nonfinite=True)
    return rgb, lt.prepare(rgb, path=where)


class _PanoramaIO:
    """label_home's RGB reads and per-panorama file writes, on two background threads where
    `background` (a second core), else in place. Why: on the 2-core VM labelling is one thread
    of numpy for most of a panorama, while the RGB decode and its preparation for detection
    (lights.prepare; 1.6 + 0.4 CPU-s per 8K panorama on one core) and the mask / overlay PNGs
    (0.6 CPU-s) need nothing from it; OpenEXR's decoder, cv2's transforms and its encoder release
    the GIL, so they run on the other core meanwhile.

    Reads: `order` [(panorama id, rgb.exr path, name in messages)] is the order label_home asks
    for them; the first one is decoded from the start (beside the depth reads and the floor's
    fusion), the next one once the labelling releases the one before (`released`: its pixels are
    no longer used). Not earlier: a second 8K panorama alive at once is 0.5 GB more memory, whose
    first touch the kernel pays for (docs/labeling.md), while a decode into the pages just freed
    costs none of that. A panorama asked for out of order (a floor that does not align, two
    panorama threads), or one whose read ahead was dropped, is read in place. A read's error is
    raised by read_rgb, as reading in place would. `beside` runs other work on the reader thread.
    Writes: write(fn) runs fn on the writer thread, in order; at most WRITES_QUEUED wait (write
    waits for older ones, raising their error); flush() waits for all and raises the first error.
    The bytes written and read are the same either way."""

    def __init__(self, order: list[tuple[str, Path, str]], background: bool):
        self.order = list(order)
        self.index = {k: i for i, (k, *_) in enumerate(self.order)}
        self.pending: dict[str, tuple[Path, object]] = {}
        self.taken: set[str] = set()
        self.writes: list = []
        self.lock = threading.Lock()
        self.reader = self.writer = None
        if background:
            from concurrent.futures import ThreadPoolExecutor

            self.reader = ThreadPoolExecutor(1, thread_name_prefix="label-read")
            self.writer = ThreadPoolExecutor(1, thread_name_prefix="label-write")
            with self.lock:
                self._ahead(0)

    def _ahead(self, i: int) -> None:
        """Start decoding order[i] (lock held)."""
        if i < len(self.order):
            key, path, where = self.order[i]
            if key not in self.pending and key not in self.taken:
                self.pending[key] = ((path, where), self.reader.submit(_read_prepared, path, where))

    def read_rgb(self, key: str, path: Path, where: str) -> tuple[np.ndarray, lt.Prepared]:
        """_read_prepared(path, where) of panorama `key`."""
        if self.reader is None:
            return _read_prepared(path, where)
        with self.lock:
            self.taken.add(key)
            got = self.pending.pop(key, None)
            i = self.index.get(key)
            if i is not None:
                for k in [k for k in self.pending if self.index[k] < i]:  # passed over: dropped
                    self.pending.pop(k)[1].cancel()
        if got is None or got[0] != (path, where):
            if got is not None:
                got[1].cancel()  # read ahead for another path: dropped
            return _read_prepared(path, where)
        return got[1].result()

    def beside(self, fn):
        """Run fn() on the reader thread (in place without one); returns a call that gives its
        result (or raises its error). For work that reads what the labelling reads and writes
        nothing it shares (the emitters of a panorama, while its faces are detected)."""
        if self.reader is None:
            got = fn()
            return lambda: got
        return self.reader.submit(fn).result

    def released(self, key: str) -> None:
        """Panorama `key`'s pixels are no longer used: start decoding the one after it."""
        if self.reader is None or key not in self.index:
            return
        with self.lock:
            self._ahead(self.index[key] + 1)

    #: writes queued at most (a panorama's mask and overlay): write() waits for older ones
    WRITES_QUEUED = 2

    def write(self, fn) -> None:
        if self.writer is None:
            fn()
            return
        with self.lock:
            self.writes.append(self.writer.submit(fn))
            older, self.writes = self.writes[:-self.WRITES_QUEUED], self.writes[-self.WRITES_QUEUED:]
        for f in older:
            f.result()

    def flush(self) -> None:
        with self.lock:
            earlier, self.writes = self.writes, []
        for f in earlier:
            f.result()

    def close(self) -> None:
        """Drop what was read ahead and not asked for; wait for both threads to stop."""
        if self.reader is None:
            return
        with self.lock:
            for _, f in self.pending.values():
                f.cancel()
            self.pending.clear()
        self.reader.shutdown(wait=True)
        self.writer.shutdown(wait=True)


#: glibc's mallopt parameters (malloc.h) and the defaults they are put back to.
_M_TRIM_THRESHOLD, _M_MMAP_MAX, _M_ARENA_MAX = -1, -4, -8
_DEFAULT_TRIM_THRESHOLD, _DEFAULT_MMAP_MAX, _DEFAULT_ARENA_MAX = 128 * 1024, 65536, 0


@contextmanager
def _freed_memory_kept():
    """While labelling a home, memory the process frees stays in it for the next array (glibc:
    no mmap for big blocks, no trimming, the panorama threads on the main heap), and goes back
    to the system after.

    Why: an 8K panorama's arrays (0.03-0.4 GB each) are freed and allocated again per panorama
    and step; glibc serves each one with a fresh mmap, whose pages the kernel zeroes on first
    touch, and on the shared VM that zeroing took a third of labelling's CPU (sys time, 4.6 of
    14 s for the bench home; `perf`: clear_page_erms). Kept, they are reused: no fault, no
    zeroing. The peak stays about the peak (bench home: 1.42 GB before the speed-ups, 1.37
    after). A no-op where the C library is not glibc."""
    libc = _glibc()
    if libc is None:
        yield
        return
    libc.mallopt(_M_MMAP_MAX, 0)
    libc.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1)
    libc.mallopt(_M_ARENA_MAX, 1)  # threads started from now on share the main heap
    try:
        yield
    finally:
        libc.mallopt(_M_MMAP_MAX, _DEFAULT_MMAP_MAX)
        libc.mallopt(_M_TRIM_THRESHOLD, _DEFAULT_TRIM_THRESHOLD)
        libc.mallopt(_M_ARENA_MAX, _DEFAULT_ARENA_MAX)
        libc.malloc_trim(0)


def _glibc():
    """The process's C library when it is glibc (mallopt, malloc_trim), else None."""
    import ctypes
    import platform

    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        libc.malloc_trim.argtypes = (ctypes.c_size_t,)
        return libc
    except (OSError, AttributeError):
        return None


class _DepthCache:
    """Depth panoramas read for the floor's fusion, kept for their room while they fit in
    BUDGET bytes (a few 8K panoramas: reading one again costs more than labelling's other steps
    on it); beyond that they are read again."""

    BUDGET = 1 << 30

    def __init__(self):
        self.kept: dict[str, np.ndarray] = {}

    def read(self, pano_id: str, pano_dir: Path) -> np.ndarray:
        if pano_id in self.kept:
            return self.kept[pano_id]
        depth = hdrio.read_depth(pano_dir / schema.DEPTH_EXR, allow_nonfinite=True)
        if sum(d.nbytes for d in self.kept.values()) + depth.nbytes <= self.BUDGET:
            self.kept[pano_id] = depth
        return depth

    def take(self, pano_id: str, pano_dir: Path) -> np.ndarray:
        """The depth, dropped from the cache (each room reads its panoramas once)."""
        if pano_id in self.kept:
            return self.kept.pop(pano_id)
        return hdrio.read_depth(pano_dir / schema.DEPTH_EXR, allow_nonfinite=True)


def _fusion_depths(fviews, cache: _DepthCache, problems: list, unreadable: set):
    """(depth, pose) of a floor's panoramas for fuse_floor, one at a time; one whose depth does
    not read is reported (once), left out here and in its room."""
    for ref, pd, pose in fviews:
        try:
            yield cache.read(ref.id, pd), pose
        except CuboidmapsError as e:
            problems.extend(e.problems)
            unreadable.add(ref.id)


def _room_depths(rviews, problems, cache: _DepthCache) -> list[tuple]:
    """[(ref, pano dir, pose, depth)] of a room's panoramas whose depth reads; an invalid-depth
    count is reported once per panorama."""
    out = []
    for ref, pd, pose in rviews:
        try:
            depth = cache.take(ref.id, pd)
        except CuboidmapsError as e:
            problems.extend(e.problems)
            continue
        bad = depth_invalid(depth)
        if bad:
            problems.append(Problem(str(pd / schema.DEPTH_EXR), "depth",
                                    f"{bad} pixels ({100 * bad / depth.size:.2f} %) are NaN, 0 or negative: "
                                    f"invalid (no face, never seen through)"))
        out.append((ref, pd, pose, depth))
    return out


def label_threads() -> int:
    """Threads label_home decodes EXRs on: CUBOIDMAPS_THREADS where a job runner set it
    (the executor's children: one per job, several jobs side by side), else the cores this
    process may run on (its CPU affinity: `taskset -c 0` gives 1)."""
    env = os.environ.get("CUBOIDMAPS_THREADS")
    if env:
        return max(1, int(env))
    return max(1, len(os.sched_getaffinity(0)))


def _map_in_order(fn, n: int, threads: int):
    """fn(0) .. fn(n - 1), results in that order, on up to `threads` threads (numpy, OpenCV and
    OpenEXR's decoding release the GIL over whole arrays, so a second panorama's work runs on the
    second core); serial for one thread or one item."""
    if threads <= 1 or n <= 1:
        return [fn(i) for i in range(n)]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(threads, n), thread_name_prefix="label-pano") as pool:
        return list(pool.map(fn, range(n)))


def _label_pano(home, room, cuboid, heights, ref, pd, pose, depth, th, odir, write_masks, io) -> dict | None:
    """One panorama of a room (module doc, steps 2 and 4): its problems, and unless its RGB does
    not read, pano_info's entry and per face (pano id, pixels, Detection, pose, emitters on the
    face). Its RGB comes from `io` (_PanoramaIO: decoded ahead where it runs in the background)
    and its files go to io's writer. Touches nothing else shared: panoramas of a room run side by
    side (_map_in_order)."""
    problems: list[Problem] = []
    where = f"homes/{home.id}/panos/{ref.id}/rgb.exr"
    # segmented before the RGB is asked for: a decode in the background finishes meanwhile
    seg = sg.segment_panorama(home, room.id, depth, pose, heights=heights, model_distance=False)
    n_invalid = depth_invalid(depth)
    depth_shape = depth.shape
    del depth
    try:
        rgb, prep = io.read_rgb(ref.id, pd / schema.RGB_EXR, where)
        if rgb.shape[:2] != depth_shape:
            raise CuboidmapsError(pd / schema.DEPTH_EXR, "size", f"depth {depth_shape} differs from rgb {rgb.shape[:2]}")
    except CuboidmapsError as e:
        problems.extend(e.problems)
        return {"problems": problems, "used": False}
    seg_mask, legend = seg.mask, seg.legend
    if write_masks:
        pdir = odir / "panos" / ref.id
        names = cb.edge_faces(room, cuboid)
        legend_json = {"legend": legend, "faces": {
            name: [e["index"] for e in legend if e["kind"] == "wall" and names[e["edge"]] == name]
            for name in cb.WALL_FACES}}

        def write_mask():  # written while the lights are detected
            pdir.mkdir(parents=True, exist_ok=True)
            _write_png(pdir / "mask.png", seg_mask.view(np.uint16), level=1)  # values >= 0: the same bytes
            schema.write_json(pdir / "legend.json", legend_json)
        io.write(write_mask)
    masks = face_masks(seg, room, cuboid)
    pth = th
    if _looks_like_float_ldr(prep, th):
        pth = lt.RELATIVE_THRESHOLDS
        problems.append(Problem(where, "RGB", f"every value is at most 1 while the profile's light_min is "
                                              f"{th.light_min:g}: display-referred (LDR) input, not HDR; "
                                              f"labelled with the relative profile (set dataset.json "
                                              f"thresholds to it to silence this)"))
    # the emitters on the reader's thread (idle until this panorama is released), beside the faces
    emitters = io.beside(lambda: lt.detect_emitters(prep, no_emitter_mask=masks["floor"]))  # none on the floor
    dets = lt.detect_faces(prep, masks, pth)
    emitters = emitters()
    for msg in panorama_warnings(prep):
        problems.append(Problem(where, "RGB", msg))
    if write_masks:
        small_rgb, small_mask = _overlay_reduced(rgb, seg_mask)  # the writer holds these, not the panorama
    del prep, rgb
    io.released(ref.id)  # its pixels are free: the next panorama's decode can reuse them
    used = next((d.thresholds for d in dets.values() if d.thresholds is not None), None)
    info = {"room": room.id, "profile": pth.name,
            "light_min": None if used is None else round(float(used.light_min), 6),
            "invalid_depth_pixels": n_invalid}
    per_face = {}
    for f in FACES:
        n = int(np.count_nonzero(masks[f]))
        on_face = face_emitters(emitters, masks[f], cuboid, f, pose, th, n_face=n) if n else []
        per_face[f] = (ref.id, n, dets[f], pose, on_face)
    del masks
    if write_masks:
        white = used.light_min if used else th.light_min
        io.write(lambda: _write_png(pdir / "overlay.png", _overlay(small_rgb, small_mask, white)))
    return {"problems": problems, "used": True, "info": info, "per_face": per_face}


def _label_room(home, room, rviews, th, meta, odir, write_masks, problems, pano_info, cache, threads, io) -> dict:
    depths = _room_depths(rviews, problems, cache)
    cuboid = cb.room_cuboid(room, [(v[3], v[2]) for v in depths]) if depths else cb.plan_cuboid(room)
    heights = (cuboid.floor_z, cuboid.floor_z + cuboid.height)  # measured where depth saw them
    per_face = {f: [] for f in FACES}  # [(pano id, pixels, Detection, pose, emitters on the face)]
    used_panos = []
    slots = depths
    del depths

    def one(i):
        ref, pd, pose, depth = slots[i]
        slots[i] = None  # each panorama's pixels are dropped once it is labelled
        return _label_pano(home, room, cuboid, heights, ref, pd, pose, depth, th, odir, write_masks, io)

    # results in panorama order whatever the threads: the same labels and problems, byte for byte
    for (ref, *_), got in zip(list(slots), _map_in_order(one, len(slots), threads)):
        problems.extend(got["problems"])
        if not got["used"]:
            continue
        used_panos.append(ref.id)
        pano_info[ref.id] = got["info"]
        for f in FACES:
            per_face[f].append(got["per_face"][f])
    faces = {}
    for f in FACES:
        entries = [e for e in per_face[f] if e[1] > 0]
        if not entries:
            faces[f] = {"pixels": 0, "ambient": None, "light": None, "source_pano": None}
            if rviews:
                problems.append(Problem(f"homes/{home.id}", f"rooms[{room.id}].{f}",
                                        "no panorama of the room sees this face: ambient undefined"))
            continue
        amb_w = [(e[2].ambient.rgb, e[2].ambient.pixels) for e in entries if e[2].ambient is not None]
        ambient = None
        if amb_w:
            wsum = sum(n for _, n in amb_w)
            rgbm = np.sum([np.asarray(c) * n for c, n in amb_w], axis=0) / wsum
            ambient = {"rgb": [float(x) for x in rgbm], "scalar": float(rgbm @ lt.LUMINANCE_WEIGHTS), "pixels": int(wsum)}
        best = max(entries, key=lambda e: (e[1], e[0]))
        light = None
        if f in LIT_FACES:
            light = _fused_light(f, entries, cuboid)
        faces[f] = {"pixels": int(sum(e[1] for e in entries)), "ambient": ambient, "light": light,
                    "source_pano": best[0], "emitters": best[4]}
    if not rviews:
        problems.append(Problem(f"homes/{home.id}", f"rooms[{room.id}]", "room has no panoramas: only its plan "
                                                                        "cuboid is known, no face is labelled"))
    return {"cuboid": cuboid.to_json(), "kind": room.kind, "panoramas": used_panos, "faces": faces}


def _fused_light(face: str, entries, cuboid: cb.RoomCuboid) -> dict:
    """A lit face's light label over every panorama of the room that sees it (fuse_face_lights):
    present, count, strength (pixel-weighted mean RGB of the chosen lights and its luminance),
    geometry on the face plane (boxes_geometry), the panoramas the lights were measured on, and
    size_pct_pixels: the thesis's pixel reading on the panorama with the most light pixels."""
    per_pano = [(e[0], light_boxes(e[2], cuboid, face, e[3])) for e in entries]
    chosen = fuse_face_lights(per_pano)
    if not chosen:
        return {"present": False, "count": 0}
    n = np.array([c["pixels"] for c in chosen], dtype=np.float64)
    rgb = np.array([c["rgb"] for c in chosen]).T @ (n / n.sum())
    sc = float(np.array([c["scalar"] for c in chosen]) @ (n / n.sum()))
    top = max(entries, key=lambda e: (sum(li.pixels for li in e[2].lights), e[0]))
    _, _, _, eu, ev = cuboid.face_frame(face)
    return {"present": True, "count": len(chosen), "strength": [round(float(v), 4) for v in rgb],
            "strength_scalar": round(sc, 4), "size_pct_pixels": lt.face_summary(top[2]).get("size_pct"),
            **boxes_geometry(chosen, eu, ev), "panoramas": sorted({c["pano"] for c in chosen})}


def _write_png(path: Path, img: np.ndarray, level: int = 3) -> None:
    """PNG at zlib `level` (1 for the full-size masks: an 8K mask at the default 3 takes seconds
    longer and saves little on a few flat regions)."""
    with durable.atomic_path(path, suffix=".png") as tmp:  # fsynced, renamed; removed on failure
        if not cv2.imwrite(str(tmp), img, [cv2.IMWRITE_PNG_COMPRESSION, int(level)]):
            raise CuboidmapsError(path, "", "could not be written")


# ---------------------------------------------------------------- the dataset
def inputs_digest(dataset: Path, home_id: str) -> str:
    """sha1 over what labelling a home reads: dataset.json, home.json and pose.json contents,
    and each EXR's size and modification time (hashing gigabytes of pixels to detect an edit
    would cost more than labelling them)."""
    import hashlib

    h = hashlib.sha1(LABELS_CODE_VERSION.encode())
    hdir = dataset / schema.HOMES_DIR / home_id
    for p in [dataset / schema.DATASET_JSON, hdir / schema.HOME_JSON]:
        h.update(p.read_bytes() if p.exists() else b"-")
    pano_root = hdir / schema.PANOS_DIR
    for pd in sorted(pano_root.iterdir()) if pano_root.is_dir() else []:
        for name in (schema.POSE_JSON, schema.RGB_EXR, schema.DEPTH_EXR):
            f = pd / name
            h.update(f"{pd.name}/{name}".encode())
            if not f.exists():
                h.update(b"-")
            elif name.endswith(".json"):
                h.update(f.read_bytes())
            else:
                st = f.stat()
                h.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()


#: Bump when labelling changes what it writes, so finished homes are redone.
LABELS_CODE_VERSION = "labels-4"


def viewpoints(home: schema.Home, room_id: str, cuboid: cb.RoomCuboid):
    """[(passageway id or None, other room or None, forward xy (2,))]: looking into the room
    through each of its passageways (forward = the normal of the wall the passageway is on,
    pointing into the room: the outward normal of that polygon edge, reversed), and one view in
    the cuboid's own frame (forward = local +x) for every room. A passageway on none of the
    room's edges (load_plan drops those) has no viewpoint."""
    out = []
    room = home.rooms()[room_id]
    normals = geometry.polygon_outward_normals(room.vertices)
    for floor in home.floors:
        for p in floor.passageways:
            if room_id not in p.rooms:
                continue
            found = schema.wall_edge(p.segment, room, p.thickness)
            if found is None:
                continue
            other = p.rooms[0] if p.rooms[1] == room_id else p.rooms[1]
            out.append((p.id, other, -normals[found[0]]))
    out.append((None, None, np.array([math.cos(cuboid.yaw), math.sin(cuboid.yaw)])))
    return out


def training_values(home_labels: list[dict]) -> dict:
    """{bin parameter: values} over the given homes' labels (bins.search_bins' input)."""
    vals = {"ambient": [], "light_strength": [], "wall_light_size": [], "ceiling_light_size": [],
            "cuboid_dimension": []}
    for hl in home_labels:
        for room in hl["rooms"].values():
            c = room["cuboid"]
            vals["cuboid_dimension"].append((c["width"], c["depth"], c["height"]))
            for f, fv in room["faces"].items():
                if fv["ambient"] is not None:
                    vals["ambient"].append(fv["ambient"]["scalar"])
                li = fv.get("light")
                if li and li["present"]:
                    vals["light_strength"].append(li["strength_scalar"])
                    if "size_pct" in li:
                        vals["ceiling_light_size" if f == "ceiling" else "wall_light_size"].append(li["size_pct"])
    return {k: np.asarray(v, dtype=np.float64) for k, v in vals.items()}


def labelled_plan(home_dir, home_labels: dict) -> tuple[schema.Home, list[Problem]]:
    """(home, problems): the plan a home was labelled with: home.json as load_plan reads it (bad
    openings dropped, one problem each), each floor moved by the alignment correction
    labels.json records as applied."""
    home, problems = fp.load_plan(home_dir)
    return fp.corrected_home(home, home_labels.get("alignment") or {}), problems


def label_rows(home_id: str, hl: dict, home: schema.Home, split: str, bins) -> list[dict]:
    """One row per room and viewpoint (module doc): continuous values and classes."""
    rows = []
    for room_id, room in sorted(hl["rooms"].items()):
        c = room["cuboid"]
        cuboid = cb.RoomCuboid.from_json(c, room_id)
        size_cls = bins["cuboid_dimension"].classify((c["width"], c["depth"], c["height"])) \
            if "cuboid_dimension" in bins.parameters else None
        for pid, other, fwd in viewpoints(home, room_id, cuboid):
            vf = cb.viewer_faces(cuboid, fwd)
            row = {"home": home_id, "split": split, "room": room_id, "kind": room["kind"],
                   "viewpoint": pid, "from_room": other, "forward_x": float(fwd[0]), "forward_y": float(fwd[1]),
                   "centre_x": c["centre"][0], "centre_y": c["centre"][1], "yaw": c["yaw"], "floor_z": c["floor_z"],
                   "width": c["width"], "depth": c["depth"], "height": c["height"],
                   "height_source": c["height_source"], "size_class": size_cls,
                   "panoramas": len(room["panoramas"])}
            for name in VIEW_FACES:
                face = vf[name]
                fv = room["faces"][face]
                amb = fv["ambient"]
                row[f"{name}_face"] = face
                row[f"{name}_pixels"] = fv["pixels"]
                row[f"{name}_ambient"] = None if amb is None else amb["scalar"]
                for k, ch in enumerate("rgb"):
                    row[f"{name}_ambient_{ch}"] = None if amb is None else amb["rgb"][k]
                row[f"{name}_ambient_class"] = bins["ambient"].classify(row[f"{name}_ambient"]) \
                    if "ambient" in bins.parameters else None
                if name == "floor":
                    continue
                li = fv["light"]
                present = bool(li and li["present"])
                row[f"{name}_light"] = None if li is None else present
                row[f"{name}_light_count"] = 0 if li is None else li["count"]
                strength = li["strength_scalar"] if present else None
                row[f"{name}_light_strength"] = strength
                for k, ch in enumerate("rgb"):
                    row[f"{name}_light_strength_{ch}"] = li["strength"][k] if present else None
                size = li.get("size_pct") if present else None
                row[f"{name}_light_size_pct"] = size
                pos = li.get("position") if present else None
                row[f"{name}_light_u"] = None if pos is None else pos[0]
                row[f"{name}_light_v"] = None if pos is None else pos[1]
                row[f"{name}_light_aspect"] = li.get("aspect") if present else None
                row[f"{name}_light_strength_class"] = bins["light_strength"].classify(strength) \
                    if present and "light_strength" in bins.parameters else None
                sname = "ceiling_light_size" if name == "ceiling" else "wall_light_size"
                row[f"{name}_light_size_class"] = bins[sname].classify(size) \
                    if present and size is not None and sname in bins.parameters else None
            rows.append(row)
    return rows
