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
            assert o.kind in ("door", "arch") and o.thickness in p.wall_thicknesses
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
            lo, hi = s.wall_extent(w.faces[0])  # on the wall, not across a notch
            assert lo <= w.lo < w.hi <= hi
            assert w.coord == pytest.approx(plane - inward * w.thickness / 2)
            assert 0 < w.bottom < w.top <= s.height - 0.1


def test_cameras_are_clear_of_walls_and_furniture():
    for p in ALL:
        assert p.cameras
        for c in p.cameras:
            s = p.space(c.space)
            x, y, z = c.position
            assert s.inside(x, y, 0.3), (p.id, c.id)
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
            if li.face == "ceiling":  # ceiling fixtures keep off the notches
                for n in s.notches:
                    x0, y0, x1, y1 = s.x0 + li.u0, s.y0 + li.v0, s.x0 + li.u1, s.y0 + li.v1
                    assert x1 <= n[0] or x0 >= n[2] or y1 <= n[1] or y0 >= n[3], (p.id, li.id)
            if li.face != "ceiling":  # wall lamps keep off the openings of their wall and the notches
                lo = s.wall_origin(li.face)
                e_lo, e_hi = s.wall_extent(li.face)
                assert e_lo <= lo + li.u0 and lo + li.u1 <= e_hi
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
            if isinstance(r, S.Quad):  # a door leaf: a vertical rectangle
                assert abs(n[2]) < 1e-9 and abs(np.dot(c[1] - c[0], c[3] - c[0])) < 1e-9
                continue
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


# ---------------------------------------------------------------- harder homes (issue 14)
def _shoelace(ring) -> float:
    v = np.asarray(ring[:-1], dtype=np.float64)
    return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))


def _convex(ring) -> bool:
    v = np.asarray(ring[:-1], dtype=np.float64)
    e = np.roll(v, -1, axis=0) - v
    cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    return bool(np.all(cross >= -1e-9) or np.all(cross <= 1e-9))


def test_notched_rooms_are_non_convex_and_their_plan_polygon_has_their_area():
    notched = 0
    for p in STD:
        home = S.to_home(p)
        for s, room in zip(p.spaces, home.floors[0].rooms):
            ring = [tuple(v) for v in room.polygon]
            assert _shoelace(ring) == pytest.approx(s.area, abs=1e-3)  # counter-clockwise, the notches out
            assert _convex(ring) == (not s.notches), (p.id, s.id)
            if s.notches:
                notched += 1
                assert len(ring) - 1 == 4 + 2 * len(s.notches)
                mb = s.main_box()
                assert (mb[2] - mb[0]) >= P.STANDARD.notch_min_arm - 1e-6
                assert all(s.inside((mb[0] + mb[2]) / 2, (mb[1] + mb[3]) / 2) for _ in (0,))
    assert notched >= 5


