"""NI++ (baselines/ni): the mesh warp against analytic box rooms, the z-buffer, the seam and the
poles, the cleaning of stretched triangles, the partial convolutions, and train + predict."""
from pathlib import Path

import numpy as np
import pytest
import torch

from cuboidmaps import conventions as cv
from cuboidmaps import geometry, testing
from cuboidmaps.baselines import training
from cuboidmaps.baselines.method import get
from cuboidmaps.baselines.ni import method as nim
from cuboidmaps.baselines.ni import net
from cuboidmaps.baselines.ni import warp as wp
from cuboidmaps.errors import CuboidmapsError, UsageError

ROOM = ((0.0, 0.0, 0.0), (4.0, 3.0, 2.6))
#: A room behind ROOM's x = 4 wall, seen through a door in it (a depth edge all round the door).
BEHIND = ((4.0, 0.0, 0.0), (7.0, 3.0, 2.6))
DOOR = (1, (4, 1.0, 0.0), (4, 1.9, 2.1), BEHIND)


def texture(p):
    """A colour fixed to the surface point (so it is the same from any viewpoint), > 0."""
    return np.stack([1000 + 300 * np.sin(2 * p[..., 0]) + 100 * p[..., 2],
                     900 + 250 * np.cos(3 * p[..., 1]) + 50 * p[..., 0],
                     800 + 200 * np.sin(p[..., 0] + p[..., 1] + p[..., 2])], axis=-1).astype(np.float32)


def textured_view(pose, height, width, openings=()):
    """(rgb, depth) of a panorama with pose `pose` in ROOM (+ openings): depth exact, colour
    the surface texture at the hit point."""
    _, depth = testing.box_panorama(*ROOM, pose, height, width, openings=openings)
    o, d = geometry.equirect_rays(height, width, pose, dtype=np.float64)
    hit = o + d * np.where(np.isfinite(depth), depth, np.nan)[..., None]
    return texture(hit), depth


def relative_error(a, b):
    return np.abs(a - b).mean(axis=-1) / np.abs(b).mean(axis=-1)


def test_warp_to_own_centre_reproduces_the_panorama():
    pose = cv.pose_from_position_yaw((2.0, 1.5, 1.5), 0.6)
    rgb, depth = testing.box_panorama(*ROOM, pose, 64, 128)
    w = wp.mesh_warp(wp.build_mesh(depth, pose), rgb, pose, pose[:3, 3], 64, 128)
    assert w.mask.all() and w.coverage() == pytest.approx(1.0)
    # world-aligned: the box panorama's colour is 500 + 400 |d| of the world direction
    truth = (500.0 + 400.0 * np.abs(cv.equirect_directions(64, 128, dtype=np.float64))).astype(np.float32)
    assert np.median(relative_error(w.rgb, truth)) < 2e-3
    o, d = geometry.equirect_rays(64, 128, dtype=np.float64)
    _, t_exit, _, _ = geometry.ray_box(pose[:3, 3], d, *ROOM)
    np.testing.assert_allclose(w.depth, t_exit, rtol=2e-2)


def test_moved_point_sees_the_analytic_map_where_covered():
    pose = cv.pose_from_position_yaw((2.0, 1.5, 1.5), 0.3)
    rgb, depth = textured_view(pose, 128, 256)
    point = np.array([2.9, 0.9, 1.0])
    w = wp.mesh_warp(wp.build_mesh(depth, pose), rgb, pose, point, 128, 256)
    truth, true_depth = textured_view(cv.pose_from_position_yaw(point, 0.0), 128, 256)
    assert w.coverage() > 0.95  # a convex room: the source saw everything but grazing walls
    err = relative_error(w.rgb[w.mask], truth[w.mask])
    assert np.median(err) < 1e-3 and np.percentile(err, 99) < 1e-2
    # the grid cuts the room's corners with chords: a few pixels there are a little nearer
    depth_err = np.abs(w.depth[w.mask] / true_depth[w.mask] - 1)
    assert np.percentile(depth_err, 95) < 1e-3 and depth_err.max() < 0.1


def test_triangles_across_a_depth_edge_are_removed_not_smeared():
    pose = cv.pose_from_position_yaw((2.0, 1.5, 1.3), 0.0)
    rgb, depth = textured_view(pose, 128, 256, openings=[DOOR])
    point = np.array([3.0, 0.6, 1.3])  # sideways of the door: sees behind its jambs
    truth, _ = textured_view(cv.pose_from_position_yaw(point, 0.0), 128, 256, openings=[DOOR])
    bad = {}
    for clean in (True, False):
        mesh = wp.build_mesh(depth, pose, wp.MeshOptions(clean=clean))
        w = wp.mesh_warp(mesh, rgb, pose, point, 128, 256)
        bad[clean] = int((relative_error(w.rgb[w.mask], truth[w.mask]) > 0.05).sum())
        if clean:
            assert mesh.metadata["removed_stretched"] > 0
            # no face joins the near wall to the room behind
            d = np.linalg.norm(mesh.triangles - pose[:3, 3], axis=-1)
            assert (d.max(1) - d.min(1) <= mesh.metadata["options"].threshold * d.min(1) + 1e-9).all()
    assert bad[True] < 10 < bad[False] // 4


