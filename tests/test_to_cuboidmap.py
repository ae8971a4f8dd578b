"""A labels.parquet row as a CuboidMap: rendered at the camera's point, its light lands where the
panorama shows the real one, from any viewpoint of the room."""
import numpy as np
import pandas as pd
import pytest

from cuboidmaps import hdrio
from cuboidmaps.cuboidmap import render_envmap
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.labeling.label_stage import label_dataset
from cuboidmaps.labeling.to_cuboidmap import cuboidmap_from_row
from cuboidmaps.testing import make_tiny_dataset


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    root = make_tiny_dataset(tmp_path_factory.mktemp("cm") / "ds", height=128, width=256)
    label_dataset(root, progress=False)
    return root, pd.read_parquet(root / "derived/labels/labels.parquet")


@pytest.mark.parametrize("viewpoint", ["d0", None])
def test_label_row_renders_the_room_it_labels(table, viewpoint):
    root, df = table
    sel = (df.viewpoint == viewpoint) if viewpoint else df.viewpoint.isna()
    row = df[(df.room == "r0") & sel].iloc[0]
    cmap = cuboidmap_from_row(row)
    env = render_envmap(cmap, (2.0, 1.5, 1.5), 128, 256)  # k0's point and yaw
    pano = hdrio.read_rgb(root / "homes/h0000/panos/k0/rgb.exr")
    a, b = env.mean(-1) > 15000, pano.mean(-1) > 15000
    assert (a & b).sum() / (a | b).sum() > 0.95
    assert np.allclose(env[a].mean(0), [36000, 30000, 24000], rtol=0.05)


def test_row_without_any_ambient_refused(table):
    _, df = table
    row = df.iloc[0].copy()
    for c in row.index:
        if c.endswith(("_ambient_r", "_ambient_g", "_ambient_b")):
            row[c] = None
    with pytest.raises(CuboidmapsError, match="no face of this room has an ambient label"):
        cuboidmap_from_row(row)


def test_demo_stage_compares_label_maps_with_panoramas(tmp_path):
    from cuboidmaps.demo import DemoContext
    from cuboidmaps.metrics.cuboidmap_stage import demo_stage

    ctx = DemoContext(out=tmp_path)
    make_tiny_dataset(ctx.dataset, height=128, width=256)
    label_dataset(ctx.dataset, ctx.out / "labels", progress=False)
    res = demo_stage(ctx)
    assert res["panoramas"] == 2 and res["light_mask_iou_mean"] > 0.9
    assert 0 < res["irradiance_rel_l1_median"] < 0.3
