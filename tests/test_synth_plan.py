"""The synthetic home generator without Blender: plans, geometry, truth, settings, flags."""
import json
import math

import numpy as np
import pytest

from cuboidmaps import geometry, schema
from cuboidmaps.datasets.synthetic import generate as gen
from cuboidmaps.datasets.synthetic import plan as P
from cuboidmaps.datasets.synthetic import scene as S
from cuboidmaps.datasets.synthetic import settings as ST
from cuboidmaps.errors import UsageError

STD = [P.generate_home(0, i, P.STANDARD) for i in range(40)]
SMALLS = [P.generate_home(0, i, P.SMALL) for i in range(20)]
ALL = STD + SMALLS


def _dump(x) -> str:
    return json.dumps(x, sort_keys=True)


def test_same_seed_same_home_and_truth_bytes():
    for i in (0, 7):
        a, b = P.generate_home(3, i), P.generate_home(3, i)
        assert _dump(S.to_home(a).to_json()) == _dump(S.to_home(b).to_json())
        assert _dump(S.truth_json(a)) == _dump(S.truth_json(b))
    assert _dump(S.to_home(P.generate_home(3, 0)).to_json()) != _dump(S.to_home(P.generate_home(4, 0)).to_json())
    assert _dump(S.to_home(P.generate_home(3, 0)).to_json()) != _dump(S.to_home(P.generate_home(3, 1)).to_json())


def test_every_home_is_valid_raw_format():
    for p in ALL:
        home = S.to_home(p)
        _, problems = schema.parse_home(home.to_json(), "home.json")
        assert problems == [], (p.id, problems[:3])
        assert [r.id for r in home.panoramas] == [c.id for c in p.cameras]


def test_space_sizes_span_the_thesis_bins_and_kinds():
    rooms = [s for p in STD for s in p.spaces if s.kind == "room"]
    dims = np.array([s.size for s in rooms])
    horiz = dims[:, :2]
    assert horiz.min() <= 2.6 and horiz.max() >= 7.0  # small (2.5) to large (9) bins
    assert np.median(horiz) == pytest.approx(4.0, abs=1.0)  # around the medium bin (4.5)
    assert dims[:, 2].min() >= 2.3 and dims[:, 2].max() >= 3.5 and dims[:, 2].max() <= 4.8
    kinds = {s.kind for p in STD for s in p.spaces}
    assert kinds == {"room", "corridor", "closet"}
    for p in ALL:
        for s in p.spaces:
            w, d, h = s.size
            assert min(w, d) >= 0.9 and h >= 2.3
            if s.kind == "closet":
                assert min(w, d) <= 1.6 and max(w, d) <= 3.3
            if s.kind == "corridor":
                assert min(w, d) <= 1.6 and max(w, d) >= 4.0


def test_passageways_lie_on_the_shared_wall_of_the_two_spaces():
    for p in ALL:
        for o in p.passageways:
            a, b = (p.space(sid) for sid in o.spaces)
            assert o.kind in ("door", "arch") and o.thickness == p.wall_thickness
            for s, face in zip((a, b), o.faces):
                axis, plane, inward = s.wall_plane(face)
                assert axis == o.axis
                # the wall face sits half a thickness from the centre line, on the space's side
                assert plane == pytest.approx(o.coord + inward * o.thickness / 2, abs=1e-6)
                lo, hi = s.wall_extent(face)
                assert lo - 1e-6 <= o.lo < o.hi <= hi + 1e-6
                assert o.top <= s.height - 0.05
            assert o.hi - o.lo >= 0.6 and o.bottom == 0.0 and o.top >= 1.8


def test_every_space_is_reachable_and_closets_have_one_door():
    for p in ALL:
        adj = {s.id: set() for s in p.spaces}
        for o in p.passageways:
            adj[o.spaces[0]].add(o.spaces[1])
            adj[o.spaces[1]].add(o.spaces[0])
        seen, todo = set(), [p.spaces[0].id]
        while todo:
            k = todo.pop()
            if k not in seen:
                seen.add(k)
                todo += list(adj[k])
        assert seen == set(adj), p.id
        for s in p.spaces:
            if s.kind == "closet":
                assert len(adj[s.id]) == 1


