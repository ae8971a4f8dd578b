"""Queries: where in the destination space a method must say what the light is.

Two kinds, both built from pairs.parquet and the raw dataset only (never the generator's truth):

- **Evaluation queries** (`make_queries`, `queries.parquet`): for each pair of a split, `per_pair`
  insertion points on the destination room's floor, lit differently (thesis §4.2.3: the first point
  drawn with a seed from the floor cells the destination panorama sees, the second the visible cell
  farthest from it, and so on: farthest-point sampling), each with a perspective camera at the
  destination panorama's centre looking at the object. The object is a sphere-sized object of
  radius `object_radius` resting on the floor, so its centre (the map's point) is
  floor_z + radius.
- **Training queries** (`training_queries`): one per pair at the destination panorama's camera
  centre, where the true environment map is that panorama itself (`dest_pano_envmap`): the
  training targets of every map-predicting method, with no extra rendering.

Columns of queries.parquet: query_id, home, source, passageway, dest_room, dest_pano, split,
difficulty, spot (0, 1, ... within the pair), point_x, point_y, point_z (object centre, world
metres), floor_z, object_radius (m), cam_x, cam_y, cam_z (camera centre, m), cam_yaw, cam_pitch,
cam_fov (radians; yaw from world +x towards +y, pitch up from the horizon).
"""
from __future__ import annotations

import math
import zlib
from pathlib import Path

import numpy as np
import pandas as pd

from cuboidmaps import durable
from cuboidmaps import conventions as cv
from cuboidmaps import hdrio, schema
from cuboidmaps.errors import CuboidmapsError, UsageError

from .method import Query

PAIRS_PARQUET = "pairs.parquet"
QUERIES_PARQUET = "queries.parquet"
PAIR_KEY = ("home", "source", "passageway", "dest_room")
COLUMNS = ("query_id", "home", "source", "passageway", "dest_room", "dest_pano", "split", "difficulty", "spot",
           "point_x", "point_y", "point_z", "floor_z", "object_radius", "cam_x", "cam_y", "cam_z",
           "cam_yaw", "cam_pitch", "cam_fov")

#: Object radius (m): a 40 cm object, the size of the thesis's inserted objects on the floor.
OBJECT_RADIUS_M = 0.2
#: Floor cells are this far apart (m) and at least WALL_MARGIN_M from every wall of the room.
GRID_STEP_M = 0.2
WALL_MARGIN_M = 0.45
#: The object stays between these distances (m, horizontal) of the destination camera: nearer, the
#: camera would be inside or on top of it; farther, it covers a few pixels.
MIN_CAMERA_DIST_M = 0.8
MAX_CAMERA_DIST_M = 5.0
#: A floor point is visible when the destination depth towards it reaches it within this (m).
VISIBLE_TOL_M = 0.05
CAMERA_FOV = math.radians(60.0)
#: Queries the demo evaluates per preset (every stage that uses queries takes this subset, chosen
#: once by the predict stage): 12 lets a paired test of 28 method pairs reach significance under
#: Holm's correction (the smallest exact two-sided Wilcoxon p at n = 12 is 2 / 4096).
DEMO_QUERIES = {"tiny": 4, "demo": 12}


def read_pairs(pairs_dir: str | Path) -> pd.DataFrame:
    """pairs_dir/pairs.parquet, refused with a clear error when absent."""
    path = Path(pairs_dir) / PAIRS_PARQUET
    if not path.is_file():
        raise UsageError(path, "pairs", "no pairs.parquet here: run `cuboidmaps pair DATASET` first")
    df = pd.read_parquet(path)
    missing = [c for c in (*PAIR_KEY, "dest_pano", "split", "difficulty", "crop_ldr", "crop_hdr") if c not in df]
    if missing:
        raise CuboidmapsError(path, "columns", f"missing {missing}: not a pairs table of this version")
    return df


def pair_id(row) -> str:
    return "-".join(str(row[k]) for k in PAIR_KEY)


