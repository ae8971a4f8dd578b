"""Matterport3D -> the raw format (`cuboidmaps convert matterport3d SRC --out DATASET`).

Source layout (niessner/Matterport, data_organization.md), per house:
    <house>/house_segmentations/<house>.house            levels (L), regions (R), portals and
                                                         panoramas (P), surfaces (S), vertices (V)
    <house>/undistorted_camera_parameters/<house>.conf   intrinsics_matrix and scan lines: depth
                                                         and colour file names, camera-to-world
    <house>/undistorted_color_images/<pano>_i<c>_<y>.jpg  tone-mapped 8-bit colour
    <house>/undistorted_depth_images/<pano>_d<c>_<y>.png  uint16, 0.25 mm along the camera's z
SRC is one house folder or a folder of them. A floor per level, a room per region (its floor
surface's counter-clockwise vertices), a passageway per portal between two converted rooms. Each
panorama's equirect is assembled from its perspective images with the kernel's directions:
every equirect pixel takes the image whose optical axis is nearest its direction. Quirks and
assumptions: docs/converters.md.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from cuboidmaps import conventions as cv
from cuboidmaps import schema
from cuboidmaps.errors import CuboidmapsError, UsageError

from . import common as cm

SOURCE = "matterport3d"
DEPTH_UNITS_PER_M = 4000.0  # 0.25 mm per value
ROOM_KINDS = {"h": "corridor", "c": "closet"}
SKIP_REGION_LABELS = ("Z",)  # junk: reflections, floating points


def find_houses(src: Path) -> list[Path]:
    if not src.is_dir():
        raise UsageError(src, "SRC", "folder not found")
    if (src / "house_segmentations").is_dir():
        return [src]
    houses = sorted(p for p in src.iterdir() if p.is_dir() and (p / "house_segmentations").is_dir())
    if not houses:
        raise UsageError(src, "SRC", "no Matterport3D house here: expected house_segmentations/ in SRC or in its "
                                     "<house>/ folders")
    return houses


def convert(src, out, *, width: int = 1024, hdr: bool = False, progress: bool = True) -> dict:
    """Convert every house of SRC into the dataset `out` (equirects `width` x width / 2), colour
    from the tone-mapped JPEGs, or with `hdr` from the raw HDR images (matterport_hdr_images,
    JPEG XR); returns the report (also written to out/convert_report.json)."""
    if int(width) != width or width < 4 or width % 2:
        raise UsageError(None, "--width", f"must be an even number >= 4, got {width}")
    src, out = Path(src), Path(out)
    houses = find_houses(src)
    if hdr:
        _jpegxr_decoder()  # a missing codec is refused once, before anything is written
    colour_note = ("rgb: the raw HDR images (JPEG XR, linear, unknown absolute scale) resampled through "
                   "their cameras' distortion" if hdr else
                   "rgb: Matterport's tone-mapped 8-bit images decoded as sRGB to linear [0, 1] (LDR)")
    report = cm.begin(out, SOURCE, depth_source="sensor", options={"width": int(width), "hdr": bool(hdr)},
                      ldr=not hdr,
                      notes=[colour_note,
                             "depth: the depth cameras' z distance turned into distance along the ray; "
                             "0 (no reading) and directions no image covers become inf"])
    return cm.convert_all(houses, out, report, lambda hdir, hid: convert_house(hdir, hid, width=int(width), hdr=hdr,
                                                                               report=report), progress=progress)


# ---------------------------------------------------------------- the .house file
def parse_house(path: Path) -> dict:
    """The lines of a .house file we use: levels, regions, portals, panoramas, surfaces,
    vertices (data_organization.md). Portal and panorama lines both start with P: a panorama
    line has 13 fields (P name index region 0 px py pz 0 0 0 0 0), a portal line 15."""
    if not path.is_file():
        raise CuboidmapsError(path, "", "file not found (the house segmentation: levels, regions, portals)")
    out = {"levels": {}, "regions": {}, "portals": [], "panoramas": [], "surfaces": {}, "vertices": {}}
    for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        t = line.split()
        if not t:
            continue
        try:
            if t[0] == "L":
                out["levels"][int(t[1])] = {"label": t[3]}
            elif t[0] == "R":
                out["regions"][int(t[1])] = {"level": int(t[2]), "label": t[5],
                                             "bbox": [float(v) for v in t[9:15]]}
            elif t[0] == "P" and len(t) == 13:
                out["panoramas"].append({"name": t[1], "region": int(t[3]), "position": [float(v) for v in t[5:8]]})
            elif t[0] == "P":
                out["portals"].append({"index": int(t[1]), "regions": (int(t[2]), int(t[3])), "label": t[4],
                                       "bbox": [float(v) for v in t[5:11]]})
            elif t[0] == "S":
                out["surfaces"][int(t[1])] = {"region": int(t[2]), "normal": [float(v) for v in t[8:11]]}
            elif t[0] == "V":
                out["vertices"].setdefault(int(t[2]), []).append((int(t[1]), [float(v) for v in t[4:7]]))
        except (IndexError, ValueError):
            raise CuboidmapsError(path, f"line {n}", f"unexpected {t[0]} line: {line.strip()[:80]!r}") from None
    return out


def parse_conf(path: Path) -> dict:
    """undistorted_camera_parameters: {pano name: [(colour file, depth file, K (3, 3),
    camera_to_world (4, 4))]}; the canonical camera looks along -z with +y up."""
    if not path.is_file():
        raise CuboidmapsError(path, "", "file not found (the undistorted cameras' intrinsics and poses)")
    cams: dict[str, list] = {}
    k = None
    for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        t = line.split()
        try:
            if t and t[0] == "intrinsics_matrix":
                k = np.array([float(v) for v in t[1:10]]).reshape(3, 3)
            elif t and t[0] == "scan":
                if k is None:
                    raise CuboidmapsError(path, f"line {n}", "scan before any intrinsics_matrix")
                m = np.array([float(v) for v in t[3:19]]).reshape(4, 4)
                pano = t[1].rsplit("_d", 1)[0]
                cams.setdefault(pano, []).append((t[2], t[1], k.copy(), m))
        except ValueError:
            raise CuboidmapsError(path, f"line {n}", f"unexpected line: {line.strip()[:80]!r}") from None
    return cams


# ---------------------------------------------------------------- equirect from perspective images
def equirect_from_views(views, centre, height: int, width: int):
    """Assemble an equirect (world-aligned: the panorama frame is the world's axes) from
    perspective images.

    views: [(rgb (h, w, 3) float32, z-depth (h, w) float32 metres (0 = none), K (3, 3),
    camera_to_world (4, 4))], cameras looking along their -z with +y up, pixel rows counted
    from the bottom (data_organization.md). Each equirect pixel's direction
    (conventions.equirect_directions) goes to the image, among those whose frame holds it,
    whose optical axis is nearest it; colour is sampled bilinearly; depth is the distance from
    `centre` to the point the nearest depth pixel measured (on that pixel's ray). Returns (rgb (H, W, 3) float32,
    depth (H, W) float32: inf where no image covers the direction or its depth is 0)."""
    d = cv.equirect_directions(height, width, dtype=np.float64)
    centre = np.asarray(centre, dtype=np.float64)
    best = _assign(d, [(lambda dd, view=view: _project(view, dd)) for view in views],
                   [-np.asarray(view[3], dtype=np.float64)[:3, 2] for view in views])
    rgb = np.zeros((height, width, 3), np.float32)
    depth = np.full((height, width), np.inf, np.float32)
    for v, (img, zimg, _, m) in enumerate(views):
        mine = best == v
        if not mine.any():
            continue
        x, row, _ = _project(views[v], d[mine])
        xs, rs = x.astype(np.float32), row.astype(np.float32)
        rgb[mine] = cv2.remap(img, xs[None], rs[None], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0]
        # depth: the point the nearest depth pixel measured, on that pixel's own ray (camera
        # frame (x', y', -1) * z), so a z reading becomes exactly the point it stands for
        jc, ic = np.rint(xs).astype(int), np.rint(rs).astype(int)
        z = zimg[ic, jc].astype(np.float64)
        k = views[v][2]
        ray = np.stack([(jc - k[0, 2]) / k[0, 0], ((zimg.shape[0] - 1 - ic) - k[1, 2]) / k[1, 1],
                        -np.ones_like(z)], axis=-1)
        m = np.asarray(m, dtype=np.float64)
        pts = m[:3, 3] + cv.rotate(ray * z[:, None], m[:3, :3])
        depth[mine] = np.where(z > 0, np.linalg.norm(pts - centre, axis=-1), np.inf).astype(np.float32)
    return rgb, depth


def _assign(d, projectors, axes) -> np.ndarray:
    """(H, W) int32: for each direction of d (H, W, 3), the view (index into projectors, each
    `p(d) -> (x, row, inside)`) whose frame holds it and whose optical axis (axes[i], world) is
    nearest it; -1 where none holds it."""
    best = np.full(d.shape[:2], -1, np.int32)
    best_score = np.full(d.shape[:2], -np.inf)
    for v, (proj, axis) in enumerate(zip(projectors, axes)):
        _, _, inside = proj(d)
        score = cv.dot3(d, axis)
        better = inside & (score > best_score)
        best[better] = v
        best_score[better] = score[better]
    return best


def hdr_equirect(views, height: int, width: int) -> np.ndarray:
    """The equirect colour (world axes) of Matterport's raw HDR images.

    views: [(rgb (h, w, 3) float32 linear, intrinsics (width, height, fx, fy, cx, cy, k1, k2,
    p1, p2, k3), camera_to_world (4, 4))] with matterport_camera_intrinsics' distortion and
    matterport_camera_poses' axes (x right, y down, z look, origin top-left). Each direction
    goes to the image whose optical axis (+z) is nearest, sampled bilinearly. Returns
    (H, W, 3) float32; 0 where no image covers the direction."""
    d = cv.equirect_directions(height, width, dtype=np.float64)
    best = _assign(d, [(lambda dd, v=v: _project_distorted(v[1], v[2], dd)) for v in views],
                   [np.asarray(v[2], dtype=np.float64)[:3, 2] for v in views])
    rgb = np.zeros((height, width, 3), np.float32)
    for i, (img, intr, m) in enumerate(views):
        mine = best == i
        if mine.any():
            x, row, _ = _project_distorted(intr, m, d[mine])
            rgb[mine] = cv2.remap(img, x.astype(np.float32)[None], row.astype(np.float32)[None], cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REPLICATE)[0]
    return rgb


def _project_distorted(intr, m, d):
    """Pixel coordinates (x, row) of world directions in a raw Matterport image and whether they
    fall inside it: the distortion of data_organization.md's sample code (k1, k2, k3 radial,
    p1, p2 tangential) applied to the normalised undistorted coordinates."""
    w, h, fx, fy, cx, cy, k1, k2, p1, p2, k3 = (float(v) for v in intr)
    c = cv.rotate(d, np.asarray(m, dtype=np.float64)[:3, :3].T)
    front = c[..., 2] > 1e-9
    zc = np.where(front, c[..., 2], 1.0)
    nx, ny = c[..., 0] / zc, c[..., 1] / zc
    rr = nx * nx + ny * ny
    s = 1.0 + rr * k1 + rr * rr * k2 + rr * rr * rr * k3
    dx = s * nx + p2 * (rr + 2 * nx * nx) + 2 * p1 * nx * ny
    dy = s * ny + p1 * (rr + 2 * ny * ny) + 2 * p2 * nx * ny
    x, row = dx * fx + cx, dy * fy + cy
    # far off-axis directions can fold back into the frame through the polynomial: only those
    # within the frame's undistorted field (rr below the corners') count
    rr_max = max(((0 - cx) / fx) ** 2, ((w - 1 - cx) / fx) ** 2) + max(((0 - cy) / fy) ** 2, ((h - 1 - cy) / fy) ** 2)
    inside = front & (rr <= 1.5 * rr_max) & (x >= 0) & (x <= w - 1) & (row >= 0) & (row <= h - 1)
    return x, row, inside


def _project(view, d):
    """Pixel coordinates (x, row from the top) of world directions d (..., 3) in one view's
    image, and whether they fall inside it (in front of the camera, within the pixel centres)."""
    _, zimg, k, m = view
    c = cv.rotate(d, np.asarray(m, dtype=np.float64)[:3, :3].T)  # camera-frame directions
    front = c[..., 2] < -1e-9
    zc = np.where(front, -c[..., 2], 1.0)
    x = k[0, 0] * c[..., 0] / zc + k[0, 2]
    y_up = k[1, 1] * c[..., 1] / zc + k[1, 2]
    hh, ww = zimg.shape
    row = (hh - 1) - y_up  # the files' rows run from the top; the camera's y from the bottom
    inside = front & (x >= 0) & (x <= ww - 1) & (row >= 0) & (row <= hh - 1)
    return x, row, inside


# ---------------------------------------------------------------- one house
def convert_house(hdir: Path, hid: str, *, width: int, report: cm.Report, hdr: bool = False):
    house_path = hdir / "house_segmentations" / f"{hid}.house"
    house = parse_house(house_path)
    cams = parse_conf(hdir / "undistorted_camera_parameters" / f"{hid}.conf")
    rooms, levels = _rooms(house, house_path, report)
    if not rooms:
        raise CuboidmapsError(house_path, "R", "no region could be converted into a room")
    passageways = _portals(house, house_path, rooms, report)
    panos, refs = {}, []
    for p in house["panoramas"]:
        reg = house["regions"].get(p["region"])
        rid = f"region{p['region']}"
        if reg is None:
            report.skip(house_path, f"P {p['name']}", f"region {p['region']} is not in the file; panorama skipped")
            continue
        try:
            views = _views(hdir, p["name"], cams.get(p["name"], []))
            rgb, depth = equirect_from_views(views, p["position"], width // 2, width)
            if hdr:
                rgb = hdr_equirect(_hdr_views(hdir, p["name"], cams[p["name"]]), width // 2, width)
        except CuboidmapsError as e:
            for q in e.problems:
                report.skip(q.path, q.field, f"{q.message} (panorama {p['name']} skipped)")
            continue
        if np.isinf(depth).all():
            report.skip(house_path, f"P {p['name']}", "no depth reading covers the panorama; skipped")
            continue
        panos[p["name"]] = (rgb, depth, cm.rotation_pose(np.eye(3), p["position"]))
        refs.append({"id": p["name"], "floor": f"level{reg['level']}", "room": rid if rid in rooms else None})
    if not panos:
        raise CuboidmapsError(hdir, "", "no panorama could be converted")
    floors = []
    for li in sorted(levels):
        fid = f"level{li}"
        if not any(r["floor"] == fid for r in refs) and not levels[li]:
            continue
        floors.append({"id": fid, "rooms": [rooms[r] for r in levels[li]],
                       "passageways": [q for q in passageways if q["rooms"][0] in levels[li]], "windows": []})
    used = {f["id"] for f in floors}
    for r in refs:
        if r["floor"] not in used:  # a panorama of a level none of whose regions converted
            floors.append({"id": r["floor"], "rooms": [], "passageways": [], "windows": []})
            used.add(r["floor"])
    home = {"format_version": cv.FORMAT_VERSION, "home_id": hid, "floors": floors, "panoramas": refs}
    return home, panos


def _rooms(house: dict, path: Path, report: cm.Report):
    """{room id: room dict} and {level: [room ids]}: a room per region, its polygon the vertices
    of its (first upward) surface in order, floor at their height, ceiling at the region's top."""
    rooms, levels = {}, {li: [] for li in house["levels"]}
    for ri, reg in sorted(house["regions"].items()):
        where = f"R {ri} ({reg['label']})"
        if reg["label"] in SKIP_REGION_LABELS:
            report.skip(path, where, "region labelled junk (Z); left out")
            continue
        surfs = sorted(si for si, s in house["surfaces"].items() if s["region"] == ri)
        surfs = sorted(surfs, key=lambda si: house["surfaces"][si]["normal"][2] < 0.5)
        verts = [p for _, p in sorted(house["vertices"].get(surfs[0], []))] if surfs else []
        if len(verts) < 3:
            report.skip(path, where, "region has no surface polygon (S and V lines); left out")
            continue
        v = np.asarray(verts)
        floor_z, ceiling_z = round(float(v[:, 2].mean()), 4), round(float(reg["bbox"][5]), 4)
        rid = f"region{ri}"
        room = {"id": rid, "kind": ROOM_KINDS.get(reg["label"], "room"), "polygon": cm.rounded_polygon(v[:, :2]),
                "floor_z": floor_z, "ceiling_z": ceiling_z}
        why = schema.polygon_problem([tuple(p) for p in room["polygon"]])
        if why or not ceiling_z > floor_z:
            report.skip(path, where, f"room polygon unusable ({why or 'ceiling not above floor'}); left out")
            continue
        rooms[rid] = room
        levels.setdefault(reg["level"], []).append(rid)
    return rooms, levels


