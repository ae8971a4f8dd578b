"""`cuboidmaps pair DATASET [--labels DIR] [--out DIR] [--check] [--json]`: the pairs stage.

Reads the dataset (depth, poses, home.json) and the labels stage's output (labels.json per home,
labels.parquet, split.json): finds every pair (pairs.py), cuts each pair's model input
(model_inputs.py), decides Easy / Hard, and writes (default out: DATASET/derived/pairs):
    pairs.parquet          one row per pair: ids, tests, the passageway's box in the source,
                           the view (yaw, pitch, fov), the anchor, Easy/Hard, the split, and the
                           destination cuboid's labels in viewer-relative face names (the labels
                           row of the destination room seen through this passageway)
    crops/H/S__P__R.png    the LDR input (tone-mapped, docs/labels.md); .exr beside it: HDR
    contact_sheet.png      every crop (up to 64) with its ids and Easy/Hard, to eyeball them
    homes/H/pairs.json     the home's rows and problems with the digest of what they came from:
                           a rerun skips a home whose digest (inputs, labels, crop size) holds
    report.json            counts, problems and, with --check, the scores against the truth
Easy when a light of the destination room is visible in the input (thesis §4: "a light source
is visible in the input image"), by the light's own pixels: either a labelled light (each light's
and emitter's box on its face, sampled every 5 cm over the whole box) has points inside the crop
that face the camera, that the source depth reaches within a tolerance thinner than a wall, and
whose source pixel is at least twice its face's ambient level (is_easy); or, for lights the
labels do not hold, a pixel of the crop at or above labelling's light threshold lies, by its
depth, on the destination room's walls or ceiling, away from its windows, in a bright region
that does not reach the floor (unlabelled_light_visible). Hard otherwise. The crops' white point
is `crop_white` (what labelling used as the light threshold, whatever the profile).
"""
from __future__ import annotations

import errno
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
import pandas as pd
from matplotlib.path import Path as MplPath
from tqdm import tqdm

from cuboidmaps import durable
from cuboidmaps import conventions as cv
from cuboidmaps import geometry, hdrio, schema
from cuboidmaps.errors import CuboidmapsError, Problem, UsageError

from . import cuboids as cb
from . import label as lb
from . import label_stage
from . import model_inputs as mi
from . import splits
from .lights import LUMINANCE_WEIGHTS, seam_union
from .pairs import PanoView, find_pairs

DEFAULT_OUT = Path("derived") / "pairs"
PAIRS_PARQUET = "pairs.parquet"


#: A light box within this distance (metres, on its face) of one of the room's windows is daylight
#: (the sky through the pane, the sun on its sill and reveal), not a fixture: Easy leaves it out.
WINDOW_MARGIN_M = 0.3


#: A wall box reaching this close to the floor (metres) is the sun or a reflection spilling up
#: from the floor, not a fixture (no fixture stands on the floor in the wall's plane).
WALL_FOOT_M = 0.05


def window_rects(home: schema.Home, room_id: str, cuboid: cb.RoomCuboid) -> dict[str, list]:
    """{wall face: [(u0, v0, u1, v1)]} of the room's windows in face coordinates (metres, as the
    labels' boxes_m), from the plan: each window's wall edge gives its cuboid face."""
    room = home.rooms()[room_id]
    names = cb.edge_faces(room, cuboid)
    out: dict[str, list] = {}
    for floor in home.floors:
        for w in floor.windows:
            found = schema.wall_edge(w.segment, room, w.thickness) if w.room == room_id else None
            if found is None:
                continue
            face = names[found[0]]
            origin, u, v, _, _ = cuboid.face_frame(face)
            us = [float((np.array([x, y, 0.0]) - origin) @ u) for x, y in w.segment]
            out.setdefault(face, []).append((min(us), w.sill_z - cuboid.floor_z, max(us), w.head_z - cuboid.floor_z))
    return out


def _near_window(box, rects) -> bool:
    m = WINDOW_MARGIN_M
    return any(box[0] < r[2] + m and box[2] > r[0] - m and box[1] < r[3] + m and box[3] > r[1] - m for r in rects)


