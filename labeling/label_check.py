"""`cuboidmaps label --check`: score the labels against the synthetic generator's truth.

Only this module reads truth.json and the true face-index masks (panos/P/faces.exr); labelling
itself never does (a test labels a copy with every truth file removed and gets identical labels).

- floorplan_iou: mean over floors of the IoU between the scan's floor raster and the plan's.
- segmentation_miou: per panorama, the mean IoU over the classes the truth shows, on a common
  label space: "<room>/<face>" for the panorama's own room (a true light counts as the face it
  is on: labelling keeps a fixture as part of its face), "opening" for whatever is seen through a
  passageway or window (the true passageway or window pane, another space's surfaces, the sky),
  "occluder" for furniture; the label side's "mismatch" matches nothing. Mean over panoramas.
- light_precision / light_recall: detected lights (each light's box on its face, in world
  coordinates) against the true lights and bright windows (sky luminance above light_min) on the
  same face of the same room; a match is a box IoU >= 0.25 in the face's plane, one to one,
  greedily by IoU. A detection that matches no emitter but lies where direct sun falls through
  one of the room's windows is a sun patch: a bright region that lights the room, which the
  thesis's detector is meant to find, so light_precision counts it as right and
  light_precision_emitters_only does not. light_recall counts the true lights that the face's
  labelled panorama shows with at least min_light_fraction of the face's pixels and whose
  luminance exceeds light_min (the thesis's rules: anything smaller or dimmer is, by its
  definition, not a light); light_recall_all_visible counts every true light above light_min
  that panorama shows with at least 4 pixels. A detection may account for several true lights:
  the thesis's growth merges nearby spots or panels into one light (see `_matches`).
- strength_rel_error_median: |detected - true| / true of the matched lights' strengths
  (luminance of RGB; a window's is its sky's).
- ambient_rel_error_median: per labelled face, against the truth's ambient of that face: the
  luminance mean, over the true mask's pixels of the face in the room's panoramas, of the values
  at most ambient_max, pixel-weighted over the panoramas as labelling does.
- dimension_error_median_m: median over rooms and the three dimensions of |label - true| metres.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from cuboidmaps import hdrio, schema
from cuboidmaps.errors import CuboidmapsError

from . import cuboids as cb
from . import label as lb
from . import lights as lt

TRUTH_JSON = "truth.json"
FACES_EXR = "faces.exr"
LUM = np.asarray(lt.LUMINANCE_WEIGHTS)


def _truth_classes(legend: list[dict], room: str) -> dict[int, str]:
    out = {0: "opening"}
    for e in legend:
        kind = e["kind"]
        if kind in ("space_face", "light") and e.get("space") == room:
            out[e["id"]] = f"{room}/{e['face']}"
        elif kind == "furniture" and e.get("space") == room:
            out[e["id"]] = "occluder"
        else:
            out[e["id"]] = "opening"
    return out


def _label_classes(legend: dict, room: str) -> dict[int, str]:
    from . import segmentation as sg

    out = {sg.UNKNOWN: "unknown", sg.OCCLUDED: "occluder", sg.MISMATCH: "mismatch",
           sg.FLOOR: f"{room}/floor", sg.CEILING: f"{room}/ceiling"}
    for face, ids in legend["faces"].items():
        for i in ids:
            out[i] = f"{room}/{face}"
    for e in legend["legend"]:
        if e["kind"] in ("passageway", "window"):
            out[e["index"]] = "opening"
    return out


def _miou(pred: np.ndarray, true: np.ndarray) -> float:
    classes = np.unique(true)
    ious = []
    for c in classes:
        t = true == c
        p = pred == c
        union = np.count_nonzero(t | p)
        ious.append(np.count_nonzero(t & p) / union if union else 1.0)
    return float(np.mean(ious))


def _rect_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two axis-aligned rectangles in a face plane: each (4, 2) corners."""
    lo = np.maximum(a.min(0), b.min(0))
    hi = np.minimum(a.max(0), b.max(0))
    inter = float(np.prod(np.clip(hi - lo, 0, None)))
    area = float(np.prod(a.max(0) - a.min(0))) + float(np.prod(b.max(0) - b.min(0))) - inter
    return inter / area if area > 0 else 0.0


def _plane_coords(corners_world: np.ndarray, face: str) -> np.ndarray:
    """Drop the face's normal axis: (N, 3) world -> (N, 2) in-plane coordinates."""
    keep = {"floor": (0, 1), "ceiling": (0, 1), "wall_xmin": (1, 2), "wall_xmax": (1, 2),
            "wall_ymin": (0, 2), "wall_ymax": (0, 2)}[face]
    return np.asarray(corners_world, dtype=np.float64)[:, keep]