def _portals(house: dict, path: Path, rooms: dict, report: cm.Report) -> list[dict]:
    """A passageway per portal: its bounding box's long horizontal side, at the box's middle,
    put on the centre line of the wall its two regions share."""
    out = []
    for p in house["portals"]:
        where = f"P portal {p['index']} ({p['label']})"
        ids = [f"region{r}" for r in p["regions"]]
        if not all(i in rooms for i in ids) or ids[0] == ids[1]:
            report.skip(path, where, f"joins regions {p['regions']}, not two converted rooms; left out")
            continue
        x0, y0, z0, x1, y1, z1 = p["bbox"]
        if x1 - x0 >= y1 - y0:
            seg = [(x0, (y0 + y1) / 2), (x1, (y0 + y1) / 2)]
        else:
            seg = [((x0 + x1) / 2, y0), ((x0 + x1) / 2, y1)]
        two = [_room_obj(rooms[i]) for i in ids]
        placed, why = cm.place_passageway(seg, two)
        if placed is None:
            report.skip(path, where, f"portal {why}; left out")
            continue
        s, thick, pair = placed
        lo = max(z0, *(r.floor_z for r in two))
        hi = min(z1, *(r.ceiling_z for r in two))
        if not hi > lo:
            report.skip(path, where, "portal has no height inside both rooms; left out")
            continue
        out.append({"id": f"portal{p['index']}", "kind": "door" if "door" in p["label"].lower() else "arch",
                    "rooms": list(pair), "segment": s, "bottom_z": round(lo, 4), "top_z": round(hi, 4),
                    "thickness": thick})
    return out


