"""The insertion harness: the S' = S^2 composite on known arrays, job validation, the camera's
geometry against cuboidmaps.geometry, the background view, and (slow, Cycles, tiny) the world
map's orientation, a batch of two jobs, the same renders on rerun and reuse of whole outputs."""
from __future__ import annotations

import json
import math
import shutil

import cv2
import numpy as np
import pytest

from cuboidmaps import conventions as cv
from cuboidmaps import geometry, hdrio, insertion, schema
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.metrics.render import (OBJECTS, background_view, composite, darken_shadow, query_jobs,
                                       render_insertions)

CAM = {"position": [0.0, -3.0, 1.0], "yaw": math.pi / 2, "pitch": -0.2, "fov": 0.6}


# ---------------------------------------------------------------- composite
def test_shadow_is_squared_and_clipped():
    s = np.array([[0.0, 0.5, 1.0, 1.2, -0.1]], np.float32)
    assert np.array_equal(darken_shadow(s), np.array([[0.0, 0.25, 1.0, 1.0, 0.0]], np.float32))


def test_composite_object_inside_mask_shadowed_background_outside():
    o = np.zeros((2, 3, 3), np.float32)
    o[0, 0] = [5.0, 6.0, 7.0]  # the object, fully covering pixel (0, 0)
    o[0, 1] = [1.0, 1.0, 1.0]  # an edge pixel covered by half
    alpha = np.array([[1.0, 0.5, 0.0], [0.0, 0.0, 0.0]], np.float32)
    shadow = np.full((2, 3, 3), 1.0, np.float32)
    shadow[1, 0] = 0.5
    shadow[0, 1] = 0.5
    bg = np.full((2, 3, 3), 2.0, np.float32)
    out = composite(o, alpha, shadow, bg)
    assert out[0, 0].tolist() == [5.0, 6.0, 7.0]  # O inside, whatever S and B are
    assert out[1, 0].tolist() == [0.5, 0.5, 0.5]  # S'^ B = 0.25 * 2
    assert out[1, 1].tolist() == [2.0, 2.0, 2.0]  # unshadowed background
    assert out[0, 1].tolist() == [1.25, 1.25, 1.25]  # 1 + 0.5 * 0.25 * 2
    with pytest.raises(ValueError, match="shapes differ"):
        composite(o, alpha[:, :2], shadow, bg)


# ---------------------------------------------------------------- jobs
def _job(tmp_path, **kw):
    env = tmp_path / "env.exr"
    if not env.exists():
        hdrio.write_rgb(env, np.ones((8, 16, 3), np.float32))
    job = {"id": "q0-m", "envmap": str(env), "object": "diffuse-sphere", "point": [0.0, 0.0, 0.3], "radius": 0.3,
           "floor_z": 0.0, "camera": dict(CAM), "background": None, "width": 32, "height": 24, "samples": 4}
    job.update(kw)
    return job


def test_check_jobs_names_each_bad_field(tmp_path):
    jobs = [_job(tmp_path, object="glossy-spere"), _job(tmp_path, id="a/b"), _job(tmp_path, id="x", point=[0, 0, 0.1]),
            _job(tmp_path, id="y", width=0), _job(tmp_path, id="z", envmap=str(tmp_path / "missing.exr"))]
    with pytest.raises(CuboidmapsError) as e:
        render_insertions(jobs, tmp_path / "out", progress=False)
    fields = [p.field for p in e.value.problems]
    assert fields == ["jobs[0].object", "jobs[1].id", "jobs[2].point", "jobs[3].width", "jobs[4].envmap"]
    assert "glossy-sphere" in str(e.value)
    assert not (tmp_path / "out").exists()
    bg = hdrio.write_rgb(tmp_path / "bg.exr", np.ones((10, 10, 3), np.float32))
    with pytest.raises(CuboidmapsError, match="is 10x10, the job renders 32x24"):
        render_insertions([_job(tmp_path, background=str(bg))], tmp_path / "out", progress=False)
    ok = insertion.check_jobs([_job(tmp_path, id="ni++.q0.suzanne")])[0]
    assert ok["hdr_scale"] == 1.0 and ok["seed"] == insertion.SEED and ok["camera"]["fov"] == 0.6


def test_object_settings_follow_the_object():
    diffuse = insertion.object_settings("diffuse-sphere", 32, denoise=False)
    glossy = insertion.object_settings("glossy-sphere", 32, denoise=False)
    assert diffuse["cycles"]["glossy_bounces"] == 0 and "glossy lobe" in diffuse["reasons"]["glossy_bounces"]
    assert glossy["cycles"]["glossy_bounces"] > 0
    assert set(OBJECTS) == {"diffuse-sphere", "glossy-sphere", "suzanne"}
    room = {"diffuse_bounces": 8, "glossy_bounces": 0, "transmission_bounces": 0, "caustics_reflective": False}
    merged = insertion.merge_bounces(room, "glossy-sphere")
    assert merged["diffuse_bounces"] == 8 and merged["glossy_bounces"] == 2 and merged["caustics_reflective"]