def test_a_surface_seen_from_behind_occludes_without_colour():
    pose = cv.pose_from_position_yaw((2.0, 1.5, 1.5), 0.0)
    rgb, depth = textured_view(pose, 64, 128)
    mesh = wp.build_mesh(depth, pose)
    outside = np.array([5.0, 1.5, 1.5])  # beyond the x = 4 wall: it sees that wall's back
    w = wp.mesh_warp(mesh, rgb, pose, outside, 64, 128)
    ras = wp.rasterize(np.asarray(mesh.triangles), outside, 64, 128)
    assert ras.mask.sum() > 1000 and not w.mask.any()
    # and the walls behind it stay hidden: every hit is on the x = 4 wall (or the chords that
    # cut its corners)
    assert (ras.hit[ras.mask][:, 0] > 3.8).all()


def test_zbuffer_keeps_the_nearest_surface_whatever_the_order():
    near = [[2, -1, -1], [2, 1, -1], [2, 0, 1]]
    far = [[5, -3, -3], [5, 3, -3], [5, 0, 3]]
    for faces in ([far, near], [near, far]):
        verts = np.array(faces, dtype=float).reshape(-1, 3)
        ras = wp.rasterize(verts.reshape(2, 3, 3), np.zeros(3), 32, 64)
        d = cv.equirect_directions(32, 64, dtype=np.float64)[16, 32]  # next to +x
        assert ras.depth[16, 32] == pytest.approx(2.0 / d[0], rel=1e-12)
        assert ras.face[16, 32] == (1 if faces[0] is far else 0)
        alone = [wp.rasterize(np.array([t], float), np.zeros(3), 32, 64) for t in (near, far)]
        overlap = alone[0].mask & alone[1].mask
        assert overlap.sum() > 20
        np.testing.assert_array_equal(ras.depth, np.minimum(alone[0].depth, alone[1].depth))