def test_rotating_a_home_preserves_areas_and_what_its_cameras_see():
    from dataclasses import replace
    upright = replace(P.STANDARD, world_yaw_deg=(0.0, 0.0))
    for i in (0, 2):
        a, b = P.generate_home(0, i, upright), P.generate_home(0, i, P.STANDARD)
        assert a.world_yaw == 0.0 and abs(b.world_yaw) > 0.05
        ra, rb = S.to_home(a).floors[0].rooms, S.to_home(b).floors[0].rooms
        for x, y in zip(ra, rb):
            assert _shoelace([tuple(v) for v in y.polygon]) == pytest.approx(_shoelace([tuple(v) for v in x.polygon]), abs=2e-3)
        # the cameras turn with the home: the same masks and depths, poses turned by the yaw
        for ca, cb in list(zip(a.cameras, b.cameras))[:2]:
            ma, da = S.truth_mask(a, ca, 16, 32)
            mb, db = S.truth_mask(b, cb, 16, 32)
            assert (ma == mb).mean() > 0.995
            np.testing.assert_allclose(da[ma == mb], db[ma == mb], rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(P.home_to_world(b.world_yaw) @ ca.camera_to_world, cb.camera_to_world, atol=1e-12)
        # truth.json names faces as the rooms' cuboids do: the same sizes whichever the turn
        ta, tb = S.truth_json(a), S.truth_json(b)
        for x, y in zip(ta["spaces"], tb["spaces"]):
            assert sorted(x["size"][:2]) == pytest.approx(sorted(y["size"][:2]), abs=2e-3)


def test_cameras_are_tilted_a_few_degrees_and_the_pose_records_it():
    tilts = []
    for p in STD[:10] + SMALLS[:5]:
        for c in p.cameras:
            assert abs(c.pitch) <= math.radians(3.0) + 1e-9 and abs(c.roll) <= math.radians(3.0) + 1e-9
            m = np.asarray(schema.pose_json(c.camera_to_world)["camera_to_world"])
            assert cv_check(m) is None
            tilt = math.degrees(math.acos(min(1.0, m[2, 2])))  # the panorama's up against world up
            tilts.append(tilt)
            # the tilt of the pose is the drawn pitch and roll (cos tilt = cos pitch cos roll)
            assert math.cos(math.radians(tilt)) == pytest.approx(math.cos(c.pitch) * math.cos(c.roll), abs=1e-9)
    assert max(tilts) > 1.5 and min(tilts) < 1.0


def cv_check(m):
    from cuboidmaps import conventions

    return conventions.check_rigid(m)


def test_walls_vary_in_thickness_and_passageways_take_their_walls():
    assert all(len(p.wall_thicknesses) >= 2 for p in STD[:10])
    for p in STD[:10]:
        lo, hi = P.STANDARD.wall_thickness
        assert all(lo - 1e-9 <= t <= hi + 1e-9 for t in p.wall_thicknesses)
        for o in p.passageways:
            a, b = (p.space(sid) for sid in o.spaces)
            gap = (b.x0 - a.x1) if o.axis == 0 else (b.y0 - a.y1)
            assert o.thickness == pytest.approx(gap, abs=1e-6)


def test_plan_height_error_changes_only_home_json():
    cfg = gen.resolve_config("demo")
    assert cfg.plan.plan_height_error == 0.2
    assert gen.resolve_config("demo", plan_height_error=0.0).plan.plan_height_error == 0.0
    assert gen.resolve_config("tiny").plan.plan_height_error == 0.0
    exact = gen.resolve_config("demo", plan_height_error=0.0).plan
    with pytest.raises(UsageError):
        gen.resolve_config("demo", plan_height_error=-0.1)
    off = []
    for i in range(3):
        a, b = P.generate_home(0, i, exact), P.generate_home(0, i, cfg.plan)
        assert S.scene_rects(a) == S.scene_rects(b)  # the same home is rendered
        ha, hb = S.to_home(a), S.to_home(b)
        _, problems = schema.parse_home(hb.to_json(), "home.json")
        assert problems == []
        ta, tb = S.truth_json(a), S.truth_json(b)
        for s, ra, rb, sa, sb in zip(b.spaces, ha.floors[0].rooms, hb.floors[0].rooms, ta["spaces"], tb["spaces"]):
            assert (ra.floor_z, ra.ceiling_z) == (0.0, s.height)  # an exact plan has the true heights
            assert abs(rb.floor_z) <= 0.2 + 1e-9 and abs(rb.ceiling_z - s.height) <= 0.2 + 1e-9
            off += [abs(rb.floor_z), abs(rb.ceiling_z - s.height)]
            assert (sb["floor_z"], sb["ceiling_z"]) == (0.0, s.height) == (sa["floor_z"], sa["ceiling_z"])
        assert ta["legend"] == tb["legend"] and ta["sees"] == tb["sees"]
    assert max(off) > 0.1 and np.mean(off) > 0.05
    # the identity of the dataset records the error and every distribution number
    ident = gen.dataset_meta(cfg).to_json()["generator"]
    assert ident["version"] == P.GENERATOR_VERSION >= 5
    assert ident["plan"]["plan_height_error"] == 0.2 and ident["plan"]["door_width"] == [0.8, 0.95]
    assert P.PlanConfig.from_json(ident["plan"]) == cfg.plan


def test_the_demo_preset_holds_every_harder_feature():
    cfg = gen.resolve_config("demo")
    for n in (2, cfg.homes):  # the check's two homes already, and the demo's eight
        plans = [P.generate_home(cfg.seed, i, cfg.plan) for i in range(n)]
        assert any(s.notches for p in plans for s in p.spaces)  # an L-shaped room
        assert all(abs(math.sin(2 * p.world_yaw)) > 0.05 for p in plans[:1])  # turned, not by a right angle
        assert all(c.pitch or c.roll for p in plans for c in p.cameras)
        assert any(len(p.wall_thicknesses) > 1 for p in plans)
        assert any(d.state == "half_open" for p in plans for d in p.door_leaves)
        assert any(d.state == "open" for p in plans for d in p.door_leaves)
        assert any(p.skirting for p in plans)


def test_door_leaves_are_quads_the_caster_hits_and_that_block_the_view():
    plan = _two_rooms([("r0", (2.0, 1.45, 1.5)), ("r1", (6.0, 1.45, 1.5))])
    before = {(s["panorama"], s["space"]): s["visible_fraction"] for s in S.visibility(plan)["sees"]}
    # a leaf hinged at the door's y = 1.0 jamb on r0's side, swung 45 degrees into r0
    L = 0.85
    a = np.array([4.0 - 0.005, 1.02])
    b = a + L * np.array([-math.sin(math.radians(45)), math.cos(math.radians(45))])
    leaf = P.DoorLeaf("d0", "p0", "r0", "half_open", 45.0,
                      ((a[0], a[1], 0.01), (b[0], b[1], 0.01), (b[0], b[1], 2.09), (a[0], a[1], 2.09)))
    mats = dict(plan.materials, d0=P.Material("diffuse", albedo=(0.4, 0.3, 0.2)))
    from dataclasses import replace
    leafy = replace(plan, door_leaves=(leaf,), materials=mats)
    after = {(s["panorama"], s["space"]): s["visible_fraction"] for s in S.visibility(leafy)["sees"]}
    assert after.get(("k0", "r1"), 0.0) < before[("k0", "r1")] == 1.0
    # a ray straight at the leaf's middle from k0 hits it at the known distance
    mid = (a + b) / 2
    caster = S.Caster(S.scene_rects(leafy))
    o = np.array([2.0, 1.45, 1.0])
    d = np.array([mid[0], mid[1], 1.0]) - o
    t, k = caster.cast(o, d[None])
    assert caster.rects[k[0]].key == "d0" and t[0] == pytest.approx(1.0, abs=1e-9)
    mask, _ = S.truth_mask(leafy, leafy.cameras[0], 32, 64)
    ids = {e["key"]: e["id"] for e in S.legend(leafy)}
    assert (mask == ids["d0"]).any()


def test_skirting_lines_the_walls_and_counts_as_the_wall():
    p = next(q for q in STD if q.skirting and any(s.notches for s in q.spaces))
    rects = S.scene_rects(p)
    skirt = [r for r in rects if r.material == "skirting"]
    assert skirt and all(r.key.split("/")[1].startswith("wall_") for r in skirt)
    h, d = next(iter(p.skirting.values()))
    assert all(r.hi[-1] <= h + 1e-9 for r in skirt if r.axis != 2) and all(r.c == h for r in skirt if r.axis == 2)
    # no two skirting tops overlap (no z-fighting between the walls' masks)
    tops = [r for r in skirt if r.axis == 2]
    for i in range(len(tops)):
        for j in range(i + 1, len(tops)):
            a, b = tops[i], tops[j]
            ov = min(a.hi[0], b.hi[0]) - max(a.lo[0], b.lo[0]), min(a.hi[1], b.hi[1]) - max(a.lo[1], b.lo[1])
            assert not (ov[0] > 1e-9 and ov[1] > 1e-9), (a, b)


def test_truth_names_faces_as_the_labelling_cuboid_does():
    from cuboidmaps.labeling import cuboids as cb

    for p in STD[:6]:
        home = S.to_home(p)
        tr = S.truth_json(p)
        for room, ts in zip(home.floors[0].rooms, tr["spaces"]):
            c = cb.plan_cuboid(room)
            assert (c.width, c.depth) == pytest.approx((ts["cuboid"]["width"], ts["cuboid"]["depth"]), abs=1e-4)
            assert c.yaw == pytest.approx(ts["cuboid"]["yaw"], abs=1e-6)
            # each polygon edge's cuboid face (labelling) is the truth's name of that wall
            names = {e["face"] for e in tr["legend"] if e["kind"] == "space_face" and e["space"] == room.id}
            assert set(cb.edge_faces(room, c)) <= names


def test_kernel_plan_box_and_face_of_normal_known_answers():
    yaw = math.radians(30)
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    L = np.array([(0, 0), (4, 0), (4, 2), (2, 2), (2, 3), (0, 3)], dtype=float)  # an L, 4 x 3 box
    centre, y, w, d = geometry.plan_box(L @ R.T + (10.0, -5.0))
    assert y == pytest.approx(yaw) and (w, d) == pytest.approx((4.0, 3.0))
    assert np.allclose(centre, R @ (2.0, 1.5) + (10.0, -5.0))
    assert geometry.face_of_normal(yaw, R @ (1.0, 0.0)) == "wall_xmax"
    assert geometry.face_of_normal(yaw, R @ (0.0, -1.0)) == "wall_ymin"
    # turned by more than 45 degrees the frame is the nearest quarter turn: +x of the home is +y of the cuboid
    yaw2 = math.radians(100)
    R2 = np.array([[math.cos(yaw2), -math.sin(yaw2)], [math.sin(yaw2), math.cos(yaw2)]])
    _, y2, w2, d2 = geometry.plan_box(L @ R2.T)
    assert y2 == pytest.approx(math.radians(10)) and (w2, d2) == pytest.approx((3.0, 4.0))
    assert geometry.face_of_normal(y2, R2 @ (1.0, 0.0)) == "wall_ymax"


def test_the_synth_stage_table_lists_each_homes_features():
    from cuboidmaps.datasets.synthetic import demo_stage

    cfg = gen.resolve_config("demo")
    lines = demo_stage.homes_table(cfg.seed, 3, cfg.plan).splitlines()
    assert len(lines) == 2 + 3 and all(line.count("|") == 10 for line in lines)
    p = P.generate_home(cfg.seed, 0, cfg.plan)
    cells = [c.strip() for c in lines[2].split("|")[1:-1]]
    assert cells[0] == p.id and int(cells[2]) == sum(bool(s.notches) for s in p.spaces)
    assert float(cells[3]) == pytest.approx(math.degrees(p.world_yaw), abs=0.05)
    assert 0 < float(cells[8]) <= 0.2