def test_windows_are_on_exterior_walls_below_the_ceiling():
    for p in ALL:
        W, D = p.footprint
        assert p.windows, p.id  # every home has daylight
        for w in p.windows:
            s = p.space(w.spaces[0])
            axis, plane, inward = s.wall_plane(w.faces[0])
            assert plane in ((0.0, W) if axis == 0 else (0.0, D))
            assert w.coord == pytest.approx(plane - inward * w.thickness / 2)
            assert 0 < w.bottom < w.top <= s.height - 0.1


def test_cameras_are_clear_of_walls_and_furniture():
    for p in ALL:
        assert p.cameras
        for c in p.cameras:
            s = p.space(c.space)
            x, y, z = c.position
            assert s.x0 + 0.3 <= x <= s.x1 - 0.3 and s.y0 + 0.3 <= y <= s.y1 - 0.3, (p.id, c.id)
            assert 1.2 <= z <= 1.7
            for f in p.furniture:
                assert not (f.x0 - 0.5 < x < f.x1 + 0.5 and f.y0 - 0.5 < y < f.y1 + 0.5), (p.id, c.id, f.id)
        for s in p.spaces:
            pos = [c.position for c in p.cameras if c.space == s.id]
            assert 1 <= len(pos) <= max(P.STANDARD.max_panos_per_space, P.SMALL.max_panos_per_space)
            for i in range(len(pos)):
                for j in range(i + 1, len(pos)):
                    assert math.dist(pos[i][:2], pos[j][:2]) >= 0.8 - 1e-9


def test_lights_sit_on_their_faces_within_the_thesis_range():
    kinds = set()
    for p in ALL:
        for li in p.lights:
            kinds.add(li.kind)
            s = p.space(li.space)
            _, _, _, (U, V) = P.face_frame(s, li.face)
            assert 0 <= li.u0 < li.u1 <= U and 0 <= li.v0 < li.v1 <= V
            assert P.LIGHT_STRENGTH[0] <= li.strength <= P.LIGHT_STRENGTH[1]
            assert np.mean(li.colour) == pytest.approx(1.0, abs=1e-3)
            if li.face != "ceiling":  # wall lamps keep off the openings of their wall
                lo = s.wall_extent(li.face)[0]
                for o in p.passageways + p.windows:
                    for sid, f in zip(o.spaces, o.faces):
                        if sid == s.id and f == li.face:
                            assert li.u1 <= o.lo - lo or li.u0 >= o.hi - lo or li.v1 <= o.bottom or li.v0 >= o.top
    # the standard homes also carry the harder fixtures (PlanConfig.extra_fixtures), the small ones not
    assert kinds == {"panel", "spot", "wall_lamp", "small_spot", "strip", "shaded_lamp"}
    assert {li.kind for p in SMALLS for li in p.lights} <= {"panel", "spot", "wall_lamp"}
    temps = [li.temperature_k for p in ALL for li in p.lights]
    assert min(temps) < 3300 and max(temps) > 5000  # warm and cool
    unlit = sum(1 for p in ALL for s in p.spaces if not any(li.space == s.id for li in p.lights))
    multi = sum(1 for p in ALL for s in p.spaces if sum(li.space == s.id for li in p.lights) >= 2)
    assert unlit > 0 and multi > 0
    assert any(m.kind == "glossy" for p in ALL for m in p.materials.values())
    assert any(p.furniture for p in ALL) and any(not p.furniture for p in ALL)


def test_rects_are_consistent_with_the_legend_and_face_inward():
    for p in STD[:10]:
        keys = {e["key"] for e in S.legend(p)}
        rects = S.scene_rects(p)
        assert {r.key for r in rects} == keys
        for r in rects:
            c = r.corners()
            n = np.cross(c[1] - c[0], c[2] - c[1])
            assert n[r.axis] * r.normal > 0 and abs(n[[k for k in range(3) if k != r.axis]]).max() < 1e-9


