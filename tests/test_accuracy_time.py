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
    assert s["cycles"]["diffuse_bounces"] == min(ST.REFERENCE_DIFFUSE, ST.tail_depth(f["space_albedo"])
                                                 + ST.DIFFUSE_PER_HOP * f["passageways_to_light"])
    assert s["cycles"]["diffuse_bounces"] >= ST.DIFFUSE_BASE + ST.DIFFUSE_PER_HOP
    assert "passageway" in s["reasons"]["deep_diffuse"]
    k_lit = next(j for j, c in enumerate(p.cameras) if c.space in lit(p))
    f_lit = ST.scene_facts(p, k_lit)
    assert ST.select(p, 16, camera=k_lit)["cycles"]["diffuse_bounces"] == ST.tail_depth(f_lit["space_albedo"])
    monkeypatch.setattr(ST, "GUIDING_WHERE_INDIRECT", True)
    assert ST.select(p, 16, camera=k)["cycles"]["use_guiding"]
    assert not ST.select(p, 16, camera=k_lit)["cycles"]["use_guiding"]


def test_noise_target_denoiser_follows_the_width():
    p = STD[0]
    pre = lambda w, t=0.02: ST.select(p, 16, camera=0, resolution=w, noise_target=t)["cycles"]  # noqa: E731
    assert pre(128)["denoising_prefilter"] == "NONE" and pre(128)["denoising_quality"] == "BALANCED"
    assert pre(ST.ACCURATE_PREFILTER_FROM_WIDTH - 2)["denoising_prefilter"] == "NONE"
    for w in (ST.ACCURATE_PREFILTER_FROM_WIDTH, 512, None):
        assert pre(w)["denoising_prefilter"] == "ACCURATE" and pre(w)["denoising_quality"] == "HIGH"
    # without a noise target every width keeps the fixed preset's denoiser
    for w in (64, 128, 512):
        c = ST.select(p, 16, camera=0, resolution=w)["cycles"]
        assert (c["denoising_quality"], c["denoising_prefilter"]) == ("HIGH", "ACCURATE")
    assert "no prefilter" in ST.select(p, 16, camera=0, resolution=128, noise_target=0.02)["reasons"]["denoiser"]
    assert "ACCURATE" in ST.select(p, 16, camera=0, resolution=256, noise_target=0.02)["reasons"]["denoiser"]


def test_tail_depth_known_answers():
    # the fewest k >= 8 with rho^(k+1) <= 0.003: ln(0.003) / ln(rho) - 1, rounded up
    assert ST.tail_depth(0.5) == 8          # 0.5^9 = 0.00195
    assert ST.tail_depth(0.53) == 9         # 0.53^9 = 0.0033 > 0.003, 0.53^10 = 0.0018
    assert ST.tail_depth(0.614) == 11       # 0.614^11 = 0.0047, 0.614^12 = 0.0029
    assert ST.tail_depth(0.75) == 16        # 20 wanted, the reference's 16 at most
    assert ST.tail_depth(0.0) == ST.DIFFUSE_BASE and ST.tail_depth(1.0) == ST.REFERENCE_DIFFUSE
    for rho in np.linspace(0.05, 0.7, 27):
        k = ST.tail_depth(float(rho))
        assert k == ST.DIFFUSE_BASE or rho ** (k + 1) <= ST.DIFFUSE_TAIL_BOUND < rho ** k
        assert k == ST.REFERENCE_DIFFUSE or rho ** (k + 1) <= ST.DIFFUSE_TAIL_BOUND


def test_space_albedo_is_area_weighted_and_a_bright_room_gets_deeper_diffuse():
    p = STD[0]
    s = p.spaces[0]
    x, y, h = s.size
    grey = {k: (dataclasses.replace(m, albedo=(0.4, 0.4, 0.4)) if k.startswith(f"{s.id}/") and m.kind in ("diffuse", "glossy")
                else m) for k, m in p.materials.items()}
    q = dataclasses.replace(p, materials=grey)
    poly = s.polygon()
    perim = sum(math.dist(poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly)))
    holes = sum((o.hi - o.lo) * (o.top - o.bottom) for o in p.passageways + p.windows if s.id in o.spaces)
    want = 0.4 * (2 * s.area + perim * h - holes) / (2 * s.area + perim * h)
    assert ST.space_albedo(q, s.id) == pytest.approx(want, abs=1e-3)
    bright = dataclasses.replace(p, materials={k: (dataclasses.replace(m, albedo=(0.75, 0.75, 0.75))
                                                   if k.startswith(f"{s.id}/") and m.kind in ("diffuse", "glossy") else m)
                                               for k, m in p.materials.items()})
    k = next(j for j, c in enumerate(p.cameras) if c.space == s.id)
    dark_d = ST.select(q, 16, camera=k)["cycles"]["diffuse_bounces"]
    bright_d = ST.select(bright, 16, camera=k)["cycles"]["diffuse_bounces"]
    assert bright_d > dark_d
    assert "albedo" in ST.select(bright, 16, camera=k)["reasons"]["deep_diffuse"]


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
            assert ref[e.section][k] == v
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
    assert ST.noise_samples(0.03, 4, 0.01) == 36  # 4 * 9 = 36 exactly (no float round-up to 37)
    assert ST.noise_samples(0.021, 4, 0.01) == 18  # 4 * 4.41 = 17.64, rounded up to a whole sample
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


