"""References (baselines/references.py): source-panorama, cuboid-gt, ground-truth, constant-ambient."""
import json
import math
import sys
import types

import numpy as np
import pytest

from cuboidmaps import conventions as cv
from cuboidmaps import hdrio, schema
from cuboidmaps.baselines import method as mt
from cuboidmaps.baselines import queries as qs
from cuboidmaps.baselines import references as rf
from cuboidmaps.errors import CuboidmapsError, UsageError

H, W = rf.OUTPUT


@pytest.fixture(scope="module")
def queries(tiny_pairs):
    root, pairs = tiny_pairs
    return qs.to_query_objects(qs.make_queries(root, pairs, split="test"), root, pairs)


def with_images(q, **cached):
    """A copy of query q whose lazily loaded images are the given arrays."""
    out = mt.Query(q.query_id, q.dataset, q.pairs_dir, q.pair, q.point, q.extra)
    out.__dict__.update(cached)
    return out


def pose_yaw(yaw):
    return cv.pose_from_position_yaw((1.0, 2.0, 1.5), yaw)


# ---------------------------------------------------------------- source-panorama
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.0])
def test_source_panorama_is_world_aligned(queries, yaw):
    # a panorama whose colour is its own pano-frame direction: the world-aligned map at world w
    # must show the panorama's direction R^T w
    d = cv.equirect_directions(64, 128, dtype=np.float64)
    pano = (2.0 + d).astype(np.float32)
    q = with_images(queries[0], panorama=pano, pose=pose_yaw(yaw))
    out = mt.get("source-panorama").create({}).predict(q)
    w = cv.equirect_directions(H, W, dtype=np.float64)
    expect = 2.0 + w @ pose_yaw(yaw)[:3, :3]  # rows: R^T w
    np.testing.assert_allclose(out, expect, atol=0.03)


def test_source_panorama_area_filters_down(queries):
    pano = np.ones((256, 512, 3), np.float32)
    pano[::2, ::2] = 5.0  # a pixel checkerboard: area-filtered to its mean, 2
    out = mt.get("source-panorama").create({}).predict(with_images(queries[0], panorama=pano, pose=pose_yaw(0.0)))
    np.testing.assert_allclose(out, 2.0, rtol=1e-5)


def test_source_panorama_refuses_non_finite_and_options(queries):
    pano = np.ones((64, 128, 3), np.float32)
    pano[3, 4] = np.inf
    with pytest.raises(CuboidmapsError, match="3 non-finite"):
        mt.get("source-panorama").create({}).predict(with_images(queries[0], panorama=pano, pose=pose_yaw(0.0)))
    with pytest.raises(UsageError, match="takes none"):
        mt.get("source-panorama").create({"root": "x"})


# ---------------------------------------------------------------- cuboid-gt
def flat_labels(pair, ambient: dict):
    """The pair with its labels' lights off and each viewer face's ambient set."""
    p = dict(pair)
    for face, rgb in ambient.items():
        for c, v in zip("rgb", rgb):
            p[f"label_{face}_ambient_{c}"] = v
    for face in ("ceiling", "front", "back", "left", "right"):
        p[f"label_{face}_light"] = False
    return p


def test_cuboid_gt_constant_room_is_constant(queries):
    q = queries[0]
    faces = ("floor", "ceiling", "front", "back", "left", "right")
    qq = mt.Query(q.query_id, q.dataset, q.pairs_dir, flat_labels(q.pair, {f: (3.0, 2.0, 1.0) for f in faces}), q.point)
    out = mt.get("cuboid-gt").create({}).predict(qq)
    np.testing.assert_allclose(out, np.broadcast_to([3.0, 2.0, 1.0], out.shape), rtol=1e-5)