def _room_obj(room: dict) -> schema.Room:
    return schema.Room(id=room["id"], kind=room["kind"], polygon=tuple(map(tuple, room["polygon"])),
                       floor_z=room["floor_z"], ceiling_z=room["ceiling_z"])


def _views(hdir: Path, name: str, cams: list):
    if not cams:
        raise CuboidmapsError(hdir / "undistorted_camera_parameters", name, "no scan line for this panorama")
    views = []
    for colour, depth_name, k, m in cams:
        rgb = cm.read_ldr_rgb(hdir / "undistorted_color_images" / colour)
        z = cm.read_image(hdir / "undistorted_depth_images" / depth_name, depth16=True)
        if z.shape != rgb.shape[:2]:
            raise CuboidmapsError(hdir / "undistorted_depth_images" / depth_name, "size",
                                  f"{z.shape[1]}x{z.shape[0]} differs from its colour image's "
                                  f"{rgb.shape[1]}x{rgb.shape[0]}")
        if cv.check_rigid(m, tol=1e-4):
            raise CuboidmapsError(hdir / "undistorted_camera_parameters", depth_name,
                                  f"camera-to-world is not rigid: {cv.check_rigid(m, tol=1e-4)}")
        views.append((rgb, (z.astype(np.float64) / DEPTH_UNITS_PER_M).astype(np.float32), k, m))
    return views