def test_paired_bias_known_answers():
    # a 2 % bias on both faces, the same in both pairs: sqrt(mean(0.02 * 0.02)) = 2 %
    r1, r2 = {"f1": 100.0, "f2": 200.0}, {"f1": 110.0, "f2": 190.0}
    v1 = {k: v * 1.02 for k, v in r1.items()}
    v2 = {k: v * 1.02 for k, v in r2.items()}
    assert math.isclose(ST.paired_bias(v1, r1, v2, r2), 0.02)
    # noise of opposite signs in the two pairs and no bias: E[d1 d2] < 0 here, floored at 0
    assert ST.paired_bias({"f1": 103.0}, {"f1": 100.0}, {"f1": 97.0}, {"f1": 100.0}) == 0.0
    # +3 % and +1 % on one face: sqrt(0.03 * 0.01); per group the larger (fixtures 10 %)
    assert math.isclose(ST.paired_bias({"f1": 103.0}, {"f1": 100.0}, {"f1": 101.0}, {"f1": 100.0}),
                        math.sqrt(0.0003))
    assert math.isclose(ST.paired_bias({"f1": 103.0, "l2": 11.0}, {"f1": 100.0, "l2": 10.0},
                                       {"f1": 101.0, "l2": 11.0}, {"f1": 100.0, "l2": 10.0}), 0.1)
    assert ST.paired_bias({"f1": 1.0}, {"f2": 1.0}, {"f1": 1.0}, {"f2": 1.0}) is None


def test_paired_bench_config_stats_known_answers():
    from cuboidmaps.datasets.synthetic.paired_bench import config_stats, summarise

    ref = {"f1": 100.0, "f2": 200.0, "l3": 10.0}
    runs = [{"f1": 102.0, "f2": 196.0, "l3": 10.0}, {"f1": 98.0, "f2": 204.0, "l3": 10.0}]
    st = config_stats(runs, ref)
    # errors per render: faces sqrt((2 %^2 + 2 %^2) / 2) = 2 % both times; the mean is exact
    assert math.isclose(st["error"], 0.02) and st["mean_bias"] == 0.0
    # noise: relative sd over the two seeds, sqrt(8) / 100 and sqrt(32) / 200, RMS over faces
    assert math.isclose(st["noise"], math.sqrt(8) / 100)
    biased = config_stats([{"f1": 103.0, "f2": 206.0}, {"f1": 103.0, "f2": 206.0}], {"f1": 100.0, "f2": 200.0})
    assert math.isclose(biased["error"], 0.03) and math.isclose(biased["mean_bias"], 0.03) and biased["noise"] == 0.0
    rows = [{"width": 128, "home": "h", "camera": "c", "config": "fixed", "error": 0.04, "cpu_s": 1.0},
            {"width": 128, "home": "h", "camera": "c", "config": "x", "error": 0.02, "cpu_s": 2.0},
            {"width": 128, "home": "g", "camera": "c", "config": "fixed", "error": 0.02, "cpu_s": 1.0},
            {"width": 128, "home": "g", "camera": "c", "config": "x", "error": 0.04, "cpu_s": 0.5}]
    x = summarise(rows)["128"]["x"]
    # per panorama error^2 x CPU over the fixed's: 0.5 and 2.0 -> median 1.25; CPU 2 and 0.5; error 0.5 and 2
    assert x == {"error2_cpu_over_fixed": 1.25, "cpu_over_fixed": 1.25, "error_over_fixed": 1.25, "panoramas": 2}
    assert "time_at_fixed_error_over_fixed" not in x  # rows without noise and 1-spp CPU: no bound
    # the pilots section: predicted over measured 0.5 and 2.0 -> median 1.25, log-sd ln 2
    pil = summarise(rows + [{"section": "pilots", "predicted_over_measured": [0.5, 2.0]}])["pilots"]
    assert pil["median_predicted_over_measured"] == 1.25 and pil["pairs"] == 2 and pil["panoramas"] == 1
    assert math.isclose(pil["log_sd"], math.log(2), abs_tol=1e-3)
    assert summarise(rows)["128"]["x"] == x and "pilots" not in summarise(rows)