# ---------------------------------------------------------------- camera geometry
def test_projection_inverts_the_perspective_rays():
    cam = {"position": [0.5, -2.0, 1.3], "yaw": 1.2, "pitch": -0.35, "fov": 0.9}
    h, w = 12, 20
    d = geometry.perspective_directions(cam["yaw"], cam["pitch"], cam["fov"], h, w)
    pts = np.asarray(cam["position"]) + 2.5 * d
    px = insertion.project(cam, pts, w, h)
    jj, ii = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    assert np.allclose(px[..., 0], jj, atol=1e-9) and np.allclose(px[..., 1], ii, atol=1e-9)
    m = insertion.blender_camera_matrix(cam)
    # Blender's camera looks along its local -Z with +Y up: the centre ray is -Z
    fwd = geometry.perspective_directions(cam["yaw"], cam["pitch"], cam["fov"], 1, 1)[0, 0]
    assert np.allclose(-m[:3, 2], fwd) and np.allclose(m[:3, :3].T @ m[:3, :3], np.eye(3))
    assert np.isnan(insertion.project(cam, np.asarray(cam["position"]) - d[0, 0], w, h)).all()


def test_background_view_is_the_panorama_seen_by_the_camera(tiny_dataset):
    pano = tiny_dataset / schema.HOMES_DIR / "h0000" / schema.PANOS_DIR / "k1"
    img = hdrio.read_rgb(pano / schema.RGB_EXR)
    pose = schema.load_pose(pano)
    pano_yaw = math.atan2(pose[1, 0], pose[0, 0])
    cam = {"position": pose[:3, 3].tolist(), "yaw": pano_yaw + 0.4, "pitch": -0.25, "fov": 1.1}
    view = background_view(tiny_dataset, "h0000", "k1", cam, 16, 12)
    crop = geometry.perspective_crop(img, 0.4, -0.25, 1.1, 12, 16, exact=True)
    assert view.shape == (12, 16, 3) and view.dtype == np.float32
    assert np.allclose(view, crop, rtol=1e-4, atol=1e-5)
    with pytest.raises(CuboidmapsError, match="no panorama"):
        background_view(tiny_dataset, "h0000", "nope", cam, 16, 12)


def test_query_jobs_from_queries_rows(tiny_dataset, tmp_path):
    pose = schema.load_pose(tiny_dataset / schema.HOMES_DIR / "h0000" / schema.PANOS_DIR / "k1")
    row = {"query_id": "q7", "home": "h0000", "dest_pano": "k1", "point_x": 5.5, "point_y": 2.0, "point_z": 0.1,
           "floor_z": 0.0, "object_radius": 0.1, "cam_x": pose[0, 3], "cam_y": pose[1, 3], "cam_z": pose[2, 3],
           "cam_yaw": 1.4, "cam_pitch": -0.7, "cam_fov": 1.0}
    env = _job(tmp_path)["envmap"]
    jobs = query_jobs(tiny_dataset, [row], {("b-method", "q7"): env, ("a-method", "q7"): env}, tmp_path / "r",
                      objects=("diffuse-sphere", "suzanne"), width=16, height=12, samples=4)
    assert [j["id"] for j in jobs] == ["q7.a-method.diffuse-sphere", "q7.a-method.suzanne",
                                       "q7.b-method.diffuse-sphere", "q7.b-method.suzanne"]
    assert len(insertion.check_jobs(jobs)) == 4 and jobs[0]["hdr_scale"] == 1.0
    assert hdrio.read_rgb(jobs[0]["background"]).shape == (12, 16, 3)
    with pytest.raises(CuboidmapsError, match="no such query"):
        query_jobs(tiny_dataset, [row], {("m", "q8"): env}, tmp_path / "r")


def test_vertex_normals_known_answers():
    """A cube's corner normals are the diagonals (three right angles of equal weight); faces
    weigh by their angle at the vertex; the sphere option is position / |position|."""
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    idx = {tuple(v): i for i, v in enumerate(cube.astype(int).tolist())}
    faces = []
    for axis in range(3):
        for side in (-1, 1):
            u, w = [a for a in range(3) if a != axis]
            quad = []
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                v = [0, 0, 0]
                v[axis], v[u], v[w] = side, a, b
                quad.append(idx[tuple(v)])
            faces.append(quad if side * (1 if (axis != 1) else -1) > 0 else quad[::-1])
    n = insertion.vertex_normals(cube, faces)
    assert n.dtype == np.float32 and np.allclose(n, cube / math.sqrt(3), atol=1e-7)
    # at vertex 0: a right angle in a face of normal +z, a 45-degree angle in a face of normal +y
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, -1]], float)
    fan = insertion.vertex_normals(pts, [(0, 1, 2), (0, 1, 3)])
    want = math.pi / 2 * np.array([0.0, 0.0, 1.0]) + math.pi / 4 * np.array([0.0, 1.0, 0.0])
    assert np.allclose(fan[0], want / np.linalg.norm(want), atol=1e-7)
    pts = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, -2.0]])
    assert np.array_equal(insertion.vertex_normals(pts, [], sphere=True), np.array([[0.6, 0.8, 0], [0, 0, -1]], np.float32))


