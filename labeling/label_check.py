"""`cuboidmaps label --check`: score the labels against the synthetic generator's truth.

Only this module reads truth.json and the true face-index masks (panos/P/faces.exr); labelling
itself never does (a test labels a copy with every truth file removed and gets identical labels).

- floorplan_iou: mean over floors of the IoU between the scan's floor raster and the plan's.
- segmentation_miou: per panorama, the mean IoU over the classes the truth shows, on a common
  label space: "<room>/<face>" for the panorama's own room (a true light counts as the face it
  is on: labelling keeps a fixture as part of its face), "opening" for whatever is seen through a
  passageway or window (the true passageway or window pane, another space's surfaces, the sky),
  "occluder" for furniture; the label side's "mismatch" matches nothing. Mean over panoramas.
- A true light that the face-index mask misses (smaller than a pixel: the id pass takes each
  pixel's first sample) but whose centre is in view (depth.exr) counts as shown with 1 pixel:
  matchable, never owed (`_lights_in_view_unmasked`).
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
- viewer_face_accuracy: per labels row looking into a room through a passageway, its front /
  back / left / right walls against the truth's (truth.json "sees" viewer_faces of that
  passageway and room, named in the true cuboid's frame): a face is right when its outward
  normal is within 45 degrees of the true one's; the share of rows with all four right
  (`viewer_faces_wrong` lists the others).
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
        elif kind in ("furniture", "door_leaf") and e.get("space") == room:
            # a door leaf swung into the room stands in front of its walls as furniture does;
            # one swung into the neighbour is seen through the opening
            out[e["id"]] = "occluder"
        else:
            out[e["id"]] = "opening"
    return out


def _label_classes(legend: dict, room: str) -> dict[int, str]:
    from . import segmentation as sg

    out = {sg.UNKNOWN: "unknown", sg.OCCLUDED: "occluder", sg.MISMATCH: "mismatch", sg.INVALID: "invalid",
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


def _plane_coords(corners_world: np.ndarray, room_labels: dict, face: str) -> np.ndarray:
    """(N, 3) world points -> (N, 2) metres (u, v) in the plane of the labelled cuboid's `face`
    (`RoomCuboid.face_frame`). Why not drop a world axis: the walls of a turned home follow no
    world axis, and dropping one shrinks distances on them by up to cos 45 deg."""
    origin, u, v, _, _ = cb.RoomCuboid.from_json(room_labels["cuboid"]).face_frame(face)
    rel = np.asarray(corners_world, dtype=np.float64) - origin
    return np.stack([rel @ u, rel @ v], axis=1)


def _label_boxes_world(room_labels: dict, face: str, boxes_m=None) -> list[np.ndarray]:
    """World corners (4, 3) of face boxes [u0, v0, u1, v1] (metres on the labelled cuboid's
    face): the face label's boxes_m, or `boxes_m` when given."""
    origin, u, v, _, _ = cb.RoomCuboid.from_json(room_labels["cuboid"]).face_frame(face)
    if boxes_m is None:
        boxes_m = (room_labels["faces"][face].get("light") or {}).get("boxes_m", [])
    out = []
    for u0, v0, u1, v1 in boxes_m:
        out.append(np.array([origin + u * uu + v * vv for uu, vv in ((u0, v0), (u1, v0), (u1, v1), (u0, v1))]))
    return out


#: A detection on a window's wall within this distance (metres) of the window's rectangle, on a
#: sunny day, is counted as a sun patch: the sun on the window's sill and reveal, which lie
#: behind the wall's plane where the labelled box is drawn.
SUN_REVEAL_M = 0.3


def _sunlit(point: np.ndarray, truth: dict, room: str) -> bool:
    """Does direct sun reach this world point through one of the room's windows (furniture
    ignored)? The ray from the point towards the sun must cross a window's rectangle; or the
    point lies in a window's plane within SUN_REVEAL_M of it while the sun is up."""
    sun = (truth.get("sky") or {}).get("sun")
    if not sun:
        return False
    d = np.asarray(sun["direction"], dtype=np.float64)
    for w in truth["windows"]:
        if w["space"] != room:
            continue
        c = np.asarray(w["corners"], dtype=np.float64)
        n = np.cross(c[1] - c[0], c[3] - c[0])
        nn = n / max(float(np.linalg.norm(n)), 1e-12)
        if d[2] > 0 and abs(float(nn @ (point - c[0]))) < 0.05 and \
                np.all((point >= c.min(0) - SUN_REVEAL_M) & (point <= c.max(0) + SUN_REVEAL_M)):
            return True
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