def _jpegxr_decoder():
    """imagecodecs.jpegxr_decode (bytes -> array); CuboidmapsError when imagecodecs is missing."""
    try:
        import imagecodecs
    except ImportError:  # a declared dependency (requirements.lock.in), but an install may lack it
        raise CuboidmapsError(None, "--hdr", "needs the imagecodecs package (JPEG XR decoding)") from None
    return imagecodecs.jpegxr_decode


def _hdr_views(hdir: Path, name: str, cams: list):
    """The raw HDR images of a panorama, one per scan line's camera / yaw: (rgb float32 linear,
    intrinsics (11,), camera_to_world (4, 4)). Pose and intrinsics file names are tried with
    and without the underscore before the indices (`_pose_0_1` / `_pose0_1`)."""
    decode = _jpegxr_decoder()
    out = []
    for _, depth_name, _, _ in cams:
        cam, yaw = depth_name.rsplit("_d", 1)[1].split(".")[0].split("_")
        path = hdir / "matterport_hdr_images" / f"{name}_j{cam}_{yaw}.jxr"
        if not path.is_file():
            raise CuboidmapsError(path, "", "file not found (the raw HDR image)")
        try:
            img = np.asarray(decode(path.read_bytes()), dtype=np.float32)
        except Exception as e:  # the codec raises its own error types on damage
            raise CuboidmapsError(path, "", f"cannot be decoded as JPEG XR ({e})") from None
        if img.ndim != 3 or img.shape[2] < 3 or not np.isfinite(img).all():
            raise CuboidmapsError(path, "", f"expected finite RGB values, got shape {img.shape}")
        intr = _first_file(hdir / "matterport_camera_intrinsics", (f"{name}_intrinsics_{cam}.txt",
                                                                    f"{name}_intrinsics{cam}.txt"))
        pose = _first_file(hdir / "matterport_camera_poses", (f"{name}_pose_{cam}_{yaw}.txt",
                                                              f"{name}_pose{cam}_{yaw}.txt"))
        k = cm.read_text_numbers(intr, 11)
        m = cm.read_text_numbers(pose, 16).reshape(4, 4)
        if (int(k[0]), int(k[1])) != img.shape[1::-1]:
            raise CuboidmapsError(intr, "width height", f"{int(k[0])}x{int(k[1])} differs from the HDR image's "
                                                        f"{img.shape[1]}x{img.shape[0]}")
        if cv.check_rigid(m, tol=1e-4):
            raise CuboidmapsError(pose, "", f"camera-to-global is not rigid: {cv.check_rigid(m, tol=1e-4)}")
        out.append((np.maximum(img[..., :3], 0), k, m))
    return out


def _first_file(folder: Path, names) -> Path:
    for n in names:
        if (folder / n).is_file():
            return folder / n
    raise CuboidmapsError(folder / names[0], "", "file not found")
