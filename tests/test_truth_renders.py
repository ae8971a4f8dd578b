"""Truth renders in the generator's scene: refusal of datasets that have no generator scene;
(slow, Cycles, one tiny home) a true map at a panorama's centre is that panorama, within
Monte-Carlo noise; cached maps are reused; the object physically in the room."""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from cuboidmaps import conventions as cv
from cuboidmaps import geometry, hdrio, insertion, schema
from cuboidmaps.datasets.synthetic import generate as gen
from cuboidmaps.datasets.synthetic.truth_renders import home_index, true_envmaps, true_insertions
from cuboidmaps.errors import CuboidmapsError


def test_a_dataset_without_the_generator_scene_is_refused(tiny_dataset, tmp_path):
    # the analytic test dataset says "synthetic" but no cuboidmaps synth generator made it
    with pytest.raises(CuboidmapsError) as e:
        true_envmaps(tiny_dataset, [{"id": "a", "home": "h0000", "point": [1, 1, 1]}], tmp_path / "o")
    assert e.value.problems[0].field == "generator" and "not a cuboidmaps synth dataset" in str(e.value)
    meta = json.loads((tiny_dataset / schema.DATASET_JSON).read_text())
    meta["source"] = "zind"
    (tiny_dataset / schema.DATASET_JSON).write_text(json.dumps(meta))
    with pytest.raises(CuboidmapsError, match="source 'zind'"):
        true_insertions(tiny_dataset, [], tmp_path / "o")
    assert not (tmp_path / "o").exists()


def test_home_index_reads_the_generator_index(tiny_dataset):
    with pytest.raises(CuboidmapsError, match="no home 'home0009'"):
        home_index(tiny_dataset, "home0009")
    with pytest.raises(CuboidmapsError, match="no home 'h0000'"):
        home_index(tiny_dataset, "h0000")  # a home, but not a generator's name


def test_the_sun_added_to_a_map_gives_its_irradiance():
    from cuboidmaps.datasets.synthetic.plan import SMALL, generate_home
    from cuboidmaps.datasets.synthetic.truth_job import add_sun

    plan = next(p for p in (generate_home(0, i, SMALL) for i in range(20)) if p.sky.sun_irradiance > 0)
    for h, w in ((32, 64), (128, 256)):
        m = add_sun(np.zeros((h, w, 3), np.float32), plan, 0.92)
        d = cv.equirect_directions(h, w).astype(np.float64)
        omega = cv.solid_angles(h, w)[:, None]
        # irradiance on a surface facing the sun: the sum of radiance x solid angle x cosine
        e = (m * (omega * np.clip(cv.dot3(d, plan.sky.sun_direction), 0, None))[..., None]).sum(axis=(0, 1))
        want = 0.92 * plan.sky.sun_irradiance * np.asarray(plan.sky.sun_colour)
        assert np.allclose(e, want, rtol=1e-2 if w == 64 else 2e-3)
    assert add_sun(np.zeros((4, 8, 3), np.float32), plan, 0.0).max() == 0


@pytest.fixture(scope="module")
def one_home(tmp_path_factory):
    """One home of the tiny preset at 64 x 32, 8 spp (the cheapest that still has its rooms)."""
    out = tmp_path_factory.mktemp("truth") / "ds"
    gen.generate(out, gen.resolve_config("tiny", homes=1, resolution=64, samples=8), executor="serial", workers=2,
                 progress=False)
    return out


@pytest.mark.slow
def test_true_map_at_a_panorama_centre_is_that_panorama(one_home, tmp_path):
    pano = one_home / schema.HOMES_DIR / "home0000" / schema.PANOS_DIR / "pano00"
    pose = schema.load_pose(pano)
    items = [{"id": "at-pano00", "home": "home0000", "point": pose[:3, 3].tolist()}]
    # the panoramas do not show the sun's disc (the generator hides the sun lamp from cameras)
    maps = true_envmaps(one_home, items, tmp_path / "maps", width=64, samples=8, progress=False, sun=False)
    truth = hdrio.read_rgb(maps["at-pano00"])
    assert truth.shape == (32, 64, 3)
    rgb = hdrio.read_rgb(pano / schema.RGB_EXR)
    # the true map is world-aligned; look it up along the panorama's world directions
    seen = geometry.sample_directions(truth, cv.rotate(cv.equirect_directions(32, 64), pose[:3, :3]))
    assert abs(seen.mean() / rgb.mean() - 1) < 0.05
    assert np.abs(seen - rgb).mean() / rgb.mean() < 0.2  # noise at 8 spp and the half-pixel resampling
    rec = json.loads((tmp_path / "maps" / "at-pano00.json").read_text())
    assert rec["resolution"] == [64, 32] and rec["cycles"]["samples"] == 8
    # cached: a whole earlier map is reused; another sample count renders again
    before = maps["at-pano00"].stat().st_mtime_ns
    again = true_envmaps(one_home, items, tmp_path / "maps", width=64, samples=8, progress=False, sun=False)
    assert again["at-pano00"].stat().st_mtime_ns == before


@pytest.mark.slow
def test_the_object_physically_in_the_room(one_home, tmp_path):
    pano = one_home / schema.HOMES_DIR / "home0000" / schema.PANOS_DIR / "pano00"
    pose = schema.load_pose(pano)
    c = pose[:3, 3]
    home = schema.load_home(one_home / schema.HOMES_DIR / "home0000")
    floor_z = home.floors[0].rooms[0].floor_z
    yaw = math.atan2(pose[1, 0], pose[0, 0])
    point = [c[0] + 1.0 * math.cos(yaw), c[1] + 1.0 * math.sin(yaw), floor_z + 0.15]
    v = np.asarray(point) - c
    cam = {"position": c.tolist(), "yaw": math.atan2(v[1], v[0]), "pitch": math.atan2(v[2], math.hypot(v[0], v[1])),
           "fov": 1.0}
    job = {"id": "q0", "home": "home0000", "envmap": None, "object": "diffuse-sphere", "point": point, "radius": 0.15,
           "floor_z": floor_z, "camera": cam, "background": None, "width": 32, "height": 24, "samples": 4}
    (r,) = true_insertions(one_home, [job], tmp_path / "phys", progress=False)
    comp = hdrio.read_rgb(r["composite"])
    room = hdrio.read_rgb(r["background_exr"])
    mask = cv2.imread(r["mask"], cv2.IMREAD_UNCHANGED)
    assert comp.shape == room.shape == (24, 32, 3) and np.isfinite(comp).all()
    ys, xs = np.nonzero(mask == 255)
    cx, cy = insertion.project(cam, point, 32, 24)
    assert len(xs) > 4 and abs(xs.mean() + 0.5 - cx) < 1.5 and abs(ys.mean() + 0.5 - cy) < 1.5
    # away from the object the room is the room (the same seed renders both)
    far = np.ones((24, 32), bool)
    far[max(0, int(cy) - 8):int(cy) + 8, max(0, int(cx) - 8):int(cx) + 8] = False
    assert np.abs(comp[far] - room[far]).mean() / room[far].mean() < 0.25  # 4 spp, denoised
    assert r["settings"]["renderer"] == "physical" and r["settings"]["cycles"]["diffuse_bounces"] >= 2
    (cached,) = true_insertions(one_home, [job], tmp_path / "phys", progress=False)
    assert cached["cached"]