def test_cuboid_gt_faces_are_seen_through_the_passageway_and_world_aligned(queries):
    """The labels' faces are viewer-relative (front holds the passageway, back is seen through
    it along label_forward): the map at the point shows back along forward, floor below."""
    q = queries[0]
    amb = {"floor": (1.0, 0, 0), "ceiling": (2.0, 0, 0), "front": (3.0, 0, 0), "back": (4.0, 0, 0),
           "left": (5.0, 0, 0), "right": (6.0, 0, 0)}
    qq = mt.Query(q.query_id, q.dataset, q.pairs_dir, flat_labels(q.pair, amb), q.point)
    out = mt.get("cuboid-gt").create({}).predict(qq)
    f = np.array([q.pair["label_forward_x"], q.pair["label_forward_y"], 0.0])
    f /= np.linalg.norm(f)
    left = np.array([-f[1], f[0], 0.0])

    def at(d):
        x, y = cv.direction_to_pixel(np.asarray(d, float), H, W)
        return out[min(int(y), H - 1), int(x) % W, 0]

    assert at(f) == pytest.approx(4.0) and at(-f) == pytest.approx(3.0)
    assert at(left) == pytest.approx(5.0) and at(-left) == pytest.approx(6.0)
    assert out[-1].mean(axis=0)[0] == pytest.approx(1.0) and out[0].mean(axis=0)[0] == pytest.approx(2.0)
    rep = mt.get("cuboid-gt").create({}).representation(qq)
    assert rep["format"] == "cuboidmap"


# ---------------------------------------------------------------- ground-truth
def test_ground_truth_refuses_a_dataset_without_generator_scene(queries):
    with pytest.raises(CuboidmapsError, match="no generator scene"):
        mt.get("ground-truth").create({}).prepare(queries)


@pytest.fixture
def synthetic_meta(tmp_path, tiny_pairs):
    """A dataset root whose dataset.json names the generator (no scenes needed: the renderer is
    replaced in the test)."""
    root, _ = tiny_pairs
    meta = json.loads((root / schema.DATASET_JSON).read_text())
    meta["generator"] = {"name": "cuboidmaps synth", "plan": {}, "seed": 0}
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / schema.DATASET_JSON).write_text(json.dumps(meta))
    return ds