def _two_rooms(cameras):
    """Two 4 x 3 rooms along x joined by a door at x = 4.05 (wall 0.1 thick), y 1..1.9."""
    rooms = (P.Space("r0", "room", 0.0, 0.0, 4.0, 3.0, 2.6), P.Space("r1", "room", 4.1, 0.0, 8.1, 3.0, 2.6))
    door = P.Opening("p0", "door", ("r0", "r1"), ("wall_xmax", "wall_xmin"), 0, 4.05, 1.0, 1.9, 0.0, 2.1, 0.1)
    mats = {f"{s.id}/{f}": P.Material("diffuse", albedo=(0.5, 0.5, 0.5)) for s in rooms for f in P.cv.FACE_NAMES}
    mats["p0"] = P.Material("diffuse", albedo=(0.5, 0.5, 0.5))
    cams = tuple(P.Camera(f"k{i}", sid, pos, 0.3 * i, None) for i, (sid, pos) in enumerate(cameras))
    sky = P.Sky(5000.0, (1.0, 1.0, 1.0), 6500.0, 0.0, (0.0, 0.0, 1.0), (1.0, 1.0, 1.0), 0.53)
    return P.HomePlan(id="home0000", seed=0, index=0, wall_thickness=0.1, exterior_thickness=0.25,
                      footprint=(8.1, 3.0), spaces=rooms, passageways=(door,), windows=(), lights=(), furniture=(),
                      cameras=cams, materials=mats, sky=sky)


def test_visibility_through_a_door_by_ray_casting():
    plan = _two_rooms([("r0", (2.0, 1.45, 1.5)), ("r1", (6.0, 1.45, 1.5)), ("r0", (3.95, 0.2, 1.5)),
                       ("r1", (6.0, 2.8, 1.5))])
    vis = S.visibility(plan)
    sees = {(s["panorama"], s["space"]): s for s in vis["sees"]}
    assert sees[("k0", "r1")]["visible_fraction"] == 1.0  # square on to the door
    assert sees[("k1", "r0")]["visible_fraction"] == 1.0
    assert ("k2", "r1") not in sees  # beside the door, 5 cm off its wall: the jamb hides it
    assert 0 < sees[("k3", "r0")]["visible_fraction"] < 1  # oblique: the tunnel clips part
    f = sees[("k0", "r1")]["viewer_faces"]
    assert f == {"front": "wall_xmin", "back": "wall_xmax", "left": "wall_ymax", "right": "wall_ymin"}
    pairs = {(p["source"], p["destination"]) for p in vis["pairs"]}
    assert ("k0", "k1") in pairs and ("k1", "k0") in pairs
    assert ("k2", "k1") not in pairs and ("k0", "k3") not in pairs  # k0 -> k3 passes the wall
    # the opening's centre direction, in k0's panorama frame (yaw 0): straight ahead (+x)
    d = sees[("k0", "r1")]["centre_direction"]
    assert d[0] > 0.9 and abs(d[1]) < 0.1
    assert sees[("k0", "r1")]["centre_uv"][0] == pytest.approx(0.5, abs=0.02)


def test_truth_mask_depth_matches_ray_box_in_a_closed_room():
    plan = _two_rooms([("r0", (2.0, 1.45, 1.5))])
    cam = plan.cameras[0]
    mask, depth = S.truth_mask(plan, cam, 32, 64)
    ids = {e["key"]: e["id"] for e in S.legend(plan)}
    own = np.isin(mask, [ids[f"r0/{f}"] for f in P.cv.FACE_NAMES])
    o, d = geometry.equirect_rays(32, 64, cam.camera_to_world, dtype=np.float64)
    _, t_exit, _, _ = geometry.ray_box(o, d, (0, 0, 0), (4.0, 3.0, 2.6))
    assert own.mean() > 0.9
    np.testing.assert_allclose(depth[own], t_exit[own], rtol=1e-5)
    through = ~own  # through the door: beyond the wall plane, in the neighbour or the tunnel
    assert np.all(depth[through] > t_exit[through] - 1e-6)


def test_truth_json_lists_lights_windows_boxes_and_legend():
    p = next(q for q in STD if q.lights and q.windows and q.furniture)
    tr = S.truth_json(p)
    assert {li["id"] for li in tr["lights"]} == {li.id for li in p.lights}
    for li in tr["lights"]:
        c = np.array(li["corners"])
        assert c.shape == (4, 3)
        assert li["rect_fraction"]["u"][1] <= 1 and li["area_fraction"] > 0
    assert len(tr["windows"]) == len(p.windows) and all(w["sky_strength"] > 0 for w in tr["windows"])
    assert [s["id"] for s in tr["spaces"]] == [s.id for s in p.spaces]
    ids = [e["id"] for e in tr["legend"]]
    assert ids == list(range(1, len(ids) + 1))
    assert all("material" in e for e in tr["legend"])
    assert tr["pairs"] and tr["sees"]