def test_seam_and_pole_are_covered_exactly():
    # a wall behind the point (x = -2: the seam is the -x direction) and a ceiling (z = 1)
    wall = np.array([[-2, -1, -1], [-2, 1, -1], [-2, 1, 0.5], [-2, -1, 0.5]], float)
    ceiling = np.array([[-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
    verts = np.concatenate([wall, ceiling])
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    ras = wp.rasterize(verts[faces], np.zeros(3), 64, 128)
    d = cv.equirect_directions(64, 128, dtype=np.float64)
    # seam: columns 0 and 127 at the horizon both see the wall at distance 2 / |d_x|
    for col in (0, 1, 126, 127):
        assert ras.mask[32, col]
        assert ras.depth[32, col] == pytest.approx(2.0 / abs(d[32, col, 0]), rel=1e-9)
    # pole: the whole top row sees the ceiling, at 1 / d_z
    assert ras.mask[0].all()
    np.testing.assert_allclose(ras.depth[0], 1.0 / d[0, :, 2], rtol=1e-9)
    # and exactly the pixels whose rays hit the square: ceiling rows within the 45-degree cone
    inside = (np.abs(d[..., 0] / d[..., 2]) <= 1) & (np.abs(d[..., 1] / d[..., 2]) <= 1) & (d[..., 2] > 0)
    assert (ras.mask[:20] == inside[:20]).all()


def test_splat_to_own_centre_is_the_panorama_and_leaves_holes_when_moved():
    pose = cv.pose_from_position_yaw((2.0, 1.5, 1.5), 0.0)
    rgb, depth = textured_view(pose, 64, 128)
    s = wp.splat(rgb, depth, pose, pose[:3, 3], 64, 128)
    assert s.mask.all()
    np.testing.assert_array_equal(s.rgb, rgb)
    point = np.array([2.9, 0.9, 1.0])
    moved = wp.splat(rgb, depth, pose, point, 64, 128)
    mesh = wp.mesh_warp(wp.build_mesh(depth, pose), rgb, pose, point, 64, 128)
    assert moved.coverage() < mesh.coverage() - 0.1


def test_mesh_grid_is_closed_and_counts():
    faces = wp.grid_faces(4, 6)
    assert faces.shape == (2 * 3 * 6 + 2 * 6, 3)
    # every edge is shared by exactly two faces: the grid, the seam and the pole fans close it
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert (counts == 2).all()


# ---------------------------------------------------------------- the network
def test_partial_convolutions_ignore_masked_input():
    torch.manual_seed(0)
    model = net.MaskedUNet((8, 16, 16)).eval()
    rgb = torch.rand(2, 32, 64, 3) * 5000
    mask = torch.rand(2, 32, 64) > 0.6
    x, m = net.network_input(rgb, mask)
    changed = rgb.clone()
    changed[~mask] = 4.0e4
    x2, _ = net.network_input(changed, mask)
    # compare x * m, as the first layer does; the unmasked input differs
    raw = torch.cat([net.encode(changed.permute(0, 3, 1, 2)), m], 1)
    with torch.no_grad():
        assert torch.equal(model(x, m), model(x2, m))
        assert torch.equal(model(x, m), model(raw, m))
        assert not torch.equal(model(x, m), model(raw, torch.ones_like(m)))
    conv = net.PartialConv2d(4, 3)
    y, m2 = conv(raw, torch.zeros_like(m))
    assert not y.any() and not m2.any()


def test_sphere_padding_wraps_the_seam_and_crosses_the_poles():
    x = torch.arange(4 * 8, dtype=torch.float32).view(1, 1, 4, 8)
    p = net.pad_sphere(x, 1)
    assert p.shape == (1, 1, 6, 10)
    assert torch.equal(p[0, 0, 1:-1, 0], x[0, 0, :, -1]) and torch.equal(p[0, 0, 1:-1, -1], x[0, 0, :, 0])
    # above row 0, column j is row 0 at column j + W/2
    assert torch.equal(p[0, 0, 0, 1:-1], torch.roll(x[0, 0, 0], 4))
    assert torch.equal(p[0, 0, -1, 1:-1], torch.roll(x[0, 0, -1], 4))


# ---------------------------------------------------------------- the method
TINY = dict(nim.NIPlusPlus.demo_options["tiny"], progress=False)


def test_registered_and_options_checked():
    assert get("ni++") is nim.NIPlusPlus
    with pytest.raises(UsageError, match="mesh_rows"):
        nim.check_options({"mesh_row": 8})
    with pytest.raises(UsageError, match="net_height"):
        nim.check_options({"net_height": 48})


def test_train_predict_deterministic_resume_and_refusal(tiny_pairs, tmp_path):
    from cuboidmaps.baselines.queries import make_queries, to_query_objects

    root, pairs = tiny_pairs
    runs = [tmp_path / "a", tmp_path / "b"]
    summaries = [nim.NIPlusPlus.train(root, pairs, r, TINY) for r in runs]
    assert summaries[0]["epochs"] == 1 and summaries[0]["train_queries"] == 10
    assert summaries[0]["test_queries"] == 2 and np.isfinite(summaries[0]["test_log_l1"])
    assert summaries[0]["test_log_l1"] == summaries[1]["test_log_l1"]
    assert summaries[0]["files"] == [str(runs[0] / "eval" / nim.HELD_OUT_PNG)] and Path(summaries[0]["files"][0]).is_file()
    weights = [torch.load(training.checkpoint_path(r, 1), weights_only=True)["model"] for r in runs]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    queries = to_query_objects(make_queries(root, pairs, split="test", per_pair=1), root, pairs)
    assert queries
    maps = []
    for r in runs:
        m = nim.NIPlusPlus.load(r)
        out = m.predict(queries[0])
        assert out.shape == (128, 256, 3) and out.dtype == np.float32
        assert np.isfinite(out).all() and (out >= 0).all()
        maps.append(out)
    np.testing.assert_array_equal(maps[0], maps[1])
    # a second epoch resumes the run and reuses the cached warps
    cached = sorted((runs[0] / "warps").rglob("*.npz"))
    stamps = [p.stat().st_mtime_ns for p in cached]
    assert nim.NIPlusPlus.train(root, pairs, runs[0], dict(TINY, epochs=2))["epochs"] == 2
    assert [p.stat().st_mtime_ns for p in cached] == stamps
    # another warp config in the same run folder is refused before anything is written
    with pytest.raises(CuboidmapsError, match="options.mesh_rows"):
        nim.NIPlusPlus.train(root, pairs, runs[0], dict(TINY, mesh_rows=8))
    assert len(list((runs[0] / "warps").iterdir())) == 1


def test_warp_bench_asks_for_a_dataset():
    from argparse import Namespace

    from cuboidmaps.baselines.ni import bench

    with pytest.raises(UsageError, match="--dataset"):
        bench.run(Namespace(name="warp", json=False, quick=True, dataset=None, pairs=None))