#: A true light whose id the mask misses is in view when the depth at its centre's pixel is at
#: least its distance less this (metres; the fixture sits on the face the ray ends on).
IN_VIEW_DEPTH_M = 0.05


def _lights_in_view_unmasked(truth: dict, legend: list, room: str, pdir: Path, tmask: np.ndarray) -> list[int]:
    """Legend ids of the room's true lights that the face-index mask shows with no pixel but whose
    centre is in view: a ceiling spot smaller than a pixel, which the id pass (first sample per
    pixel) can miss while the render shows it. The ray to its centre (pose.json) must reach it:
    depth.exr at that pixel or one of its 8 neighbours at least its distance less
    IN_VIEW_DEPTH_M. Matchable (a detection of it is
    no false positive), never owed (under 4 pixels)."""
    ids = {e["light"]: e["id"] for e in legend if e["kind"] == "light" and e.get("space") == room}
    todo = [li for li in truth["lights"] if li["space"] == room and li["id"] in ids
            and not np.any(tmask == ids[li["id"]])]
    if not todo:
        return []
    from cuboidmaps import conventions as cv

    pose = schema.load_pose(pdir)
    depth = hdrio.read_depth(pdir / schema.DEPTH_EXR, allow_nonfinite=True)
    h, w = depth.shape
    out = []
    for li in todo:
        rel = np.asarray(li["corners"], dtype=np.float64).mean(axis=0) - pose[:3, 3]
        dist = float(np.linalg.norm(rel))
        x, y = cv.direction_to_pixel(pose[:3, :3].T @ rel, h, w)
        # the pixel and its 8 neighbours: a fixture on a face seen at a grazing angle lies between
        # pixel centres whose depths differ by a quarter metre
        r, c = min(int(y), h - 1), int(x)
        z = depth[max(r - 1, 0):r + 2][:, [(c - 1) % w, c % w, (c + 1) % w]]
        if np.any(np.isfinite(z) & (z >= dist - IN_VIEW_DEPTH_M)):
            out.append(ids[li["id"]])
    return out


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


def _admissible(det: np.ndarray, true: np.ndarray) -> bool:
    """May a detected box stand for a true rectangle (both (4, 2) corners in the face plane)?
    A box IoU >= 0.25, or each one's centre inside the other (a light a few pixels wide, whose
    box is as coarse as the pixels, against its small fixture)."""
    if _rect_iou(det, true) >= 0.25:
        return True
    cd, ct = det.mean(0), true.mean(0)
    return bool(np.all((ct >= det.min(0)) & (ct <= det.max(0))) and np.all((cd >= true.min(0)) & (cd <= true.max(0))))


def match_one_to_one(dets: list[np.ndarray], trues: list[np.ndarray]) -> list[tuple[int, int]]:
    """One-to-one matching of detected boxes to true rectangles of one face (each (4, 2) corners
    in the face plane): among the admissible pairs (`_admissible`), the assignment of largest
    total IoU with the most pairs (scipy's linear_sum_assignment on IoU + 1 for admissible pairs,
    0 otherwise). A detection that covers two true lights matches one of them; the other is
    missed. Returns [(detection index, true index)] sorted by detection."""
    from scipy.optimize import linear_sum_assignment

    if not dets or not trues:
        return []
    gain = np.zeros((len(dets), len(trues)))
    for i, d in enumerate(dets):
        for j, t in enumerate(trues):
            if _admissible(d, t):
                gain[i, j] = 1.0 + _rect_iou(d, t)
    rows, cols = linear_sum_assignment(gain, maximize=True)
    return sorted((int(i), int(j)) for i, j in zip(rows, cols) if gain[i, j] > 0)


def score_emitters(faces: list[dict]) -> dict:
    """Strict scores of emitter detection. faces: per face {"dets": [(4, 2) boxes], "sunlit":
    [bool per detection], "trues": [(4, 2) rects], "owed": [bool per true]} where `owed` marks
    the true emitters the recall counts (matchable others are there so that detecting them is
    not a false positive). Matching one to one per face (`match_one_to_one`). precision =
    matched detections / all detections (an unmatched one is a false positive, a sun patch
    included); recall = owed emitters matched / owed emitters. Sun patches (unmatched
    detections where the sun falls) are also counted apart; `lights_false_positives` lists each
    false positive (the face's "where" home/room/face, the detection's index among the face's
    emitters in labels.json, whether it is a sun patch)."""
    tp = fp_ = sun = owed_hit = owed_n = 0
    fps = []
    for f in faces:
        pairs = match_one_to_one(f["dets"], f["trues"])
        hit_d = {i for i, _ in pairs}
        hit_t = {j for _, j in pairs}
        tp += len(pairs)
        for i in range(len(f["dets"])):
            if i not in hit_d:
                fp_ += 1
                sun += bool(f["sunlit"][i])
                fps.append({"where": f.get("where"), "detection": i, "sun_patch": bool(f["sunlit"][i])})
        owed_n += sum(bool(o) for o in f["owed"])
        owed_hit += sum(1 for j, o in enumerate(f["owed"]) if o and j in hit_t)
    return {"light_precision": tp / (tp + fp_) if tp + fp_ else None,
            "light_recall": owed_hit / owed_n if owed_n else None,
            "lights_detected": tp + fp_, "lights_matched": tp, "lights_false_positive": fp_,
            "lights_false_positive_sun_patches": sun, "lights_visible": owed_n, "lights_found": owed_hit,
            "lights_false_positives": fps}