def test_ground_truth_renders_every_query_in_one_call_and_reads_the_cache(tmp_path, queries, synthetic_meta,
                                                                         monkeypatch):
    calls = []

    def true_envmaps(dataset, items, out_dir, *, width=256, samples=64, executor="local", workers=2, progress=True):
        calls.append((dataset, [it["id"] for it in items], width, samples))
        out = {}
        for k, it in enumerate(items):
            p = out_dir / f"{it['id']}.exr"
            hdrio.write_rgb(p, np.full((width // 2, width, 3), float(k + 1) + it["point"][0], np.float32))
            out[it["id"]] = p
        return out

    fake = types.ModuleType("cuboidmaps.datasets.synthetic.truth_renders")
    fake.true_envmaps = true_envmaps
    monkeypatch.setitem(sys.modules, fake.__name__, fake)
    qs_ = [mt.Query(q.query_id, synthetic_meta, q.pairs_dir, q.pair, q.point) for q in queries]
    gt = mt.get("ground-truth").create({"cache": str(tmp_path / "cache"), "samples": 8})
    gt.progress = False
    gt.prepare(qs_)
    assert calls == [(synthetic_meta, [q.query_id for q in qs_], 256, 8)]
    for k, q in enumerate(qs_):
        np.testing.assert_array_equal(gt.predict(q), np.full((H, W, 3), k + 1 + q.point[0], np.float32))
    assert len(calls) == 1  # predict read the cache, rendered nothing
    hdrio.write_rgb(gt.paths[qs_[0].query_id], np.ones((64, 128, 3), np.float32))
    with pytest.raises(CuboidmapsError, match="wrong size: 64x128"):
        gt.predict(qs_[0])


# ---------------------------------------------------------------- constant-ambient
def test_map_mean_is_solid_angle_weighted():
    img = np.zeros((32, 64, 3))
    img[:16] = 2.0  # the upper hemisphere: half the sphere
    np.testing.assert_allclose(rf.map_mean(img), 1.0, rtol=1e-12)
    img = np.zeros((32, 64, 3))
    img[0] = 1.0  # the top row: a sliver near the pole, far less than 1/32 of the sphere
    assert rf.map_mean(img)[0] == pytest.approx((1 - math.cos(math.pi / 32)) / 2, rel=1e-9)


def test_constant_ambient_trains_to_the_training_mean(tmp_path, tiny_pairs, queries):
    root, pairs = tiny_pairs
    cls = mt.get("constant-ambient")
    res = cls.train(root, pairs, tmp_path / "run", {"epochs": 1, "seed": 0, "progress": False})
    tq = qs.training_queries(root, pairs)
    expect = np.mean([rf.map_mean(np.maximum(hdrio.read_rgb(q.extra["target"]), 0)) for q in tq], axis=0)
    np.testing.assert_allclose(res["mean_rgb"], expect, rtol=1e-5)
    m = cls.load(tmp_path / "run")
    out = m.predict(queries[0])
    assert out.shape == (H, W, 3) and out.dtype == np.float32
    np.testing.assert_allclose(out, np.broadcast_to(expect, out.shape), rtol=1e-5)
    # the run folder is the training loop's: another config is refused by key
    with pytest.raises(CuboidmapsError, match="threads"):
        cls.train(root, pairs, tmp_path / "run", {"epochs": 1, "seed": 0, "threads": 1, "progress": False})
    with pytest.raises(UsageError, match="unknown option"):
        cls.train(root, pairs, tmp_path / "run2", {"epochs": 1, "lr": 3})


@pytest.mark.slow
def test_ground_truth_through_cycles_is_the_panorama_at_its_camera(tmp_path):
    """The real path: one synthetic home, the true map at a panorama's camera centre rendered by
    Cycles through the reference, against that panorama (both Monte-Carlo: their means agree);
    a second prepare reuses the cache."""
    pytest.importorskip("cuboidmaps.datasets.synthetic.truth_renders")
    from cuboidmaps.datasets.synthetic import generate as gen
    from cuboidmaps.envmap import panorama_as_map

    ds = tmp_path / "ds"
    gen.generate(ds, gen.resolve_config("tiny", homes=1, resolution=64, samples=8), executor="local", workers=1,
                 progress=False)
    home = schema.home_dirs(ds)[0]
    pano_dir = sorted((home / schema.PANOS_DIR).iterdir())[0]
    pose = schema.load_pose(pano_dir)
    q = mt.Query("gt-at-camera", ds, tmp_path, {"home": home.name}, tuple(float(v) for v in pose[:3, 3]))
    gt = mt.get("ground-truth").create({"cache": str(tmp_path / "cache"), "samples": 8, "workers": 1})
    gt.progress = False
    gt.prepare([q])
    m = mt.check_map(gt.predict(q), gt.info, "ground-truth", q.query_id)
    ref = panorama_as_map(hdrio.read_rgb(pano_dir / schema.RGB_EXR), pose, H, W)
    np.testing.assert_allclose(rf.map_mean(m), rf.map_mean(ref), rtol=0.15)

    def coarse(img):  # log luminance on a 16 x 32 grid: the map's layout, not its noise
        lum = img @ np.array([0.2126, 0.7152, 0.0722], np.float32)
        return np.log1p(lum.reshape(16, H // 16, 32, W // 32).mean(axis=(1, 3))).ravel()

    corr = np.corrcoef(coarse(m), coarse(ref))[0, 1]
    turned = np.corrcoef(coarse(np.roll(m, W // 4, axis=1)), coarse(ref))[0, 1]
    assert corr > 0.9 and corr > turned + 0.05  # world-aligned (measured 0.98; turned a quarter 0.26)
    stamp = gt.paths[q.query_id].stat().st_mtime_ns
    gt.prepare([q])
    assert gt.paths[q.query_id].stat().st_mtime_ns == stamp