#: Sample spacing (metres, at most) over a light's box: a grid of cells covering the whole box,
#: one point at each cell's centre, so a crop that shows only the edge of a large panel still
#: holds some of its points (a 3x3 grid at 20-80 % of the box left a panel's outer fifth
#: unsampled: issue 14's true Easy pairs whose crop showed 50 to 300 pixels of a panel).
LIGHT_SAMPLE_SPACING_M = 0.05


class LightSamples(NamedTuple):
    """Points on a room's labelled lights (light_points): points (N, 3) world metres, normals
    (N, 3) unit (the way each light faces), areas (N,) m^2 of face each point stands for, and
    ambient (N,): the ambient level of the point's face (labels' ambient scalar, HDR units; 0
    where the labels have none)."""

    points: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    ambient: np.ndarray


def light_points(room_labels: dict, spacing_m: float = LIGHT_SAMPLE_SPACING_M, emitters: bool = True,
                 windows: dict | None = None) -> LightSamples:
    """World points on the room's labelled lights: on each light's box, the centres of a grid of
    cells at most `spacing_m` on a side covering the whole box, a hair in front of its face, with
    the unit normal each light faces along (into the room: a light shines from its face's inner
    side only), the face area each point stands for (the cells of a box sum to its area) and its
    face's ambient level. The lights: each lit face's fused lights (label.fuse_face_lights) and,
    with `emitters`, the emitters detected on its walls and ceiling (lights.detect_emitters: the
    small spots and lamps the thesis's 1.5 % rule leaves out of the label, which a crop still
    shows as lights). `windows` ({face: rects}, window_rects): boxes near a window are daylight
    and left out."""
    cuboid = cb.RoomCuboid.from_json(room_labels["cuboid"])
    pts, nrm, areas, amb = [], [], [], []
    for face, fv in sorted(room_labels["faces"].items()):
        li = fv.get("light") or {}
        boxes = list(li.get("boxes_m", [])) if li.get("present") else []
        if emitters and face != "floor":  # a bright floor is sun or a reflection, not a fixture
            boxes += [e["box_m"] for e in fv.get("emitters", [])]
        boxes = [bx for bx in boxes if not _near_window(bx, (windows or {}).get(face, ()))
                 and not (face.startswith("wall") and bx[1] <= WALL_FOOT_M)]
        if not boxes:
            continue
        origin, u, v, _, _ = cuboid.face_frame(face)
        # a wall's u x v points into the room; the ceiling faces down and the floor up
        inward = {"ceiling": np.array([0.0, 0.0, -1.0]), "floor": np.array([0.0, 0.0, 1.0])}.get(face, np.cross(u, v))
        level = float((fv.get("ambient") or {}).get("scalar") or 0.0)
        for u0, v0, u1, v1 in boxes:
            nu = max(1, math.ceil((u1 - u0) / spacing_m))
            nv = max(1, math.ceil((v1 - v0) / spacing_m))
            gu = u0 + (np.arange(nu) + 0.5) / nu * (u1 - u0)
            gv = v0 + (np.arange(nv) + 0.5) / nv * (v1 - v0)
            uu, vv = np.meshgrid(gu, gv, indexing="ij")
            pts.append(origin + np.outer(uu.ravel(), u) + np.outer(vv.ravel(), v) + 0.01 * inward)
            nrm.append(np.tile(inward, (nu * nv, 1)))
            areas.append(np.full(nu * nv, (u1 - u0) * (v1 - v0) / (nu * nv)))
            amb.append(np.full(nu * nv, level))
    if not pts:
        return LightSamples(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    return LightSamples(np.concatenate(pts), np.concatenate(nrm), np.concatenate(areas), np.concatenate(amb))


#: Easy/Hard's depth tolerance: a light point counts as reached when the source depth there is at
#: least its distance less EASY_TOL_ABS_M + EASY_TOL_REL x distance: 3.5 cm at 3 m, 6 cm at 8 m,
#: thinner than any interior wall (0.1 m and more), so a light behind a wall is never "seen".
EASY_TOL_ABS_M = 0.02
EASY_TOL_REL = 0.005


#: A labelled light's point counts as shown only where the source pixel it falls in is at least
#: this many times its face's ambient level (labels' ambient scalar): a pixel the fixture covers,
#: at least in part, not the face around it. A label box is wider than its fixture (the rim
#: pixels the detection grows into, half a pixel added on each side), so its border reaches
#: into crops that show no light at all (issue 14: three such true Hard pairs called Easy). The
#: light's own pixels, however dim a small spot's partly covered pixels are (4000 to 13000 over
#: a ceiling at 1000 to 3000 in the demo set), stand far above that; its glow on the face does not.
EASY_PIXEL_OVER_AMBIENT = 2.0


def is_easy(points: np.ndarray, src: PanoView, yaw: float, pitch: float, fov: float,
            normals: np.ndarray | None = None, areas: np.ndarray | None = None, *,
            rgb: np.ndarray | None = None, ambient: np.ndarray | None = None) -> bool:
    """Is a labelled light visible in the crop? Its points (N, 3) count where they are in the
    crop's field of view, face the source camera (their light's normal (N, 3) towards it: a lamp
    on the far side of the door wall shines away from the viewer), are not hidden (the source
    depth of their pixel reaches them within EASY_TOL_ABS_M + EASY_TOL_REL x distance; invalid
    depth never does) and, given the source panorama's `rgb` (H, W, 3) and each point's face
    `ambient` level (N,), show light there: the pixel's luminance is at least
    EASY_PIXEL_OVER_AMBIENT x the ambient (a point whose face has no ambient level, 0, is not
    gated). Without `areas` one such point is enough; with them (m^2 per point), the visible
    points' solid angle (area x cos / distance^2) must reach one source pixel's: a ceiling spot
    a tenth of a pixel across, seen through a door, is a glow in the crop, not a light."""
    if len(points) == 0:
        return False
    pose = src.pose
    cam = pose[:3, 3]
    to_cam = cam - points
    facing = np.ones(len(points), bool) if normals is None else np.sum(to_cam * normals, axis=1) > 0
    rel = cv.rotate(points - cam, pose[:3, :3].T)
    dist = np.linalg.norm(rel, axis=1)
    d = rel / dist[:, None]
    fwd, right, up = _basis(yaw, pitch)
    z = cv.dot3(d, fwd)
    t = math.tan(fov / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = cv.dot3(d, right) / z, cv.dot3(d, up) / z
    inside = facing & (z > 0) & (np.abs(a) <= t) & (np.abs(b) <= t)
    if not inside.any():
        return False
    h, w = src.depth.shape
    x, y = cv.direction_to_pixel(rel[inside], h, w)
    # the depth of the pixel the point falls in (not its neighbours': next to a door's lintel a
    # neighbour sees through while the point itself is hidden)
    rows, cols = np.clip(np.floor(y).astype(np.int64), 0, h - 1), np.floor(x).astype(np.int64) % w
    dep = src.depth[rows, cols]
    valid = dep > 0  # NaN, 0 or negative: no measurement
    di = dist[inside]
    seen = valid & (np.where(valid, dep, 0.0) >= di - EASY_TOL_ABS_M - EASY_TOL_REL * di)
    if rgb is not None and ambient is not None:
        lum = _luminance(rgb[rows, cols])
        seen &= lum >= EASY_PIXEL_OVER_AMBIENT * np.asarray(ambient, dtype=np.float64)[inside]
    if areas is None or normals is None:
        return bool(seen.any())
    cos = np.abs(np.sum(to_cam[inside] * normals[inside], axis=1)) / di
    solid = float(np.sum((areas[inside] * cos / di ** 2)[seen]))
    lat = np.arcsin(np.clip(d[inside][:, 2], -1.0, 1.0))
    pixel = float(np.min((2 * math.pi / w) * (math.pi / h) * np.cos(lat))) if seen.any() else math.inf
    return solid >= pixel


def _luminance(rgb: np.ndarray) -> np.ndarray:
    """Luminance (...,) of linear RGB (..., 3), in its float dtype (an 8K panorama's float32 stays
    float32), as explicit products and sums: a matrix product's BLAS path can change the last
    bit, and so the side of the threshold a pixel at it falls on."""
    rgb = np.asarray(rgb)
    return rgb[..., 0] * LUMINANCE_WEIGHTS[0] + rgb[..., 1] * LUMINANCE_WEIGHTS[1] + rgb[..., 2] * LUMINANCE_WEIGHTS[2]


#: A light pixel's surface point is moved this far back along its ray, towards the camera, before
#: the room test: a point on a wall's face then lies on the side of the wall the camera sees
#: (the destination room's side only when the camera sees that room's face of it, through the
#: passageway: the facing test of a pixel) and a ceiling point below the measured ceiling.
PIXEL_PULL_M = 0.05


@dataclass(frozen=True)
class BrightPixels:
    """A source panorama's light pixels (bright_pixels): flat (N,) int64 indices (row x W +
    column) of the pixels at or above the light threshold with a finite positive depth; region
    (N,) int: each one's 8-connected region of light pixels (regions touching across the
    panorama's seam are one); the panorama's depth (H, W) metres and pose (4, 4), to lift the
    pixels that matter (lift)."""

    flat: np.ndarray
    region: np.ndarray
    depth: np.ndarray
    pose: np.ndarray

    def lift(self, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(distance (K,) metres, surface (K, 3) world metres where the ray meets the surface,
        ray (K, 3) world unit directions) of the light pixels selected by the bool mask keep (N,)."""
        h, w = self.depth.shape
        rows, cols = np.divmod(self.flat[keep], w)
        ray = cv.rotate(cv.pixel_to_direction(cols + 0.5, rows + 0.5, h, w), self.pose[:3, :3])
        dist = self.depth[rows, cols].astype(np.float64)
        return dist, self.pose[:3, 3] + ray * dist[:, None], ray


def bright_pixels(rgb: np.ndarray, depth: np.ndarray, pose: np.ndarray, light_min: float) -> BrightPixels:
    """The light pixels of a panorama: rgb (H, W, 3) linear HDR, depth (H, W) metres, pose (4, 4)
    camera_to_world, light_min: the light threshold labelling used for this panorama (HDR units;
    labels.json "panoramas"[P]["light_min"])."""
    with np.errstate(invalid="ignore"):
        bright = (_luminance(rgb) >= light_min) & np.isfinite(depth) & (depth > 0)
    n, labels = cv2.connectedComponents(bright.astype(np.uint8), connectivity=8)
    labels = seam_union(labels, n, diagonal=True)[labels]  # regions touching across the seam are one
    flat = np.flatnonzero(bright)
    return BrightPixels(flat, labels.ravel()[flat], depth, np.asarray(pose, dtype=np.float64))


def crop_pixels(yaw: float, pitch: float, fov: float, size: int, h: int, w: int) -> np.ndarray:
    """Flat indices (row x W + column, int64, unique) of the (H, W) panorama pixels a size x size
    crop's pixel centres fall in (nearest pixel)."""
    x, y = geometry.perspective_pixel_map(yaw, pitch, fov, size, size, h, w)
    cols = np.floor(x).astype(np.int64) % w
    rows = np.clip(np.floor(y).astype(np.int64), 0, h - 1)
    return np.unique(rows * w + cols)


def unlabelled_light_visible(bright: BrightPixels, crop: np.ndarray, room: schema.Room, cuboid: cb.RoomCuboid,
                             windows=()) -> bool:
    """Does the crop (crop_pixels) show a light pixel of the destination room, whether or not its
    labels hold that light? (A fixture no panorama of its own room labelled, such as the spots
    at the far end of a long room, is still a light in the crop.) A light pixel (bright_pixels)
    counts when its surface point, moved PIXEL_PULL_M back along its ray, lies inside the room's
    polygon, between its measured floor and ceiling (cuboid, from the labels; that much slack), not
    within WINDOW_MARGIN_M of one of its `windows` (schema.Window: daylight, the sun on a sill),
    and its region of light pixels does not reach the floor (within WALL_FOOT_M of it: the sun or
    a reflection on the floor, spilling up a wall). One pixel is enough (one source pixel's solid
    angle, as is_easy's box test asks)."""
    in_crop = np.isin(bright.flat, crop)
    if not in_crop.any():
        return False
    # only the regions the crop touches matter (an 8K panorama holds many light pixels)
    keep = np.isin(bright.region, np.unique(bright.region[in_crop]))
    in_crop, region = in_crop[keep], bright.region[keep]
    depth, surface, ray = bright.lift(keep)
    pulled = surface - PIXEL_PULL_M * ray
    z = surface[:, 2]
    ceiling = cuboid.floor_z + cuboid.height
    ok = (MplPath(room.vertices).contains_points(pulled[:, :2]) & (pulled[:, 2] <= ceiling + PIXEL_PULL_M)
          & (pulled[:, 2] >= cuboid.floor_z - PIXEL_PULL_M))  # not a room of another floor
    # a pixel reaches half its footprint below its centre (face-on: distance x pi / H per pixel
    # row), as label boxes are widened by half a pixel before their WALL_FOOT_M test
    low = z - 0.5 * depth * (math.pi / bright.depth.shape[0])
    ok &= ~np.isin(region, np.unique(region[ok & (low <= cuboid.floor_z + WALL_FOOT_M)]))
    m = WINDOW_MARGIN_M
    for win in windows:
        a, b = np.asarray(win.segment[0], dtype=np.float64), np.asarray(win.segment[1], dtype=np.float64)
        length = float(np.linalg.norm(b - a))
        if length == 0.0:
            continue
        along = (b - a) / length
        rel = surface[:, :2] - a
        s = rel @ along
        off = np.abs(rel[:, 0] * along[1] - rel[:, 1] * along[0])  # from the wall's centre line
        ok &= ~((s > -m) & (s < length + m) & (off < m + win.thickness) & (z > win.sill_z - m) & (z < win.head_z + m))
    return bool(np.any(ok & in_crop))


def crop_white(home_labels: list[dict], fallback: float) -> float:
    """The dataset-wide white point of the LDR crops: the median over the labelled panoramas of
    the light threshold labelling used there (labels.json "panoramas"[P]["light_min"]: the
    profile's light_min for an absolute profile, light_min x the panorama's reference level for
    the relative one), so lights map to white and ambient levels keep their differences under
    any profile; `fallback` (the profile's light_min) when no panorama recorded one."""
    vals = sorted(float(p["light_min"]) for hl in home_labels for p in (hl.get("panoramas") or {}).values()
                  if p.get("light_min") is not None and p["light_min"] > 0)
    return round(float(np.median(vals)), 6) if vals else float(fallback)


def _basis(yaw, pitch):
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    fwd = np.array([cp * cy, cp * sy, sp])
    right = np.array([sy, -cy, 0.0])
    return fwd, right, np.cross(right, fwd)


def pair_dataset(dataset: str | Path, labels: str | Path | None = None, out: str | Path | None = None, *,
                 fov_deg: float = 90.0, size: int = 256, progress: bool = True, check: bool = False) -> dict:
    root = Path(dataset)
    if not (root / schema.DATASET_JSON).is_file():
        raise UsageError(root, "dataset", "not a dataset folder (no dataset.json)")
    meta = schema.load_dataset_meta(root)
    labels = Path(labels) if labels is not None else label_stage.default_out(root)
    if not (labels / label_stage.LABELS_PARQUET).is_file():
        raise UsageError(labels, "labels", "no labels.parquet here: run `cuboidmaps label DATASET` first "
                                           "(pairs need the labels' split and the destination rooms' labels)")
    # every input refused before the output folder is made (no partial output)
    split, probs = schema.read_json(labels / splits.SPLIT_JSON)
    if probs:
        raise CuboidmapsError.from_problems(probs)
    if not isinstance(split, dict) or not all(isinstance(split.get(k), list) for k in ("train", "test")):
        raise CuboidmapsError(labels / splits.SPLIT_JSON, "", "expected an object with the lists of home ids "
                                                            "\"train\" and \"test\" (written by `cuboidmaps label`)")
    which = splits.split_of(split)
    if check:
        from . import pair_check

        truths = pair_check.read_truths(root)  # --check refuses a dataset without truth before pairing
    out = Path(out) if out is not None else root / DEFAULT_OUT
    out.mkdir(parents=True, exist_ok=True)
    durable.remove_temporaries(out)  # what a killed run left
    table = pd.read_parquet(labels / label_stage.LABELS_PARQUET)
    # the destination's labels row of each (home, room, viewpoint), looked up once per pair
    dest_labels = {(r["home"], r["room"], r["viewpoint"]): r for r in table.to_dict("records")}
    homes = schema.home_dirs(root)
    home_labels = [schema.read_json(labels / "homes" / h.name / lb.HOME_LABELS)[0] or {} for h in homes]
    white = crop_white(home_labels, meta.thresholds.light_min)
    rows, problems = [], []
    for hdir in tqdm(homes, desc="pair", unit="home", disable=not progress, file=sys.stderr):
        hl_path = labels / "homes" / hdir.name / lb.HOME_LABELS
        digest = _home_digest(root, hdir.name, hl_path, fov_deg, size, white)
        done = out / "homes" / hdir.name / PAIRS_JSON
        prev, pr = schema.read_json(done) if done.exists() else (None, ["missing"])
        if not pr and prev.get("digest") == digest and _crops_present(out, prev["rows"]):
            home_rows, home_probs = prev["rows"], [Problem(**p) for p in prev["problems"]]
        else:
            home_rows, home_probs = _pair_home(hdir, hl_path, out, fov_deg, size, white)
            schema.write_json(done, {"digest": digest, "rows": home_rows, "problems": [p.to_json() for p in home_probs]})
        problems.extend(home_probs)
        for row in home_rows:
            row = dict(row, split=which.get(row["home"]))
            lab = dest_labels.get((row["home"], row["dest_room"], row["passageway"]))
            for k, v in (lab or {}).items():
                if k not in ("home", "split", "room", "viewpoint", "from_room"):
                    row[f"label_{k}"] = v
            rows.append(row)
    sheet = []
    for row in rows[:64]:
        ldr = cv2.imread(str(out / row["crop_ldr"]))[..., ::-1]
        sheet.append((ldr, f"{row['home']} {row['source']}>{row['dest_room']} {'E' if row['difficulty'] == 'easy' else 'H'}"))
    # columns in one order whether a home's rows were computed now or read back from its
    # pairs.json (JSON keeps keys sorted): a resumed run writes the same bytes as a fresh one
    df = pd.DataFrame(rows)
    df = df[sorted(df.columns)]
    with durable.atomic_path(out / PAIRS_PARQUET) as tmp:  # fsynced, renamed; removed on failure
        df.to_parquet(tmp, index=False)
    if sheet:
        _contact_sheet(out / "contact_sheet.png", sheet)
    homes_in_two = int(df.groupby("home")["split"].nunique().gt(1).sum()) if len(df) else 0
    report = {"dataset": str(root), "out": str(out), "pairs": len(df),
              "easy": int((df["difficulty"] == "easy").sum()) if len(df) else 0,
              "hard": int((df["difficulty"] == "hard").sum()) if len(df) else 0,
              "by_test": {t: int(df["tests"].str.contains(t).sum()) for t in ("panorama", "opening")} if len(df) else {},
              "homes_in_two_splits": homes_in_two,
              "train": int((df["split"] == "train").sum()) if len(df) else 0,
              "test": int((df["split"] == "test").sum()) if len(df) else 0,
              "problems": [p.to_json() for p in problems]}
    if check:
        report.update(pair_check.check_pairs(root, df, truths))
    schema.write_json(out / "report.json", report)
    return report


PAIRS_JSON = "pairs.json"
#: Bump when pairing changes what it writes, so finished homes are redone.
PAIRS_CODE_VERSION = "pairs-11"


def _home_digest(root: Path, home_id: str, labels_json: Path, fov_deg: float, size: int, white: float) -> str:
    """What a home's pairs depend on: its inputs (label.inputs_digest), its labels.json, the
    crop parameters and this code's version."""
    import hashlib

    h = hashlib.sha1(f"{PAIRS_CODE_VERSION}|{fov_deg!r}|{size}|{white!r}|".encode())
    h.update(lb.inputs_digest(root, home_id).encode())
    h.update(labels_json.read_bytes() if labels_json.exists() else b"-")
    return h.hexdigest()


def _crops_present(out: Path, rows: list[dict]) -> bool:
    return all((out / r["crop_ldr"]).is_file() and (out / r["crop_hdr"]).is_file() for r in rows)


def _pair_home(hdir: Path, hl_path: Path, out: Path, fov_deg: float, size: int, white: float):
    """One home's pairs: (rows without split and label columns, problems). Crops are written
    under out/crops/<home>/ (each to a temporary name, then renamed)."""
    rows: list[dict] = []
    problems: list[Problem] = []
    try:
        hl, pr = schema.read_json(hl_path)
        if pr:
            return rows, pr
        home, dropped = lb.labelled_plan(hdir, hl)  # the plan labelling used: bad openings out, aligned
        problems.extend(dropped)
    except CuboidmapsError as e:
        return rows, list(e.problems)
    views, rgbs, brights = [], {}, {}
    for ref in home.panoramas:
        pd_ = hdir / schema.PANOS_DIR / ref.id
        try:
            depth = hdrio.read_depth(pd_ / schema.DEPTH_EXR, allow_nonfinite=True)
            views.append(PanoView(ref.id, ref.room, depth, schema.load_pose(pd_)))
        except CuboidmapsError as e:
            problems.extend(e.problems)
    pairs, pprobs = find_pairs(home, views)
    problems.extend(pprobs)
    passes = {p.id: p for f in home.floors for p in f.passageways}
    by_id = {v.id: v for v in views}
    for pr_ in pairs:
        src = by_id[pr_.source]
        dest_labels = hl["rooms"].get(pr_.dest_room)
        if dest_labels is None:
            problems.append(Problem(f"homes/{home.id}", f"rooms[{pr_.dest_room}]",
                                    "destination room has no labels (its floor did not align?): pair left out"))
            continue
        if pr_.source not in rgbs:
            rgbs.clear()  # pairs come sorted by source: one panorama in memory at a time
            brights.clear()
            rgbs[pr_.source] = hdrio.read_rgb(hdir / schema.PANOS_DIR / pr_.source / schema.RGB_EXR,
                                              allow_nonfinite=True)
        rgb = rgbs[pr_.source]
        m = mi.make_model_input(rgb, src.depth, src.pose, passes[pr_.passageway], pr_.centre_dir,
                                fov=math.radians(fov_deg), size=size, white=white)
        easy = _pair_is_easy(home, hl, dest_labels, pr_, src, rgb, m, size, white, brights)
        name = f"{pr_.source}__{pr_.passageway}__{pr_.dest_room}"
        cdir = out / "crops" / home.id
        cdir.mkdir(parents=True, exist_ok=True)
        _write_png(cdir / f"{name}.png", m.ldr[..., ::-1])
        hdrio.write_rgb(cdir / f"{name}.exr", m.hdr)
        rows.append({"home": home.id, "source": pr_.source, "source_room": pr_.source_room,
                     "dest_pano": pr_.dest_pano, "dest_room": pr_.dest_room, "passageway": pr_.passageway,
                     "tests": ",".join(pr_.tests), "open_fraction": pr_.open_fraction,
                     "bbox_x0": pr_.bbox[0], "bbox_y0": pr_.bbox[1], "bbox_x1": pr_.bbox[2], "bbox_y1": pr_.bbox[3],
                     "yaw": m.yaw, "pitch": m.pitch, "fov": m.fov, "crop_size": size,
                     "anchor_x": m.anchor[0], "anchor_y": m.anchor[1], "anchor_z": m.anchor[2],
                     "anchor_source": m.anchor_source, "difficulty": "easy" if easy else "hard",
                     "crop_ldr": f"crops/{home.id}/{name}.png", "crop_hdr": f"crops/{home.id}/{name}.exr"})
    return rows, problems


def _pair_is_easy(home: schema.Home, hl: dict, dest_labels: dict, pair, src: PanoView, rgb: np.ndarray,
                  m: mi.ModelInput, size: int, white: float, brights: dict) -> bool:
    """Easy / Hard of one pair (module doc): a labelled light of the destination shown in the
    crop (is_easy, its points gated by the source pixels), else any light pixel of the
    destination room in it (unlabelled_light_visible). brights: {source id: BrightPixels}, the
    source's light pixels, computed on the first pair that needs them."""
    cuboid = cb.RoomCuboid.from_json(dest_labels["cuboid"], pair.dest_room)
    lights = light_points(dest_labels, windows=window_rects(home, pair.dest_room, cuboid))
    if is_easy(lights.points, src, m.yaw, m.pitch, m.fov, lights.normals, lights.areas, rgb=rgb,
               ambient=lights.ambient):
        return True
    if pair.source not in brights:
        # the light threshold labelling used on this panorama (the relative profile's differs
        # per panorama); the crops' white point when labels.json has none
        light_min = ((hl.get("panoramas") or {}).get(pair.source) or {}).get("light_min") or white
        brights[pair.source] = bright_pixels(rgb, src.depth, src.pose, float(light_min))
    h, w = src.depth.shape
    windows = [x for f in home.floors for x in f.windows if x.room == pair.dest_room]
    return unlabelled_light_visible(brights[pair.source], crop_pixels(m.yaw, m.pitch, m.fov, size, h, w),
                                    home.rooms()[pair.dest_room], cuboid, windows)


def _contact_sheet(path: Path, items, cols: int = 8, cell: int = 160) -> None:
    rows = math.ceil(len(items) / cols)
    img = np.full((rows * (cell + 18), cols * cell, 3), 32, np.uint8)
    for k, (ldr, caption) in enumerate(items):
        r, c = divmod(k, cols)
        tile = cv2.resize(ldr[..., ::-1], (cell, cell), interpolation=cv2.INTER_AREA)
        y0 = r * (cell + 18)
        img[y0:y0 + cell, c * cell:(c + 1) * cell] = tile
        cv2.putText(img, caption[:26], (c * cell + 2, y0 + cell + 13), cv2.FONT_HERSHEY_SIMPLEX, 0.36,
                    (230, 230, 230), 1, cv2.LINE_AA)
    _write_png(path, img)


def _write_png(path: Path, img: np.ndarray) -> None:
    """Write a PNG atomically and durably (OpenCV reports a failed write, e.g. a full disk, only
    by returning False: an OSError naming the path here)."""
    with durable.atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(errno.EIO, "cannot write the PNG (full disk?)", str(path))


def register(sub) -> None:
    p = sub.add_parser("pair", help="pairs through passageways, model inputs, Easy/Hard, pairs.parquet",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("dataset")
    p.add_argument("--labels", default=None, help="the label stage's folder (default DATASET/derived/labels)")
    p.add_argument("--out", default=None, help="output folder (default DATASET/derived/pairs)")
    p.add_argument("--fov", type=float, default=90.0, help="crop field of view, degrees")
    p.add_argument("--size", type=int, default=256, help="crop size, pixels")
    p.add_argument("--check", action="store_true", help="score against the synthetic truth")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=main)


def main(args) -> int:
    if not 1 <= args.fov < 180:
        raise UsageError(None, "--fov", f"must be in [1, 180) degrees, got {args.fov}")
    if args.size < 8:
        raise UsageError(None, "--size", f"must be >= 8 pixels, got {args.size}")
    if not Path(args.dataset).is_dir():
        raise UsageError(args.dataset, "dataset", "dataset folder not found")
    rep = pair_dataset(args.dataset, args.labels, args.out, fov_deg=args.fov, size=args.size,
                       progress=not args.json, check=args.check)
    if args.json:
        print(json.dumps(rep, indent=1))
    else:
        for p in rep["problems"]:
            print(f"{p['path']}: {p['field']}: {p['message']}")
        print(f"{rep['pairs']} pairs ({rep['easy']} easy, {rep['hard']} hard; {rep['train']} train, "
              f"{rep['test']} test) -> {rep['out']}")
        for k in ("pair_precision", "pair_recall", "easy_hard_accuracy", "dest_pano_accuracy"):
            if k in rep:
                print(f"{k}: {rep[k]}")
    return 0


def demo_stage(ctx) -> dict:
    """Demo stage: pairs of the embedded dataset into ctx.out/pairs, scored against the truth."""
    rep = pair_dataset(ctx.dataset, ctx.out / "labels", ctx.out / "pairs", progress=True, check=True)
    keep = ("pairs", "easy", "hard", "train", "test", "homes_in_two_splits", "pair_precision", "pair_recall",
            "easy_hard_accuracy", "dest_pano_accuracy")
    return {k: rep[k] for k in keep}