def _inside(poly: np.ndarray, pts: np.ndarray, margin: float) -> np.ndarray:
    """Points (N, 2) inside the closed polygon (M, 2) and at least `margin` from every edge."""
    from matplotlib.path import Path as MplPath

    ok = MplPath(poly).contains_points(pts)
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(((pts[:, None, :] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0, 1)
    dist = np.linalg.norm(pts[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=-1).min(axis=1)
    return ok & (dist >= margin)


def _visible(points: np.ndarray, cam_pose: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Which world points (N, 3) the panorama (pose, depth (H, W)) sees unoccluded."""
    rel = points - cam_pose[:3, 3]
    dist = np.linalg.norm(rel, axis=1)
    d_pano = cv.rotate(rel / dist[:, None], cam_pose[:3, :3].T)
    x, y = cv.direction_to_pixel(d_pano, depth.shape[0], depth.shape[1])
    # nearest pixel and its neighbours: a floor seen at a grazing angle must not fail on the grid
    h, w = depth.shape
    best = np.full(len(points), -np.inf)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            yy = np.clip(np.floor(y).astype(int) + dy, 0, h - 1)
            xx = (np.floor(x).astype(int) + dx) % w
            best = np.maximum(best, np.nan_to_num(depth[yy, xx], posinf=1e9))
    return best >= dist - VISIBLE_TOL_M


def floor_points(room: schema.Room, cam_pose: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(N, 2) floor cells of `room` the destination panorama sees, at wall and camera margins."""
    x0, y0, x1, y1 = room.bbox
    xs = np.arange(x0 + WALL_MARGIN_M, x1 - WALL_MARGIN_M + 1e-9, GRID_STEP_M)
    ys = np.arange(y0 + WALL_MARGIN_M, y1 - WALL_MARGIN_M + 1e-9, GRID_STEP_M)
    if len(xs) == 0 or len(ys) == 0:
        return np.zeros((0, 2))
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    pts = pts[_inside(np.asarray(room.polygon, dtype=np.float64), pts, WALL_MARGIN_M)]
    horiz = np.linalg.norm(pts - cam_pose[:2, 3], axis=1)
    pts = pts[(horiz >= MIN_CAMERA_DIST_M) & (horiz <= MAX_CAMERA_DIST_M)]
    if len(pts) == 0:
        return pts
    floor = np.column_stack([pts, np.full(len(pts), room.floor_z)])
    centre = floor + [0.0, 0.0, OBJECT_RADIUS_M]
    return pts[_visible(floor, cam_pose, depth) & _visible(centre, cam_pose, depth)]


def farthest_points(pts: np.ndarray, k: int, rng: np.random.Generator) -> list[int]:
    """Indices of k points: the first drawn by rng, each next the one farthest from those chosen."""
    if len(pts) == 0:
        return []
    chosen = [int(rng.integers(len(pts)))]
    d = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    while len(chosen) < min(k, len(pts)):
        nxt = int(np.argmax(d))
        chosen.append(nxt)
        d = np.minimum(d, np.linalg.norm(pts - pts[nxt], axis=1))
    return chosen


def look_at(cam: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """(yaw, pitch) radians of the direction from cam to target (world)."""
    d = target - cam
    return math.atan2(d[1], d[0]), math.atan2(d[2], math.hypot(d[0], d[1]))


def make_queries(dataset: str | Path, pairs_dir: str | Path, *, split: str | None = "test", per_pair: int = 2,
                 seed: int = 0) -> pd.DataFrame:
    """Evaluation queries of the pairs of `split` (None: every pair). Returns the queries table
    (COLUMNS), sorted by query_id; a pair whose destination panorama sees no free floor cell gets
    no query and is listed in `df.attrs["skipped"]`. Same inputs and seed, same table."""
    if per_pair < 1:
        raise UsageError(None, "--per-pair", f"must be >= 1, got {per_pair}")
    root = Path(dataset)
    pairs = read_pairs(pairs_dir)
    if split is not None:
        pairs = pairs[pairs["split"] == split]
    rows, skipped, homes, depths = [], [], {}, {}
    for row in sorted(pairs.to_dict("records"), key=pair_id):
        hid = str(row["home"])
        if hid not in homes:
            homes[hid] = schema.load_home(root / schema.HOMES_DIR / hid)
        room = homes[hid].rooms().get(str(row["dest_room"]))
        pdir = root / schema.HOMES_DIR / hid / schema.PANOS_DIR / str(row["dest_pano"])
        if pdir not in depths:
            depths[pdir] = (schema.load_pose(pdir), hdrio.read_depth(pdir / schema.DEPTH_EXR, allow_nonfinite=True))
        pose, depth = depths[pdir]
        pts = floor_points(room, pose, depth) if room is not None else np.zeros((0, 2))
        key = pair_id(row)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(key.encode())]))
        chosen = farthest_points(pts, per_pair, rng)
        if not chosen:
            skipped.append(key)
            continue
        cam = pose[:3, 3].astype(np.float64)
        for spot, i in enumerate(chosen):
            centre = np.array([pts[i, 0], pts[i, 1], room.floor_z + OBJECT_RADIUS_M])
            yaw, pitch = look_at(cam, centre)
            rows.append({"query_id": f"{key}-q{spot}", **{k: str(row[k]) for k in PAIR_KEY},
                         "dest_pano": str(row["dest_pano"]), "split": str(row["split"]),
                         "difficulty": str(row["difficulty"]), "spot": spot,
                         "point_x": round(float(centre[0]), 6), "point_y": round(float(centre[1]), 6),
                         "point_z": round(float(centre[2]), 6), "floor_z": float(room.floor_z),
                         "object_radius": OBJECT_RADIUS_M, "cam_x": float(cam[0]), "cam_y": float(cam[1]),
                         "cam_z": float(cam[2]), "cam_yaw": round(yaw, 9), "cam_pitch": round(pitch, 9),
                         "cam_fov": CAMERA_FOV})
    df = pd.DataFrame(rows, columns=list(COLUMNS))
    df.attrs["skipped"] = skipped
    return df


def select_queries(df: pd.DataFrame, n: int | None, seed: int = 0) -> pd.DataFrame:
    """A seeded subset of n queries with Easy and Hard both (as evenly as they exist), whole
    pairs kept together where n allows (the two spots of a pair light an object differently);
    None or n >= len: all. Sorted by query_id."""
    if n is None or n >= len(df):
        return df.sort_values("query_id").reset_index(drop=True)
    rng = np.random.default_rng(seed)
    pair_cols = list(PAIR_KEY)
    groups = {d: [g for _, g in sub.groupby(pair_cols, sort=True)] for d, sub in df.groupby("difficulty", sort=True)}
    for d in groups:
        rng.shuffle(groups[d])
    chosen, k = [], 0
    order = sorted(groups)
    while sum(len(g) for g in chosen) < n and any(groups.values()):
        d = order[k % len(order)]
        k += 1
        if groups[d]:
            chosen.append(groups[d].pop(0))
    out = pd.concat(chosen).sort_values("query_id")
    return out.head(n).sort_values("query_id").reset_index(drop=True) if len(out) > n else out.reset_index(drop=True)


def write_queries(path: str | Path, df: pd.DataFrame) -> Path:
    """Writes the table atomically (temporary name, then rename)."""
    path = Path(path)
    with durable.atomic_path(path) as tmp:  # fsynced, renamed; removed on failure
        df.to_parquet(tmp, index=False)
    return path


def read_queries(path: str | Path) -> pd.DataFrame:
    path = Path(path)
    if not path.is_file():
        raise UsageError(path, "queries", "no such queries table")
    df = schema.read_table(path, COLUMNS, "queries")
    if df["query_id"].duplicated().any():
        raise CuboidmapsError(path, "query_id", f"duplicated: {sorted(df.loc[df.query_id.duplicated(), 'query_id'])[:3]}")
    return df


def to_query_objects(df: pd.DataFrame, dataset: str | Path, pairs_dir: str | Path) -> list[Query]:
    """The Query of each queries-table row, joined to its pairs.parquet row."""
    pairs = read_pairs(pairs_dir)
    by_key = {pair_id(r): r for r in pairs.to_dict("records")}
    out = []
    for q in df.to_dict("records"):
        key = pair_id(q)
        if key not in by_key:
            raise CuboidmapsError(Path(pairs_dir) / PAIRS_PARQUET, "pairs",
                                  f"query {q['query_id']}: no pair {key} (queries made from another pairs table?)")
        out.append(Query(str(q["query_id"]), Path(dataset), Path(pairs_dir), by_key[key],
                         (float(q["point_x"]), float(q["point_y"]), float(q["point_z"])), extra=q))
    return out


def training_queries(dataset: str | Path, pairs_dir: str | Path, split: str = "train") -> list[Query]:
    """One Query per pair of `split` at its destination panorama's camera centre (sorted by pair
    id); `extra` has "target" (that panorama's rgb.exr) and "target_pose" ((4, 4) list)."""
    root = Path(dataset)
    pairs = read_pairs(pairs_dir)
    out = []
    for row in sorted(pairs[pairs["split"] == split].to_dict("records"), key=pair_id):
        pdir = root / schema.HOMES_DIR / str(row["home"]) / schema.PANOS_DIR / str(row["dest_pano"])
        pose = schema.load_pose(pdir)
        out.append(Query(f"{pair_id(row)}-dest", root, Path(pairs_dir), row, tuple(float(v) for v in pose[:3, 3]),
                         extra={"target": str(pdir / schema.RGB_EXR), "target_pose": pose.tolist()}))
    return out


def dest_pano_envmap(query: Query, height: int, width: int) -> np.ndarray:
    """(height, width, 3) float32: the true map at a training query's point (its destination
    panorama, world-aligned and area-filtered to the size)."""
    from cuboidmaps.envmap import panorama_as_map

    pano = hdrio.read_rgb(query.extra["target"], allow_nonfinite=True)
    pano = np.nan_to_num(pano, nan=0.0, posinf=0.0, neginf=0.0)
    return panorama_as_map(pano, np.asarray(query.extra["target_pose"]), height, width)