def _emitter_face(rl: dict, face: str, fv: dict, seen: dict, truth: dict, legend: list, room_id: str, th,
                  where: str) -> dict:
    """One face's entry for score_emitters: the detected emitters of its labelled panorama
    (fv["emitters"], boxes on the face) against the true lights and windows of that face that
    the panorama shows (matchable from 1 pixel; owed to the recall from 4 pixels when their
    luminance, a window's its sky's, exceeds the profile's light_min)."""
    if "emitters" not in fv:
        raise CuboidmapsError(None, "labels", "labels made before emitter detection (no faces.*.emitters): "
                                              "label the dataset again")
    boxes = _label_boxes_world(rl, face, [e["box_m"] for e in fv["emitters"]])
    trues, owed, names = [], [], []
    for kind, items in (("light", truth["lights"]), ("window", truth["windows"])):
        for it in items:
            if it["space"] != room_id or it["face"] != face:
                continue
            ent = next(e for e in legend if e["kind"] == kind and e[kind] == it["id"])
            n = seen.get(ent["id"], 0)
            if n < 1:
                continue
            lum = float(np.asarray(it["rgb"] if kind == "light" else it["sky_rgb"]) @ LUM)
            trues.append(_plane_coords(it["corners"], rl, face))
            owed.append(n >= 4 and lum > th.light_min)
            names.append(it["id"])
    return {"dets": [_plane_coords(b, rl, face) for b in boxes], "sunlit": [_sunlit(b.mean(axis=0), truth, room_id)
                                                                      for b in boxes],
            "trues": trues, "owed": owed, "names": names, "where": where}


def viewer_face_scores(dataset: Path, results: dict) -> dict:
    """viewer_face_accuracy (module doc) over every labelled room's passageway viewpoints."""
    right, wrong = 0, []
    for home_id, hl in sorted(results.items()):
        if not hl["rooms"]:
            continue
        hdir = dataset / schema.HOMES_DIR / home_id
        truth, _ = schema.read_json(hdir / TRUTH_JSON)
        true_vf = {(e["passageway"], e["space"]): e["viewer_faces"] for e in truth["sees"] if "viewer_faces" in e}
        true_yaw = {s["id"]: float((s.get("cuboid") or {}).get("yaw", 0.0)) for s in truth["spaces"]}
        home, _ = lb.labelled_plan(hdir, hl)
        for room_id, rl in sorted(hl["rooms"].items()):
            cuboid = cb.RoomCuboid.from_json(rl["cuboid"], room_id)
            tc = cb.RoomCuboid(room_id, (0.0, 0.0), true_yaw.get(room_id, 0.0), 1.0, 1.0, 0.0, 1.0, "truth")
            for pid, _, fwd in lb.viewpoints(home, room_id, cuboid):
                tv = true_vf.get((pid, room_id))
                if pid is None or tv is None:
                    continue
                vf = cb.viewer_faces(cuboid, fwd)
                ok = all(float(cuboid.outward_normal(vf[k]) @ tc.outward_normal(tv[k])) > np.sqrt(0.5)
                         for k in ("front", "back", "left", "right"))
                right += ok
                if not ok:
                    wrong.append(f"{home_id}/{room_id}/{pid}")
    n = right + len(wrong)
    return {"viewer_face_accuracy": right / n if n else None, "viewer_faces_scored": n,
            "viewer_faces_wrong": wrong[:20]}