def test_time_at_error_known_answers():
    """paired_bench.time_at_error: error^2 = B^2 + noise^2 x 16 / n, B^2 the seeds' mean bias
    less noise^2 / seeds; CPU linear through the 1-spp and 16-spp renders."""
    from cuboidmaps.datasets.synthetic.paired_bench import time_at_error

    # mean bias 2 % over 4 seeds of noise 4 %: all of it is the mean's noise (0.04 / 2), B = 0
    n, cpu = time_at_error(0.04, 0.02, 4, 16, 1.6, 0.1, 0.03)
    assert math.isclose(n, 16 * 0.04 ** 2 / 0.03 ** 2) and math.isclose(cpu, 0.1 + 1.5 * (n - 1) / 15)
    # a real bias: B^2 = 0.03^2 - 0.02^2 / 4 = 0.0008; target 4 %: n = 16 x 0.0004 / (0.0016 - 0.0008) = 8
    n, cpu = time_at_error(0.02, 0.03, 4, 16, 1.6, 0.1, 0.04)
    assert math.isclose(n, 8.0) and math.isclose(cpu, 0.1 + 1.5 * 7 / 15)
    # the bias alone above the target: unreachable; a noise-free configuration below it: 1 spp
    assert time_at_error(0.01, 0.05, 4, 16, 1.6, 0.1, 0.03) is None
    assert time_at_error(0.0, 0.01, 4, 16, 1.6, 0.1, 0.03) == (1.0, 0.1)


def test_paired_bench_bound_known_answers():
    """summarise's bound: per configuration the median over panoramas of time_at_error's CPU at
    the fixed preset's error over the fixed preset's CPU (inf where unreachable, counted)."""
    from cuboidmaps.datasets.synthetic.paired_bench import summarise

    def row(home, config, noise, bias, cpu, error=0.03):
        return {"width": 128, "home": home, "camera": "c", "config": config, "error": error, "noise": noise,
                "mean_bias": bias, "seeds": 4, "samples": 16, "cpu_s": cpu, "cpu_1spp_s": 0.1}

    rows = [row("h", "fixed", 0.03, 0.015, 1.6), row("g", "fixed", 0.03, 0.015, 1.6), row("k", "fixed", 0.03, 0.015, 1.6),
            # h: B = 0, n = 16 x (0.02 / 0.03)^2 = 7.11; g: the bias alone above 3 %; k: noise-free, 1 spp
            row("h", "x", 0.02, 0.01, 0.8), row("g", "x", 0.01, 0.05, 0.8), row("k", "x", 0.0, 0.0, 0.8)]
    s = summarise(rows)["128"]
    t_hx = (0.1 + 0.7 * (16 * (0.02 / 0.03) ** 2 - 1) / 15) / 1.6
    assert s["x"]["unreachable"] == 1 and s["x"]["time_at_fixed_error_over_fixed"] == round(t_hx, 3)  # median of 0.0625, t, inf
    # fixed: B^2 = 0.015^2 - 0.03^2 / 4 = 0: n = 16, its own CPU -> 1.0 on every panorama
    assert s["fixed"]["time_at_fixed_error_over_fixed"] == 1.0 and s["fixed"]["unreachable"] == 0
    assert summarise([r for r in rows if r["home"] != "k"])["128"]["x"]["time_at_fixed_error_over_fixed"] is None


def test_paired_bench_rejects_bad_seeds_and_homes():
    """--seeds below 2 (no spread) and --homes outside the demo's are usage errors naming the
    option, raised before any render."""
    import argparse

    from cuboidmaps.datasets.synthetic.generate import resolve_config
    from cuboidmaps.datasets.synthetic.paired_bench import run
    from cuboidmaps.errors import UsageError

    with pytest.raises(UsageError, match="at least 2 seeds") as e:
        run(argparse.Namespace(quick=True, seeds=1, homes=None))
    assert e.value.field == "--seeds"
    for bad in (0, resolve_config("demo").homes + 1):
        with pytest.raises(UsageError, match="demo homes") as e:
            run(argparse.Namespace(quick=True, seeds=None, homes=bad))
        assert e.value.field == "--homes"


