"""Demo stage `cuboidmap`: how well the cuboid from ground-truth labels describes the rooms it
was labelled from. Every labelled room of the first home, as its cuboid map
(`labeling.to_cuboidmap`), is rendered at each of the room's panoramas' cameras and compared with
that panorama. It scores, so it lives in metrics (labelling makes the cuboid, metrics judge it).
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from cuboidmaps import hdrio, schema
from cuboidmaps.cuboidmap import render_envmap
from cuboidmaps.envmap import panorama_as_map
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.labeling.to_cuboidmap import cuboidmap_from_row

from .temporal import frame_errors

def demo_stage(ctx) -> dict:
    """Demo stage: every labelled room of the first home as its cuboid map (from labels.parquet,
    the room's own frame), rendered at each of the room's panoramas' cameras and compared with
    that panorama: light-mask IoU (pixels above the dataset's light_min) and the relative L1 of
    the map and of diffuse irradiance (metrics.temporal.frame_errors). This is what the cuboid
    from labels gets right and wrong about the rooms it describes."""

    labels = ctx.out / "labels"
    table = pd.read_parquet(labels / "labels.parquet")
    meta = schema.load_dataset_meta(ctx.dataset)
    home_id = sorted(table["home"].unique())[0]
    home = schema.load_home(ctx.dataset / schema.HOMES_DIR / home_id)
    own = table[(table.home == home_id) & table.viewpoint.isna()]
    ious, maps, irr, rooms = [], [], [], 0
    for ref in home.panoramas:
        rows = own[own.room == ref.room]
        if not len(rows):
            continue
        try:
            cmap = cuboidmap_from_row(rows.iloc[0])
        except CuboidmapsError:
            continue
        pdir = ctx.dataset / schema.HOMES_DIR / home_id / schema.PANOS_DIR / ref.id
        pano = hdrio.read_rgb(pdir / schema.RGB_EXR)
        pose = schema.load_pose(pdir)
        h, w = pano.shape[:2]
        yaw = math.atan2(pose[1, 0], pose[0, 0])
        env = render_envmap(cmap, pose[:3, 3], h, w, yaw=yaw)
        # the panorama in the map's level frame: a hand-held capture is tilted by a few degrees
        pano = panorama_as_map(pano, pose, h, w, yaw)
        lum = np.asarray([0.2126, 0.7152, 0.0722], np.float32)
        a, b = env @ lum > meta.thresholds.light_min, pano @ lum > meta.thresholds.light_min
        if (a | b).any():
            ious.append(float((a & b).sum() / (a | b).sum()))
        fe = frame_errors([env], [pano])
        maps.append(fe["map_error_mean"])
        irr.append(fe["irradiance_error_mean"])
        rooms += 1
    return {"home": home_id, "panoramas": rooms,
            "light_mask_iou_mean": round(float(np.mean(ious)), 4) if ious else None,
            "map_rel_l1_median": round(float(np.median(maps)), 4) if maps else None,
            "irradiance_rel_l1_median": round(float(np.median(irr)), 4) if irr else None}