def _label_boxes_world(room_labels: dict, face: str) -> list[np.ndarray]:
    c = room_labels["cuboid"]
    cuboid = cb.RoomCuboid("", tuple(c["centre"]), c["yaw"], c["width"], c["depth"], c["floor_z"], c["height"],
                           c["height_source"])
    origin, u, v, _, _ = lb._face_frame(cuboid, face)
    li = room_labels["faces"][face].get("light") or {}
    out = []
    for u0, v0, u1, v1 in li.get("boxes_m", []):
        out.append(np.array([origin + u * uu + v * vv for uu, vv in ((u0, v0), (u1, v0), (u1, v1), (u0, v1))]))
    return out


def _sunlit(point: np.ndarray, truth: dict, room: str) -> bool:
    """Does direct sun reach this world point through one of the room's windows (furniture
    ignored)? The ray from the point towards the sun must cross a window's rectangle."""
    sun = (truth.get("sky") or {}).get("sun")
    if not sun:
        return False
    d = np.asarray(sun["direction"], dtype=np.float64)
    for w in truth["windows"]:
        if w["space"] != room:
            continue
        c = np.asarray(w["corners"], dtype=np.float64)
        n = np.cross(c[1] - c[0], c[3] - c[0])
        den = float(n @ d)
        if abs(den) < 1e-9:
            continue
        t = float(n @ (c[0] - point)) / den
        if t <= 0:
            continue
        q = point + t * d
        lo, hi = c.min(0) - 1e-6, c.max(0) + 1e-6
        if np.all((q >= lo) & (q <= hi)):
            return True
    return False


def _matches(det: np.ndarray, trues: list[np.ndarray]) -> list[int]:
    """Which true rectangles a detected box accounts for (indices). A box IoU >= 0.25 with one;
    or at least half of the box inside one (the bright part of an emitter, e.g. the sun through
    a window); or every true rectangle whose centre is inside the box (the thesis's growth merges
    a cluster of nearby spots into one light)."""
    lo, hi = det.min(0), det.max(0)
    group = [j for j, t in enumerate(trues) if np.all((t.mean(0) >= lo) & (t.mean(0) <= hi))]
    if len(group) >= 2:
        return group
    ious = [_rect_iou(det, t) for t in trues]
    if ious and max(ious) >= 0.25:
        return [int(np.argmax(ious))]
    area = float(np.prod(det.max(0) - det.min(0)))
    for j, t in enumerate(trues):
        lo, hi = np.maximum(det.min(0), t.min(0)), np.minimum(det.max(0), t.max(0))
        if area > 0 and float(np.prod(np.clip(hi - lo, 0, None))) >= 0.5 * area:
            return [j]
    return group