def test_pilot_prediction_carries_the_pilots_error_to_the_final_render():
    """paired_bench.pilot_prediction: two pilots of 2 samples on a quarter of the pixels (4 x
    1/4 = 1 sample's worth at full size) predict error / sqrt(16) at 16 spp."""
    from cuboidmaps.datasets.synthetic.paired_bench import pilot_prediction

    rec = {"pilot_error": 0.08, "pilot_samples": 4, "pilot_resolution": [64, 32]}
    assert math.isclose(pilot_prediction(rec, 128, 16), 0.02)
    assert math.isclose(pilot_prediction(rec, 128, 4), 0.04)
    assert pilot_prediction({**rec, "pilot_error": None}, 128, 16) is None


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
    space lit only through a passageway whatever the count; the denoiser at BALANCED without a
    prefilter under 256 wide. Without one the settings (and so a dataset's bytes) are as before."""
    lit = lambda p: {li.space for li in p.lights} | {w.spaces[0] for w in p.windows}  # noqa: E731
    p, k = _cam_where(lambda p, k, c: c.space not in lit(p))
    k_lit = next(j for j, c in enumerate(p.cameras) if c.space in lit(p))
    assert ST.scene_facts(p, k_lit)["emitters"] < ST.LIGHT_TREE_NOISE_TARGET_MIN
    plain = ST.select(p, 16, camera=k_lit, resolution=128)
    target = ST.select(p, 16, camera=k_lit, resolution=128, noise_target=0.02)
    assert not plain["cycles"]["use_light_tree"] and not target["cycles"]["use_light_tree"]
    assert (plain["cycles"]["denoising_quality"], plain["cycles"]["denoising_prefilter"]) == ("HIGH", "ACCURATE")
    assert (target["cycles"]["denoising_quality"], target["cycles"]["denoising_prefilter"]) == ("BALANCED", "NONE")
    assert "BALANCED" in target["reasons"]["denoiser"] and "noise target" in target["reasons"]["light_tree"]
    many = dataclasses.replace(p, lights=p.lights * (ST.LIGHT_TREE_NOISE_TARGET_MIN // len(p.lights) + 1))
    assert ST.scene_facts(many, k_lit)["emitters"] >= ST.LIGHT_TREE_NOISE_TARGET_MIN
    assert ST.select(many, 16, camera=k_lit, resolution=128, noise_target=0.02)["cycles"]["use_light_tree"]
    passage = ST.select(many, 16, camera=k, resolution=128, noise_target=0.02)
    assert not passage["cycles"]["use_light_tree"] and "passageway" in passage["reasons"]["light_tree"]
    few = dataclasses.replace(p, lights=p.lights[:1], windows=())
    assert not ST.select(few, 16, camera=0, noise_target=0.02)["cycles"]["use_light_tree"]
    # the reference and the off value of the denoiser row keep the fixed preset's denoiser keys
    assert ST.reference(256)["cycles"]["denoising_quality"] == "HIGH"
    assert not ST.select(p, 1024, camera=k_lit, noise_target=0.02)["cycles"]["use_denoising"]


def test_noise_target_drops_the_portals_where_daylight_is_not_the_space_s_light():
    """Window portals (a sampler row of the "scene" section): kept without a noise target (the
    fixed samples' renders as before) and in a space whose own light is daylight through its
    windows; left out with a noise target where the space has a fixture or no window. The
    reference keeps them; `with_effect` / `without_effect` move the scene section."""
    has = lambda p, k, want_fix, want_win: (  # noqa: E731
        (sum(li.space == p.cameras[k].space for li in p.lights) > 0) == want_fix
        and (sum(w.spaces[0] == p.cameras[k].space for w in p.windows) > 0) == want_win)
    p, k = _cam_where(lambda p, k, c: has(p, k, True, True))
    f = ST.scene_facts(p, k)
    assert f["space_fixtures"] >= 1 and f["space_windows"] >= 1
    assert ST.select(p, 16, camera=k, resolution=128)["scene"] == {"window_portals": True}
    target = ST.select(p, 16, camera=k, resolution=128, noise_target=0.02)
    assert target["scene"] == {"window_portals": False} and "fixture" in target["reasons"]["window_portals"]
    assert "window_portals" not in target["cycles"] and ST.reference(64)["scene"] == {"window_portals": True}
    assert ST.with_effect(target, "window_portals")["scene"] == {"window_portals": True}
    assert ST.without_effect(ST.reference(64), "window_portals", target)["scene"] == {"window_portals": False}
    assert ST.pilot_settings(target)["scene"] == {"window_portals": False}
    # a space lit by daylight alone keeps its portals
    day = dataclasses.replace(p, lights=tuple(li for li in p.lights if li.space != p.cameras[k].space))
    kept = ST.select(day, 16, camera=k, resolution=128, noise_target=0.02)
    assert ST.scene_facts(day, k)["space_fixtures"] == 0
    assert kept["scene"] == {"window_portals": True} and "daylight" in kept["reasons"]["window_portals"]
    # a space with no window of its own: the portals are elsewhere
    dark = dataclasses.replace(p, windows=tuple(w for w in p.windows if w.spaces[0] != p.cameras[k].space))
    assert ST.select(dark, 16, camera=k, resolution=128, noise_target=0.02)["scene"] == {"window_portals": False}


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
        assert rec["cycles"]["denoising_prefilter"] == ST.NOISE_TARGET_DENOISER["denoising_prefilter"]  # 64 wide
        assert rec["scene"]["window_portals"] == (rec["facts"]["space_windows"] > 0 and
                                                  rec["facts"]["space_fixtures"] == 0)


@pytest.mark.slow
def test_window_portals_switch_reaches_the_render(tmp_path):
    """`settings.apply` takes the portals out of the render and puts them back: without them the
    same seed gives other pixels (the sky is sampled otherwise), with them again the same bytes."""
    from cuboidmaps import blender, hdrio

    p, k = _cam_where(lambda p, k, c: any(w.spaces[0] == c.space for w in p.windows))
    sel = ST.select(p, 4, camera=k, resolution=64)
    off = json.loads(json.dumps(sel))
    off["scene"]["window_portals"] = False
    variants = [{"name": "with", "settings": sel}, {"name": "without", "settings": off},
                {"name": "with_again", "settings": sel}]
    blender.run_job("cuboidmaps.datasets.synthetic.render_job:render_variants",
                    {"index": STD.index(p), "seed": 0, "plan_config": STANDARD.to_json(), "camera": k,
                     "resolution": 64, "variants": variants, "out_dir": str(tmp_path)}, threads=2)
    a, b, c = (hdrio.read_rgb(tmp_path / f"{n}.exr") for n in ("with", "without", "with_again"))
    assert np.array_equal(a, c) and not np.array_equal(a, b)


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


@pytest.mark.slow
def test_paired_bench_quick_run():
    """bench synth-paired --quick: one 64 x 32 panorama, every configuration with the same two
    seeds; the fixed preset's ratios are 1 and the rows carry what the summary reads."""
    import argparse

    from cuboidmaps.datasets.synthetic.paired_bench import run

    out = run(argparse.Namespace(quick=True))
    s = out["summary"]["64"]
    assert set(s) == {"fixed", "selection", "selection_8_bounces", "tree_on", "tree_off", "prefilter_none",
                      "prefilter_fast", "prefilter_accurate", "undenoised", "undenoised_tree_on", "blue_noise"}
    assert {k: s["fixed"][k] for k in ("error2_cpu_over_fixed", "cpu_over_fixed", "error_over_fixed", "panoramas")} == \
        {"error2_cpu_over_fixed": 1.0, "cpu_over_fixed": 1.0, "error_over_fixed": 1.0, "panoramas": 1}
    assert all(v["time_at_fixed_error_over_fixed"] is None or v["time_at_fixed_error_over_fixed"] > 0 for v in s.values())
    rows = {r["config"]: r for r in out["table"] if r["section"] == "paired"}
    assert rows["selection_8_bounces"]["diffuse_bounces"] == ST.DIFFUSE_BASE
    assert rows["tree_on"]["light_tree"] and not rows["tree_off"]["light_tree"]
    assert rows["prefilter_fast"]["prefilter"] == "FAST" and rows["prefilter_none"]["prefilter"] == "NONE"
    assert rows["undenoised_tree_on"]["light_tree"] and not rows["undenoised_tree_on"]["denoised"]
    assert rows["blue_noise"]["sampling_pattern"] == "BLUE_NOISE"
    assert {r["sampling_pattern"] for c, r in rows.items() if c != "blue_noise"} == {ST.SAMPLING_PATTERN}
    assert all(r["error"] > 0 and r["cpu_s"] > 0 and r["seeds"] == 2 for r in rows.values())
    assert all(0 < r["cpu_1spp_s"] < r["cpu_s"] for r in rows.values())
    from cuboidmaps.datasets.synthetic.paired_bench import PILOT_REPS
    (pil,) = [r for r in out["table"] if r["section"] == "pilots"]
    assert pil["pilot_pairs"] == PILOT_REPS and len(pil["predicted_noise"]) == PILOT_REPS
    assert all(p > 0 for p in pil["predicted_noise"]) and pil["measured_noise"] == rows["selection"]["noise"]
    assert out["summary"]["pilots"]["pairs"] == PILOT_REPS