def test_settings_follow_the_scene():
    plain = next(p for p in STD if not p.has_glossy)
    glossy = next(p for p in STD if any(m.kind == "glossy" for m in p.materials.values()))
    a, b = ST.select(plain, 16), ST.select(glossy, 16)
    assert a["cycles"]["glossy_bounces"] == 0 and b["cycles"]["glossy_bounces"] > 0
    assert a["cycles"]["transmission_bounces"] == 0 == b["cycles"]["transmission_bounces"]
    assert a["cycles"]["transparent_max_bounces"] > 0  # windows
    assert not a["cycles"]["caustics_reflective"] and not a["cycles"]["caustics_refractive"]
    assert b["cycles"]["caustics_reflective"] and not b["cycles"]["caustics_refractive"]
    assert "reflective_caustics" in a["effects_off"] and "reflective_caustics" not in b["effects_off"]
    assert a["approximations"] == ["deep_diffuse", "unclamped"] and b["cycles"]["blur_glossy"] == 0.0
    assert "glossy" in a["effects_off"] and "glossy" not in b["effects_off"]
    assert a["cycles"]["use_denoising"] and not ST.select(plain, 1024)["cycles"]["use_denoising"]
    assert not ST.select(plain, 8)["cycles"]["use_adaptive_sampling"]
    assert set(a["passes"]) == {"Combined", "Depth", "IndexOB"}
    on = ST.with_effect(a, "glossy")
    assert on["cycles"]["glossy_bounces"] == 8 and a["cycles"]["glossy_bounces"] == 0
    ref = ST.reference(64)
    off = ST.without_effect(ref, "reflective_caustics", a)
    assert not off["cycles"]["caustics_reflective"] and ref["cycles"]["caustics_reflective"]
    assert off["cycles"]["max_bounces"] >= off["cycles"]["diffuse_bounces"] + off["cycles"]["glossy_bounces"]


@pytest.mark.parametrize("kw, flag", [({"homes": -1}, "--homes"), ({"homes": 0}, "--homes"),
                                      ({"resolution": 0}, "--resolution"), ({"resolution": 129}, "--resolution"),
                                      ({"samples": 0}, "--samples"), ({"seed": -3}, "--seed")])
def test_bad_values_are_refused(kw, flag):
    with pytest.raises(UsageError) as e:
        gen.resolve_config("tiny", **kw)
    assert e.value.field == flag


def test_an_output_folder_holding_another_dataset_is_refused_and_left_alone(tmp_path):
    cfg = gen.resolve_config("tiny")
    out = tmp_path / "ds"
    out.mkdir()
    schema.write_json(out / schema.DATASET_JSON, gen.dataset_meta(gen.resolve_config("tiny", seed=5)).to_json())
    before = (out / schema.DATASET_JSON).read_bytes()
    with pytest.raises(UsageError) as e:
        gen.generate(out, cfg, executor="serial", progress=False)
    assert "different dataset" in e.value.message and "seed 5 here, 0 asked" in e.value.message
    assert (out / schema.DATASET_JSON).read_bytes() == before and sorted(out.iterdir()) == [out / "dataset.json"]
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(UsageError, match="not empty"):
        gen.generate(other, cfg, executor="serial", progress=False)
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]
    assert gen.check_output(tmp_path / "new", cfg) is False and not (tmp_path / "new").exists()


def test_cli_bad_flags_exit_2_and_write_nothing(tmp_path, capsys):
    from cuboidmaps.cli import main

    out = tmp_path / "x"
    for argv in (["--homes", "-2"], ["--resolution", "0"], ["--workers", "0"], ["--samples", "-1"]):
        assert main(["synth", "--out", str(out), "--preset", "tiny", *argv]) == 2
        err = capsys.readouterr().err
        assert "cuboidmaps synth: error:" in err and argv[0] in err and "Traceback" not in err
        assert not out.exists()


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path):
    homes = tmp_path / "homes"
    dead = homes / ".tmp-home0003-999999999"
    alive = homes / f".tmp-home0004-{__import__('os').getpid()}"
    dead.mkdir(parents=True)
    alive.mkdir()
    assert gen.remove_stale_temporaries(tmp_path) == [dead.name]
    assert not dead.exists() and alive.exists()
