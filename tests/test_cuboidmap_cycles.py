"""The cuboid map against Cycles: an emission-only render of the same cuboid (faces emitting their
ambient, lights their strength) from the same points with the same equirect camera matches
render_envmap. It pins the geometry, the face and light conventions and the camera frame."""
import numpy as np
import pytest

from cuboidmaps import blender, hdrio
from cuboidmaps import conventions as cv
from cuboidmaps.cuboidmap import CuboidMap, Light, render_envmap


def scene():
    # distinct RGB per face (a swapped channel or face shows), lights on three faces, a yawed box
    amb = {f: (100.0 * (i + 1), 150.0 * (i + 1) % 700 + 50, 80.0 + 40 * i) for i, f in enumerate(cv.FACE_NAMES)}
    return CuboidMap(centre=(1.0, 2.0, 1.35), yaw=0.3, size=(4.5, 3.0, 2.7), ambient=amb, lights=(
        Light("ceiling", (0.3, -0.2), (1.0, 0.8), (20000.0, 18000.0, 15000.0)),
        Light("wall_ymax", (0.5, 0.1), (1.5, 1.2), (15000.0, 14000.0, 13000.0)),
        Light("wall_xmin", (0.0, 0.3), (0.4, 0.3), (30000.0, 30000.0, 30000.0))))


@pytest.mark.slow
def test_cycles_emission_render_matches(tmp_path):
    m = scene()
    H, W, yaw = 64, 128, 0.5
    # two views whose light masks are hundreds of pixels (a mask of ~100 pixels has ~2 pixels
    # within noise of half coverage, and IoU >= 0.98 then measures noise, not geometry)
    pts = [m.to_world([0.6, -0.4, 0.2]), m.to_world([-0.8, 0.6, 0.1])]
    res = blender.run_job("cuboidmaps.cuboidmap_blender:render_cuboid_frames",
                          dict(cuboid=m.to_json(), points=[p.tolist() for p in pts], out_dir=str(tmp_path),
                               width=W, height=H, samples=64, yaw=yaw), timeout=300)
    for pt, path in zip(pts, res["frames"]):
        cyc = hdrio.read_rgb(path)
        ours = render_envmap(m, pt, H, W, yaw=yaw)
        assert cyc.shape == ours.shape
        # lights: where more than half a pixel is a light, in both
        thr = 7000.0
        lm_c, lm_o = cyc.max(-1) > thr, ours.max(-1) > thr
        iou = (lm_c & lm_o).sum() / (lm_c | lm_o).sum()
        assert lm_c.sum() > 300 and iou >= 0.98
        rel = np.abs(ours - cyc).sum(-1) / np.abs(cyc).sum(-1)
        # away from edges Cycles returns exactly the emitted values, and so do we
        assert np.median(rel) < 1e-5
        # edge pixels: Cycles' 64-sample box-filtered estimate of the same coverage
        assert rel.mean() < 0.01 and np.quantile(rel, 0.99) < 0.1
        assert np.abs(ours - cyc).sum() / np.abs(cyc).sum() < 0.01