def check_dataset(dataset: Path, out: Path, results: dict) -> dict:
    meta = schema.load_dataset_meta(dataset)
    th = meta.thresholds
    ious, mious, dims = [], [], []
    tp = fp_ = sun = 0
    owed_found, owed_missed, vis_found, vis_missed = [], [], [], []
    strength_err, ambient_err = [], []
    per_home = {}
    for home_id, hl in sorted(results.items()):
        hdir = dataset / schema.HOMES_DIR / home_id
        tpath = hdir / TRUTH_JSON
        truth, probs = schema.read_json(tpath)
        if probs:
            raise CuboidmapsError(tpath, "", "--check needs the synthetic truth (truth.json) of every home")
        for f in hl["alignment"].values():
            ious.append(f["floorplan_iou"])
        spaces = {s["id"]: s for s in truth["spaces"]}
        legend = truth["legend"]
        home_miou = []
        for room_id, rl in hl["rooms"].items():
            s = spaces[room_id]
            c = rl["cuboid"]
            dims += [abs(c["width"] - s["size"][0]), abs(c["depth"] - s["size"][1]), abs(c["height"] - s["size"][2])]
            # segmentation and the truth's per-face pixels of this room's panoramas
            true_amb = {}
            seen_lights: dict[str, dict] = {}
            face_pixels: dict[tuple, int] = {}
            for pid in rl["panoramas"]:
                pdir = hdir / schema.PANOS_DIR / pid
                tmask = hdrio.read_channel(pdir / FACES_EXR, "id").astype(np.int64)
                lmask_p = out / "homes" / home_id / "panos" / pid / "mask.png"
                import cv2

                lmask = cv2.imread(str(lmask_p), cv2.IMREAD_UNCHANGED).astype(np.int64)
                leg, _ = schema.read_json(lmask_p.with_name("legend.json"))
                tmap = _truth_classes(legend, room_id)
                lmap = _label_classes(leg, room_id)
                names = sorted(set(tmap.values()) | set(lmap.values()))
                code = {n: i for i, n in enumerate(names)}
                tv = np.vectorize(lambda i: code[tmap.get(int(i), "opening")])(np.unique(tmask))
                lv = np.vectorize(lambda i: code[lmap.get(int(i), "unknown")])(np.unique(lmask))
                tcls = tv[np.searchsorted(np.unique(tmask), tmask)]
                lcls = lv[np.searchsorted(np.unique(lmask), lmask)]
                m = _miou(lcls, tcls)
                mious.append(m)
                home_miou.append(m)
                rgb = hdrio.read_rgb(pdir / schema.RGB_EXR, allow_nonfinite=True)
                lum = rgb @ LUM
                for e in legend:
                    if e.get("space") != room_id:
                        continue
                    sel = tmask == e["id"]
                    n = int(np.count_nonzero(sel))
                    if not n:
                        continue
                    if e["kind"] == "space_face":
                        v = lum[sel]
                        v = v[v <= th.ambient_max]
                        if v.size:
                            a = true_amb.setdefault(e["face"], [0.0, 0])
                            a[0] += float(v.sum())
                            a[1] += int(v.size)
                    if e["kind"] in ("light", "window"):
                        seen_lights.setdefault(pid, {})[e["id"]] = n
                    if e["kind"] in ("space_face", "light", "window"):
                        key = (pid, e["face"])
                        face_pixels[key] = face_pixels.get(key, 0) + n
            for face, fv in rl["faces"].items():
                if fv["ambient"] is not None and face in true_amb and true_amb[face][1]:
                    ta = true_amb[face][0] / true_amb[face][1]
                    if ta > 0:
                        ambient_err.append(abs(fv["ambient"]["scalar"] - ta) / ta)
                if face not in lb.LIT_FACES or fv.get("light") is None:
                    continue
                src = fv["source_pano"]
                seen = seen_lights.get(src, {})
                # true emitters the face's labelled panorama shows: (rect, strength, counts for
                # the recall: big enough for the thesis's rule there, i.e. >= min_light_fraction
                # of the face's pixels). Every window the panorama shows may be matched (a
                # detection inside a window is light through it: the sun, a bright sky), but only
                # windows whose sky is above light_min are owed to the recall.
                floor_px = th.min_light_fraction * face_pixels.get((src, face), 0)
                trues = []
                for li in truth["lights"]:
                    if li["space"] == room_id and li["face"] == face:
                        ent = next(e for e in legend if e["kind"] == "light" and e["light"] == li["id"])
                        n = seen.get(ent["id"], 0)
                        lum = float(np.asarray(li["rgb"]) @ LUM)
                        if n >= 4:
                            trues.append((_plane_coords(li["corners"], face), lum, lum > th.light_min and n >= floor_px))
                for w in truth["windows"]:
                    sky = float(np.asarray(w["sky_rgb"]) @ LUM)
                    if w["space"] == room_id and w["face"] == face:
                        ent = next(e for e in legend if e["kind"] == "window" and e["window"] == w["id"])
                        n = seen.get(ent["id"], 0)
                        if n >= 4:
                            trues.append((_plane_coords(w["corners"], face), sky,
                                          sky > th.light_min and n >= floor_px))
                boxes = _label_boxes_world(rl, face)
                dets = [_plane_coords(b, face) for b in boxes]
                found = set()
                strength = fv["light"].get("strength_scalar")
                for d, bw in zip(dets, boxes):
                    hits = _matches(d, [tr for tr, _, _ in trues])
                    if hits:
                        tp += 1
                        found.update(hits)
                        if strength is not None and len(dets) == 1 and len(hits) == 1 and trues[hits[0]][2]:
                            strength_err.append(abs(strength - trues[hits[0]][1]) / trues[hits[0]][1])
                    elif _sunlit(bw.mean(axis=0), truth, room_id):
                        sun += 1
                    else:
                        fp_ += 1
                for j, (_, strength_j, owed) in enumerate(trues):
                    if strength_j <= th.light_min and j not in found:
                        continue  # a dim window nobody owes: only there to be matched
                    key = (home_id, room_id, face, j)
                    if owed:
                        (owed_found if j in found else owed_missed).append(key)
                    (vis_found if j in found else vis_missed).append(key)
        per_home[home_id] = {"segmentation_miou": float(np.mean(home_miou)) if home_miou else None}
    med = (lambda x: float(np.median(x)) if len(x) else None)
    return {
        "floorplan_iou": float(np.mean(ious)) if ious else None,
        "segmentation_miou": float(np.mean(mious)) if mious else None,
        "light_precision": (tp + sun) / (tp + sun + fp_) if tp + sun + fp_ else None,
        "light_precision_emitters_only": tp / (tp + sun + fp_) if tp + sun + fp_ else None,
        "light_recall": len(owed_found) / (len(owed_found) + len(owed_missed)) if owed_found or owed_missed else None,
        "light_recall_all_visible": len(vis_found) / (len(vis_found) + len(vis_missed)) if vis_found or vis_missed else None,
        "lights_true_positive": tp, "lights_sun_patches": sun, "lights_false_positive": fp_,
        "lights_missed": ["/".join(map(str, k)) for k in owed_missed],
        "lights_missed_below_thesis_rule": len(vis_missed) - len(owed_missed),
        "strength_rel_error_median": med(strength_err),
        "ambient_rel_error_median": med(ambient_err),
        "dimension_error_median_m": med(dims),
        "targets": {"segmentation_miou": ">= 0.95", "light_precision": ">= 0.95", "light_recall": ">= 0.95",
                    "dimension_error_median_m": "<= 0.05"},
        "per_home": per_home,
    }