def check_dataset(dataset: Path, out: Path, results: dict) -> dict:
    meta = schema.load_dataset_meta(dataset)
    th = meta.thresholds
    ious, mious, dims = [], [], []
    tp = fp_ = sun = 0
    owed_found, owed_missed, vis_found, vis_missed = [], [], [], []
    strength_err, ambient_err = [], []
    emitter_faces = []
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
                for i in _lights_in_view_unmasked(truth, legend, room_id, pdir, tmask):
                    seen_lights.setdefault(pid, {})[i] = 1
            for face, fv in rl["faces"].items():
                if fv["ambient"] is not None and face in true_amb and true_amb[face][1]:
                    ta = true_amb[face][0] / true_amb[face][1]
                    if ta > 0:
                        ambient_err.append(abs(fv["ambient"]["scalar"] - ta) / ta)
                if fv.get("source_pano") is not None:
                    emitter_faces.append(_emitter_face(rl, face, fv, seen_lights.get(fv["source_pano"], {}),
                                                       truth, legend, room_id, th, f"{home_id}/{room_id}/{face}"))
                if face not in lb.LIT_FACES or fv.get("light") is None:
                    continue
                # the face's lights are fused over the room's panoramas (label.fuse_face_lights):
                # a true emitter is shown with the most pixels any of them gives it, and is owed
                # when it is big enough for the thesis's rule in one of them (>= min_light_fraction
                # of the face's pixels in that panorama). Every window
                # shown may be matched (a detection inside a window is light through it: the
                # sun, a bright sky), but only windows whose sky is above light_min are owed.
                seen, seen_ratio = {}, {}
                for pid, ids in seen_lights.items():
                    fpx = face_pixels.get((pid, face), 0)
                    for i, n_px in ids.items():
                        if n_px > seen.get(i, 0):
                            seen[i] = n_px
                        if fpx and n_px / fpx > seen_ratio.get(i, 0.0):
                            seen_ratio[i] = n_px / fpx
                trues = []
                for li in truth["lights"]:
                    if li["space"] == room_id and li["face"] == face:
                        ent = next(e for e in legend if e["kind"] == "light" and e["light"] == li["id"])
                        n = seen.get(ent["id"], 0)
                        lum = float(np.asarray(li["rgb"]) @ LUM)
                        if n >= 4:
                            trues.append((_plane_coords(li["corners"], rl, face), lum,
                                          lum > th.light_min and seen_ratio.get(ent["id"], 0.0) >= th.min_light_fraction))
                for w in truth["windows"]:
                    sky = float(np.asarray(w["sky_rgb"]) @ LUM)
                    if w["space"] == room_id and w["face"] == face:
                        ent = next(e for e in legend if e["kind"] == "window" and e["window"] == w["id"])
                        n = seen.get(ent["id"], 0)
                        if n >= 4:
                            trues.append((_plane_coords(w["corners"], rl, face), sky,
                                          sky > th.light_min and seen_ratio.get(ent["id"], 0.0) >= th.min_light_fraction))
                boxes = _label_boxes_world(rl, face)
                dets = [_plane_coords(b, rl, face) for b in boxes]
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
    strict = score_emitters(emitter_faces)
    missed = [f"{f['where']}/{f['names'][j]}" for f in emitter_faces
              for j in set(range(len(f["trues"]))) - {t for _, t in match_one_to_one(f["dets"], f["trues"])}
              if f["owed"][j]]
    return {
        "floorplan_iou": float(np.mean(ious)) if ious else None,
        "segmentation_miou": float(np.mean(mious)) if mious else None,
        # headline: emitter detection, one to one, every visible emitter (score_emitters)
        **strict,
        "lights_missed": sorted(missed),
        # the thesis's labelling rule (its lights on the lit faces; sun patches forgiven, a box may
        # account for several true lights, recall over the lights the rule can see), beside
        "thesis_rule": {
            "light_precision": (tp + sun) / (tp + sun + fp_) if tp + sun + fp_ else None,
            "light_precision_emitters_only": tp / (tp + sun + fp_) if tp + sun + fp_ else None,
            "light_recall": len(owed_found) / (len(owed_found) + len(owed_missed)) if owed_found or owed_missed else None,
            "light_recall_all_visible": len(vis_found) / (len(vis_found) + len(vis_missed)) if vis_found or vis_missed else None,
            "lights_true_positive": tp, "lights_sun_patches": sun, "lights_false_positive": fp_,
            "lights_missed": ["/".join(map(str, k)) for k in owed_missed],
            "lights_missed_below_thesis_rule": len(vis_missed) - len(owed_missed),
        },
        "strength_rel_error_median": med(strength_err),
        "ambient_rel_error_median": med(ambient_err),
        "dimension_error_median_m": med(dims),
        **viewer_face_scores(dataset, results),
        "targets": {"segmentation_miou": ">= 0.95", "light_precision": ">= 0.95", "light_recall": ">= 0.9",
                    "dimension_error_median_m": "<= 0.05", "viewer_face_accuracy": ">= 0.98"},
        "per_home": per_home,
    }
