"""End to end on tiny Cycles renders: validate, truth against the renders, same bytes whichever
executor, resume after kill -9, crash retry. Slow (Blender children), about a minute in all."""
import hashlib
import math
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cuboidmaps import hdrio, schema
from cuboidmaps.datasets.synthetic import generate as gen
from cuboidmaps.datasets.synthetic import scene as S
from cuboidmaps.datasets.synthetic.plan import generate_home
from cuboidmaps.datasets.synthetic.render_job import FACES_CHANNEL, FACES_EXR
from cuboidmaps.executor import Job
from cuboidmaps.validate import validate_dataset

pytestmark = pytest.mark.slow
#: The cheapest dataset that still renders every kind of surface: 2 small homes, 64 x 32, 4 spp.
CHEAP = dict(preset="tiny", homes=2, resolution=64, samples=4)


def tree_hashes(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != gen.LOG_NAME}


@pytest.fixture(scope="module")
def cheap_serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "serial"
    gen.generate(out, gen.resolve_config(**CHEAP), executor="serial", workers=2, progress=False)
    return out


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One home of the tiny preset as tests and the demo see it (128 x 64, 16 spp)."""
    out = tmp_path_factory.mktemp("synth") / "tiny"
    cfg = gen.resolve_config("tiny", homes=1)
    summary = gen.generate(out, cfg, executor="local", workers=2, progress=False)
    return out, cfg, summary


def test_tiny_validates_and_its_truth_matches_the_renders(tiny):
    out, cfg, summary = tiny
    assert summary["rendered"] == 1 and summary["failed"] == []
    assert validate_dataset(out) == []
    meta = schema.load_dataset_meta(out)
    assert meta.hdr_scale == 1000.0 and meta.thresholds == schema.THESIS_THRESHOLDS
    plan = generate_home(cfg.seed, 0, cfg.plan)
    home = out / "homes" / plan.id
    assert (home / "home.json").read_text() == json.dumps(S.to_home(plan).to_json(), indent=1, sort_keys=True) + "\n"
    truth = json.loads((home / "truth.json").read_text())
    leg = {e["id"]: e for e in truth["legend"]}
    lights = {li["id"]: li for li in truth["lights"]}
    for cam in plan.cameras:
        d = home / "panos" / cam.id
        rgb = hdrio.read_rgb(d / "rgb.exr")
        depth = hdrio.read_depth(d / "depth.exr")
        mask = hdrio.read_channel(d / FACES_EXR, FACES_CHANNEL).astype(np.int64)
        np.testing.assert_array_equal(schema.load_pose(d), cam.camera_to_world)
        assert rgb.shape == (64, 128, 3) and depth.shape == (64, 128) and np.isfinite(depth).all()
        # the index pass is the true geometry: Cycles' first sample vs our pixel-centre ray cast
        tm, td = S.truth_mask(plan, cam, 64, 128)
        same = tm == mask
        assert same.mean() > 0.97, (cam.id, same.mean())
        assert np.median(np.abs(td[same] - depth[same])) < 1e-3
        # a fixture's pixels read its colour x strength inside (its edges blend with neighbours)
        interior = np.ones_like(mask, dtype=bool)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                interior &= np.roll(np.roll(mask, dy, 0), dx, 1) == mask
        for i in np.unique(mask):
            e = leg[int(i)]
            inside = interior & (mask == i)
            if e["kind"] == "light" and inside.any():
                li = lights[e["light"]]
                np.testing.assert_allclose(rgb[inside], np.broadcast_to(np.multiply(li["strength"], li["colour"]),
                                                                        rgb[inside].shape), rtol=2e-3)
        r = json.loads((d / "render.json").read_text())
        assert r["resolution"] == [128, 64] and r["cycles"]["samples"] == 16 and r["passes"]["Combined"]["denoised"]
        assert r["cycles"]["glossy_bounces"] == (2 if plan.has_glossy else 0)
        stats = next(p for p in truth["panoramas"] if p["id"] == cam.id)["mask_stats"]
        assert sum(s["pixels"] for s in stats.values()) == 64 * 128
    cal = gen.calibration(out)
    assert cal["light_share_in_14000_45000"] > 0.5
    assert 100 < cal["face_ambient_percentiles_5_25_50_75_95"][2] < 5000


def test_same_bytes_whichever_executor(cheap_serial, tmp_path):
    ref = tree_hashes(cheap_serial)
    assert sum(k.endswith(".exr") for k in ref) >= 12
    for executor in ("local", "ray"):
        out = tmp_path / executor
        gen.generate(out, gen.resolve_config(**CHEAP), executor=executor, workers=2, progress=False)
        assert tree_hashes(out) == ref, executor


def test_kill_minus_9_then_rerun_completes_and_skips_finished_homes(cheap_serial, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "cuboidmaps", "synth", "--out", str(out), "--preset", "tiny", "--homes", "2",
           "--resolution", "64", "--samples", "4", "--executor", "local", "--workers", "1", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    homes = out / "homes"
    deadline = time.time() + 120
    # kill once the first home is in place and the second is being written
    while time.time() < deadline and not ((homes / "home0000").is_dir() and list(homes.glob(".tmp-home0001-*"))):
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    time.sleep(0.5)
    partial = list(homes.glob(".tmp-*"))
    assert partial and not (homes / "home0001").exists()
    for p in partial:  # the render child died with its driver
        pid = int(p.name.rsplit("-", 1)[1])
        for _ in range(50):
            if not gen.pid_alive(pid):
                break
            time.sleep(0.1)
        assert not gen.pid_alive(pid)
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["skipped"] == 1 and summary["rendered"] == 1
    assert not list(homes.glob(".tmp-*"))
    assert tree_hashes(out) == tree_hashes(cheap_serial)


def test_a_crashing_home_is_retried_and_reported_the_rest_completes(tmp_path, monkeypatch):
    out = tmp_path / "crash"
    cfg = gen.resolve_config(**CHEAP)
    real = gen.home_job

    def crashing(out_, cfg_, index):
        job = real(out_, cfg_, index)
        crashes = 1 if index == 0 else 99  # home 0 crashes once, home 1 every time
        return Job(job.key, "cuboidmaps.executor:crash_first",
                   {"target": job.target, "kwargs": job.kwargs, "marker_dir": str(tmp_path / f"m{index}"),
                    "crashes": crashes})

    monkeypatch.setattr(gen, "home_job", crashing)
    with pytest.raises(gen.CuboidmapsError) as e:
        gen.generate(out, cfg, executor="local", workers=2, retries=1, progress=False)
    s = e.value.summary
    assert s["rendered"] == 1 and s["retried"] == [{"home": "home0000", "attempts": 2}, {"home": "home0001", "attempts": 2}]
    assert [f["home"] for f in s["failed"]] == ["home0001"] and "home0001" in str(e.value)
    assert (out / "homes" / "home0000" / "truth.json").exists() and not (out / "homes" / "home0001").exists()
    log = [json.loads(x) for x in (out / gen.LOG_NAME).read_text().splitlines()]
    assert {(x["home"], x["ok"]) for x in log} == {("home0000", True), ("home0001", False)}
    monkeypatch.setattr(gen, "home_job", real)
    again = gen.generate(out, cfg, executor="serial", progress=False)
    assert again["skipped"] == 1 and again["rendered"] == 1
    assert validate_dataset(out) == []


#: A small home with every harder feature (issue 14): turned by ~124 degrees, two notches (a
#: non-convex room), a half-open door leaf, skirting, tilted cameras, varied walls, plan heights off.
HARD = dict(notch_prob=1.0, world_yaw_deg=(0.0, 360.0), max_panos_per_space=1, half_open_prob=1.0,
            skirting_prob=1.0, door_leaf_prob=1.0, plan_height_error=0.2)
HARD_INDEX = 8


def test_a_turned_tilted_non_convex_home_renders_as_the_caster_says(tmp_path):
    """Masks, depth and poses of the render against the caster; validate; plan heights off only in
    home.json; the true environment map rendered in the same turned scene."""
    from dataclasses import replace

    from cuboidmaps import executor as ex
    from cuboidmaps.datasets.synthetic import plan as P

    cfg = gen.SynthConfig(preset="tiny", homes=HARD_INDEX + 1, seed=0, resolution=128, samples=4,
                          plan=replace(P.SMALL, **HARD))
    plan = generate_home(0, HARD_INDEX, cfg.plan)
    assert any(s.notches for s in plan.spaces) and abs(math.sin(2 * plan.world_yaw)) > 0.3
    assert any(d.state == "half_open" for d in plan.door_leaves) and plan.skirting and plan.plan_heights
    out = tmp_path / "hard"
    (out / "homes").mkdir(parents=True)
    schema.write_json(out / schema.DATASET_JSON, gen.dataset_meta(cfg).to_json())
    (r,) = ex.run_jobs([gen.home_job(out, cfg, HARD_INDEX)], executor="serial", workers=2, progress=False)
    assert r.ok, r.error
    assert validate_dataset(out) == []
    home = out / "homes" / plan.id
    ids = {e["key"]: e["id"] for e in S.legend(plan)}
    leaf_px = 0
    for cam in plan.cameras:
        d = home / "panos" / cam.id
        np.testing.assert_array_equal(schema.load_pose(d), cam.camera_to_world)
        mask = hdrio.read_channel(d / FACES_EXR, FACES_CHANNEL).astype(np.int64)
        depth = hdrio.read_depth(d / "depth.exr")
        tm, td = S.truth_mask(plan, cam, 64, 128)
        same = tm == mask
        assert same.mean() > 0.99, (cam.id, same.mean())
        assert np.median(np.abs(td[same] - depth[same])) < 1e-3
        leaf_px += int(np.isin(mask, [ids[dl.id] for dl in plan.door_leaves]).sum())
    assert leaf_px > 20  # the leaves are drawn where the caster puts them
    truth = json.loads((home / "truth.json").read_text())
    rooms = schema.load_home(home).rooms()
    for s in truth["spaces"]:  # home.json's heights are off, truth.json's are the real ones
        assert s["floor_z"] == 0.0 and rooms[s["id"]].floor_z == s["plan_heights"][0]
        assert abs(rooms[s["id"]].floor_z) <= 0.2 and abs(rooms[s["id"]].ceiling_z - s["ceiling_z"]) <= 0.2
    # the true environment map at a panorama's centre (truth_renders) is rendered in the same turned
    # scene: it is that panorama seen world-aligned (its pose undone), not the home's own frame
    from cuboidmaps import conventions as cv
    from cuboidmaps import geometry
    from cuboidmaps.datasets.synthetic import truth_renders as TR

    cam = plan.cameras[0]
    m = cam.camera_to_world
    got = TR.true_envmaps(out, [{"id": "c0", "home": plan.id, "point": [float(v) for v in m[:3, 3]]}],
                          tmp_path / "env", width=128, samples=4, executor="serial", progress=False)
    env = hdrio.read_rgb(got["c0"]).mean(-1)
    pano = hdrio.read_rgb(home / "panos" / cam.id / "rgb.exr")
    d = cv.equirect_directions(64, 128, dtype=np.float64)

    def rel_error(rot):  # median relative difference of the map and the panorama turned by rot
        seen = geometry.sample_directions(pano, d @ rot).mean(-1)
        ok = (env < 15000) & (seen < 15000)
        return float(np.median(np.abs(env[ok] - seen[ok]) / np.maximum(env[ok], 1.0)))

    right, unturned = rel_error(m[:3, :3]), rel_error(cam.home_pose[:3, :3])
    assert right < 0.15 and right < 0.5 * unturned, (right, unturned)
