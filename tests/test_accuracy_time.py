"""The effect table of the synthetic renders (settings.py): each effect a scene needs is kept,
the rest dropped with a reason; the noise target's arithmetic; the accuracy-time bench's
Pareto front. Fast tests on plans; one slow tiny Cycles render checks render.json's record."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from cuboidmaps.datasets.synthetic import settings as ST
from cuboidmaps.datasets.synthetic.plan import SMALL, STANDARD, generate_home

STD = [generate_home(0, i, STANDARD) for i in range(30)]


def _cam_where(pred):
    for p in STD:
        for k, c in enumerate(p.cameras):
            if pred(p, k, c):
                return p, k
    raise AssertionError("no such camera in the first 30 standard homes")


def test_glossy_floor_keeps_glossy_bounces_and_reflective_caustics():
    p, k = _cam_where(lambda p, k, c: p.materials[f"{c.space}/floor"].kind == "glossy")
    s = ST.select(p, 16, camera=k, resolution=128)
    assert s["cycles"]["glossy_bounces"] == ST.GLOSSY_BOUNCES and s["cycles"]["caustics_reflective"]
    assert "glossy" not in s["effects_off"] and "reflective_caustics" not in s["effects_off"]
    assert "glossy" in s["reasons"]["glossy"]
    plain = next(q for q in STD if not q.has_glossy)
    t = ST.select(plain, 16, camera=0)
    assert t["cycles"]["glossy_bounces"] == 0 and not t["cycles"]["caustics_reflective"]
    assert {"glossy", "reflective_caustics"} <= set(t["effects_off"])
    assert t["reasons"]["glossy"] == "no material has a glossy lobe"


def test_glass_keeps_transparent_bounces_and_its_mirror_lobe():
    p = next(q for q in STD if q.has_glass and not any(m.kind == "glossy" for m in q.materials.values()))
    s = ST.select(p, 16, camera=0)
    assert s["cycles"]["transparent_max_bounces"] == ST.TRANSPARENT_BOUNCES
    assert s["cycles"]["glossy_bounces"] > 0, "thin glass has a mirror lobe"
    assert "transparent" not in s["effects_off"] and "glossy" not in s["effects_off"]
    no_windows = dataclasses.replace(p, windows=())
    t = ST.select(no_windows, 16, camera=0)
    assert t["cycles"]["transparent_max_bounces"] == 0 and "transparent" in t["effects_off"]
    assert t["reasons"]["transparent"] == "no windows"


def test_room_lit_only_through_a_passageway_gets_deeper_diffuse_and_guiding(monkeypatch):
    lit = lambda p: {li.space for li in p.lights} | {w.spaces[0] for w in p.windows}  # noqa: E731
    p, k = _cam_where(lambda p, k, c: c.space not in lit(p))
    f = ST.scene_facts(p, k)
    assert f["lit_only_indirectly"] and f["passageways_to_light"] >= 1
    s = ST.select(p, 16, camera=k)
    assert s["cycles"]["diffuse_bounces"] == ST.DIFFUSE_BASE + ST.DIFFUSE_PER_HOP * f["passageways_to_light"]
    assert "passageway" in s["reasons"]["deep_diffuse"]
    k_lit = next(j for j, c in enumerate(p.cameras) if c.space in lit(p))
    assert ST.select(p, 16, camera=k_lit)["cycles"]["diffuse_bounces"] == ST.DIFFUSE_BASE
    monkeypatch.setattr(ST, "GUIDING_WHERE_INDIRECT", True)
    assert ST.select(p, 16, camera=k)["cycles"]["use_guiding"]
    assert not ST.select(p, 16, camera=k_lit)["cycles"]["use_guiding"]


def test_passage_hops_is_the_breadth_first_distance():
    for p in STD[:10]:
        hops = ST.passage_hops(p)
        lit = {li.space for li in p.lights} | {w.spaces[0] for w in p.windows}
        nbrs = {s.id: set() for s in p.spaces}
        for q in p.passageways:
            nbrs[q.spaces[0]].add(q.spaces[1])
            nbrs[q.spaces[1]].add(q.spaces[0])
        for s, h in hops.items():
            assert (h == 0) == (s in lit)
            if h:
                assert min(hops[n] for n in nbrs[s]) == h - 1
    # one window in one space, nothing else: the rest are counted along the doors
    p = next(q for q in STD if len(q.spaces) >= 4)
    first = p.windows[0]
    one = dataclasses.replace(p, lights=(), windows=(first,))
    hops = ST.passage_hops(one)
    assert hops[first.spaces[0]] == 0 and sorted(hops.values())[1] == 1 and max(hops.values()) >= 1


def test_reference_and_variants_come_from_the_table():
    ref = ST.reference(256)
    for e in ST.EFFECT_TABLE:
        for k, v in e.reference.items():
            assert ref["cycles"][k] == v
    plain = next(q for q in STD if not q.has_glossy)
    sel = ST.select(plain, 256, camera=0)
    names = {v["name"] for v in ST.effect_variants(sel, 256)}
    assert {f"off_{e}" for e in sel["effects_off"] + sel["approximations"]} <= names
    assert "dropped_transparent" in names  # kept on (windows): what dropping it would cost
    off = next(v for v in ST.effect_variants(sel, 256) if v["name"] == "off_glossy")["settings"]
    assert off["cycles"]["glossy_bounces"] == 0 and off["cycles"]["diffuse_bounces"] == ST.REFERENCE_DIFFUSE
    assert set(sel["calibration"]) >= {"source", *sel["effects_off"]}


def test_denoiser_row_reads_the_samples():
    p = STD[0]
    assert ST.select(p, 16, camera=0, resolution=256)["cycles"]["use_denoising"]
    assert ST.select(p, 16, camera=0, resolution=256, noise_target=0.01)["cycles"]["use_denoising"]
    high = ST.select(p, ST.DENOISE_BELOW_SAMPLES, camera=0)
    assert not high["cycles"]["use_denoising"] and not high["passes"]["Combined"]["denoised"]
    assert "fixture_pixels" in ST.select(p, 16, camera=0)["passes"]["Combined"]


def test_noise_samples_known_answers():
    # 2 % at 4 spp -> 1 % needs 4x the samples
    assert ST.noise_samples(0.02, 4, 0.01) == 16
    # the pilots saw a quarter of the pixels: the same error is worth a quarter of the samples
    assert ST.noise_samples(0.02, 4, 0.01, pixel_fraction=0.25) == 4
    assert ST.noise_samples(0.001, 4, 0.01) == ST.MIN_SAMPLES
    assert ST.noise_samples(0.5, 4, 0.01, hi=64) == 64
    assert ST.noise_samples(None, 4, 0.01, hi=32) == 32
    assert ST.noise_samples(0.03, 4, 0.01) == 36  # 4 * 9 = 36, a multiple of 4
    assert math.isclose(ST.predicted_error(0.02, 4, 16), 0.01)
    with pytest.raises(ValueError):
        ST.noise_samples(0.02, 4, 0.0)


def test_label_error_known_answers():
    assert math.isclose(ST.label_error({"f1": 102.0, "l2": 10.0}, {"f1": 100.0, "l2": 10.0}), 0.02)
    # per group, the larger: faces sqrt((3 % ^2 + 4 % ^2) / 2), fixtures 10 %
    assert math.isclose(ST.label_error({"f1": 103.0, "f2": 96.0, "l3": 11.0}, {"f1": 100.0, "f2": 100.0, "l3": 10.0}),
                        0.1)
    assert math.isclose(ST.label_error({"f1": 103.0, "f2": 96.0}, {"f1": 100.0, "f2": 100.0}),
                        math.sqrt((0.03 ** 2 + 0.04 ** 2) / 2))
    assert ST.label_error({"f1": 1.0}, {"f2": 1.0}) is None


def test_pilot_noise_known_answers():
    """The pixel-wise estimate: the pilots' mean's standard error per face, sqrt(sum d^2 / 4) / N
    relative to the face's mean; pixels over ambient_max and pixels whose face differs between
    the pilots are left out."""
    from cuboidmaps import schema
    from cuboidmaps.datasets.synthetic.render_job import pilot_noise

    cut = schema.THESIS_THRESHOLDS.ambient_max
    a = np.full((2, 4, 3), 100.0)
    b = np.full((2, 4, 3), 100.0)
    a[0, :, :] += [[10.0], [-10.0], [10.0], [-10.0]]  # face 1 (row 0): d = +-10 on 4 pixels
    b[0, :, :] -= [[10.0], [-10.0], [10.0], [-10.0]]  # so d = a - b = +-20
    a[1, 0] = b[1, 0] = 2 * cut  # face 2 (row 1): a pixel over the cut, left out
    a[1, 1:] += [[6.0], [0.0], [-6.0]]
    idx = np.array([[1, 1, 1, 1], [2, 2, 2, 2]], dtype=np.int32)
    idx_b = idx.copy()
    idx_b[1, 3] = 1  # an edge pixel the pilots disagree on: out of both faces
    r = pilot_noise(a, b, idx, idx_b, np.array([1, 2]), np.array([], dtype=np.int32), min_pixels=2)
    # face 1: sqrt(4 * 400 / 4) / 4 / 100 = 0.05; face 2: pixels 1..2, d = 6, 0: sqrt(36 / 4) / 2 / 101.5
    assert math.isclose(r["items"]["f1"], 0.05)
    assert math.isclose(r["items"]["f2"], 3.0 / 2 / 101.5)
    assert math.isclose(r["error"], math.sqrt((0.05 ** 2 + (3.0 / 2 / 101.5) ** 2) / 2))
    # fixtures: every pixel counts, the larger group is returned
    r2 = pilot_noise(a, b, idx, idx, np.array([2]), np.array([1]), min_pixels=2)
    assert math.isclose(r2["error"], 0.05) and set(r2["items"]) == {"f2", "l1"}
    assert pilot_noise(a, a, idx, idx, np.array([7]), np.array([], dtype=np.int32))["error"] is None
    # the estimate is steady: 2 x 4000 pixels of unit-variance noise on a mean of 100 (true 0.79 %)
    rng = np.random.default_rng(0)
    big_a, big_b = 100 + rng.standard_normal((40, 100, 3)), 100 + rng.standard_normal((40, 100, 3))
    one = np.ones((40, 100), dtype=np.int32)
    true = math.sqrt(1 / 3 / 2 / 4000) / 100  # a channel mean has variance 1/3; the mean of 2 pilots half
    est = pilot_noise(big_a, big_b, one, one, np.array([1]), np.array([], dtype=np.int32))["error"]
    assert abs(est / true - 1) < 0.05


def test_noise_target_selects_the_tree_and_a_cheaper_denoiser():
    """With a noise target: the light tree from LIGHT_TREE_NOISE_TARGET_MIN emitters, off in a
    space lit only through a passageway; the denoiser at BALANCED / FAST. Without one the
    settings (and so a dataset's bytes) are as before."""
    lit = lambda p: {li.space for li in p.lights} | {w.spaces[0] for w in p.windows}  # noqa: E731
    p, k = _cam_where(lambda p, k, c: c.space not in lit(p))
    k_lit = next(j for j, c in enumerate(p.cameras) if c.space in lit(p))
    assert ST.scene_facts(p, k_lit)["emitters"] >= ST.LIGHT_TREE_NOISE_TARGET_MIN
    plain = ST.select(p, 16, camera=k_lit, resolution=128)
    target = ST.select(p, 16, camera=k_lit, resolution=128, noise_target=0.02)
    assert not plain["cycles"]["use_light_tree"] and target["cycles"]["use_light_tree"]
    assert (plain["cycles"]["denoising_quality"], plain["cycles"]["denoising_prefilter"]) == ("HIGH", "ACCURATE")
    assert (target["cycles"]["denoising_quality"], target["cycles"]["denoising_prefilter"]) == ("BALANCED", "FAST")
    assert "BALANCED" in target["reasons"]["denoiser"] and "noise target" in target["reasons"]["light_tree"]
    passage = ST.select(p, 16, camera=k, resolution=128, noise_target=0.02)
    assert not passage["cycles"]["use_light_tree"] and "passageway" in passage["reasons"]["light_tree"]
    few = dataclasses.replace(p, lights=p.lights[:1], windows=())
    assert not ST.select(few, 16, camera=0, noise_target=0.02)["cycles"]["use_light_tree"]
    # the reference and the off value of the denoiser row keep the fixed preset's denoiser keys
    assert ST.reference(256)["cycles"]["denoising_quality"] == "HIGH"
    assert not ST.select(p, 1024, camera=k_lit, noise_target=0.02)["cycles"]["use_denoising"]


def test_pareto_front():
    from cuboidmaps.metrics.accuracy_time import pareto_front

    pts = [(1.0, 0.1), (2.0, 0.05), (3.0, 0.08), (4.0, 0.01), (1.5, 0.2)]
    assert pareto_front(pts) == [True, True, False, True, False]


@pytest.mark.slow
def test_render_json_records_the_selection_and_noise_target(tmp_path):
    """One small home at 64 x 32: every render.json names its effects off and why, the
    calibration, and the noise target's pilots; the samples follow the pilots."""
    from cuboidmaps import blender, schema
    from cuboidmaps.datasets.synthetic.render_job import RENDER_JSON

    r = blender.run_job("cuboidmaps.datasets.synthetic.render_job:render_home",
                        {"dataset": str(tmp_path), "index": 0, "seed": 0, "plan_config": SMALL.to_json(),
                         "resolution": 64, "samples": 64, "noise_target": 0.05}, threads=2)
    assert r["status"] == "rendered" and len(r["panorama_samples"]) == r["panoramas"]
    recs = [json.loads(p.read_text()) for p in sorted((tmp_path / schema.HOMES_DIR).rglob(RENDER_JSON))]
    assert len(recs) == r["panoramas"]
    for rec in recs:
        assert set(rec["effects_off"]) >= {"transmission", "volume"}
        assert all(e in rec["reasons"] for e in rec["effects_off"])
        assert "source" in rec["calibration"] and "effects_fraction" in rec["time_saved"]
        n = rec["noise_target"]
        assert n["target"] == 0.05 and rec["cycles"]["samples"] == n["samples"] <= 64
        assert n["pilot_resolution"] == [32, 16] and n["samples"] >= ST.MIN_SAMPLES and n["pilot_samples"] == 4
        assert n["predicted_error"] <= 0.05 or n["samples"] == 64
        assert rec["cycles"]["denoising_quality"] == ST.NOISE_TARGET_DENOISER["denoising_quality"]


def test_dataset_knobs_change_one_knob_at_a_time():
    from cuboidmaps.metrics.accuracy_time import dataset_knobs

    p, k = STD[0], 0
    sel_at = lambda n: ST.select(p, n, camera=k, resolution=128)  # noqa: E731
    knobs = dataset_knobs(sel_at, quick=False)
    assert {x["knob"] for x in knobs} == {"samples", "adaptive_threshold", "denoiser", "diffuse_bounces",
                                          "glossy_bounces", "transparent_bounces", "light_tree", "path_guiding",
                                          "resolution"}
    assert len({x["name"] for x in knobs}) == len(knobs)
    base = sel_at(16)["cycles"]
    for x in knobs:
        if x["knob"] != "diffuse_bounces" or "same_as" in x:
            continue
        diff = {key for key, v in x["settings"]["cycles"].items() if base[key] != v}
        assert diff <= {"diffuse_bounces", "max_bounces"}
        c = x["settings"]["cycles"]
        assert c["max_bounces"] == c["diffuse_bounces"] + c["glossy_bounces"] + c["transmission_bounces"]
    widths = [x.get("resolution") for x in knobs if x["knob"] == "resolution"]
    assert 128 not in widths and None in widths  # the base width is the samples knob's 16-spp render


def test_synth_noise_target_flag_reaches_the_job_and_the_identity():
    from cuboidmaps.datasets.synthetic import generate as gen
    from cuboidmaps.errors import UsageError

    plain = gen.resolve_config("tiny")
    assert "noise_target" not in plain.identity() and gen.home_job(Path("/x"), plain, 0).kwargs["noise_target"] is None
    cfg = gen.resolve_config("tiny", noise_target=0.01)
    assert cfg.identity()["noise_target"] == 0.01 and gen.home_job(Path("/x"), cfg, 0).kwargs["noise_target"] == 0.01
    for bad in (0, 1.5, True, "x"):
        with pytest.raises(UsageError, match="--noise-target"):
            gen.resolve_config("tiny", noise_target=bad)