# ---------------------------------------------------------------- Cycles (slow, tiny)
def _patch_map(path, direction, h=16, w=32):
    """A dim map (0.1) with one bright patch (500) around `direction`: stored units."""
    d = cv.equirect_directions(h, w)
    env = np.full((h, w, 3), 0.1, np.float32)
    env[cv.dot3(d, np.asarray(direction) / np.linalg.norm(direction)) > 0.9] = 500.0
    hdrio.write_rgb(path, env)
    return str(path)


@pytest.fixture(scope="module")
def two_renders(tmp_path_factory):
    """Two jobs in one batch (one Blender child): a diffuse sphere lit from +x and from -x, on a
    tiny background; hdr_scale 1000 (the synthetic datasets' units)."""
    tmp = tmp_path_factory.mktemp("harness")
    bg = tmp / "bg.exr"
    hdrio.write_rgb(bg, np.full((24, 32, 3), 40.0, np.float32))
    jobs = [dict(_job(tmp, id=f"lit{name}", envmap=_patch_map(tmp / f"env{name}.exr", (sx, 0.0, 0.5)),
                      background=str(bg)), hdr_scale=1000.0)
            for name, sx in (("px", 1.0), ("mx", -1.0))]
    res = render_insertions(jobs, tmp / "out", executor="serial", workers=2, progress=False)
    return tmp, jobs, res


@pytest.mark.slow
def test_world_map_orientation_and_outputs(two_renders):
    tmp, jobs, res = two_renders
    assert [r["id"] for r in res] == ["litpx", "litmx"]
    sides = []
    for job, r in zip(jobs, res):
        comp = hdrio.read_rgb(r["composite"])
        assert comp.shape == (24, 32, 3) and np.isfinite(comp).all() and comp.max() > 0
        mask = cv2.imread(r["mask"], cv2.IMREAD_UNCHANGED)
        png = cv2.imread(r["png"], cv2.IMREAD_COLOR)
        assert mask.shape == (24, 32) and png.shape == (24, 32, 3) and mask.max() == 255
        # the object appears where the camera geometry projects it
        ys, xs = np.nonzero(mask == 255)
        cx, cy = insertion.project(job["camera"], job["point"], 32, 24)
        assert abs(xs.mean() + 0.5 - cx) < 1.0 and abs(ys.mean() + 0.5 - cy) < 1.0
        # inside the mask the composite is the object, outside the shadowed background (<= B)
        obj = hdrio.read_exr(r["object_exr"])[""]["RGBA"]
        assert np.allclose(comp[mask == 255], obj[..., :3][mask == 255], rtol=1e-6)
        assert (comp[mask == 0] <= 40.0 + 1e-3).all()
        # the camera looks along +y, so world +x is the image's right
        sphere = obj[..., :3].mean(axis=2) * (mask == 255)
        sides.append(sphere[:, 16:].sum() / max(sphere[:, :16].sum(), 1e-9))
        s = r["settings"]
        assert s["cycles"]["glossy_bounces"] == 0 and s["hdr_scale"] == 1000.0 and s["reasons"]["glossy_bounces"]
        assert json.loads(open(r["png"][:-len("composite.png")] + "result.json").read())["digest"]
    assert sides[0] > 3.0 and sides[1] < 1 / 3.0  # lit from +x: right side; from -x: left side


@pytest.mark.slow
def test_same_jobs_same_renders_and_whole_outputs_reused(two_renders):
    tmp, jobs, res = two_renders
    again = render_insertions(jobs, tmp / "again", executor="local", workers=1, progress=False)
    for a, b in zip(res, again):
        assert open(a["mask"], "rb").read() == open(b["mask"], "rb").read()
        # a fresh Blender child renders the same pixels, bit for bit (the object's vertex normals
        # are computed by insertion.vertex_normals, not lazily by Blender: docs/rendering.md)
        for k in ("composite", "object_exr", "shadow_exr"):
            x, y = (next(iter(hdrio.read_exr(r[k]).values())) for r in (a, b))
            x, y = next(iter(x.values())), next(iter(y.values()))
            assert x.dtype == y.dtype and np.array_equal(x, y), (k, int((x != y).sum()))
        assert open(a["png"], "rb").read() == open(b["png"], "rb").read()
    # resume: whole outputs are reused (no Blender child), a missing file is rendered again
    cached = render_insertions(jobs, tmp / "again", progress=False)
    assert all(r["cached"] for r in cached)
    (tmp / "again" / "litmx" / "shadow.exr").unlink()
    shutil.rmtree(tmp / "again" / "litpx")
    redo = render_insertions(jobs, tmp / "again", progress=False)
    assert [r["cached"] for r in redo] == [False, False]
    assert np.array_equal(hdrio.read_rgb(redo[0]["composite"]), hdrio.read_rgb(res[0]["composite"]))
