"""`cuboidmaps validate`: a clean dataset passes; each malformed input is named by file and field."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cuboidmaps import hdrio, schema
from cuboidmaps.cli import main
from cuboidmaps.validate import validate_dataset

HOME = "homes/h0000/home.json"
PANO = "homes/h0000/panos/k0"


def _edit_json(rel, fn):
    def mutate(root: Path):
        p = root / rel
        v = json.loads(p.read_text())
        fn(v)
        p.write_text(json.dumps(v))
    return mutate


def _room(v, i=0):
    return v["floors"][0]["rooms"][i]


def _pass(v):
    return v["floors"][0]["passageways"][0]


def _write(rel, data: bytes):
    def mutate(root):
        (root / rel).write_bytes(data)
    return mutate


def _rgb_edit(fn):
    def mutate(root):
        p = root / PANO / "rgb.exr"
        a = hdrio.read_rgb(p)
        fn(a)
        hdrio.write_rgb(p, a)
    return mutate


def _depth_edit(fn):
    def mutate(root):
        p = root / PANO / "depth.exr"
        a = hdrio.read_depth(p, allow_nonfinite=True)
        a = fn(a) if fn(a.copy()) is not None else a
        hdrio.write_depth(p, a)
    return mutate


def _set(d, k, v):
    d[k] = v


def _truncate(rel):
    def mutate(root):
        p = root / rel
        b = p.read_bytes()
        p.write_bytes(b[: len(b) // 2])
    return mutate


def _depth_nan(a):
    a[3, 4] = np.nan
    return a


def _depth_neg(a):
    a[2, 2] = -1.0
    return a


def _remove(rel):
    def mutate(root):
        (root / rel).unlink()
    return mutate


# (id, mutation, file the problem must name, field fragment, message fragment)
CASES = [
    ("dataset-json-syntax", _write("dataset.json", b"{not json"), "dataset.json", "line 1", "invalid JSON"),
    ("dataset-missing-name", _edit_json("dataset.json", lambda v: v.pop("name")), "dataset.json", "name", "missing"),
    ("dataset-bad-version", _edit_json("dataset.json", lambda v: _set(v, "format_version", 99)), "dataset.json", "format_version", "99"),
    ("dataset-bad-units", _edit_json("dataset.json", lambda v: _set(v, "units", "feet")), "dataset.json", "units", "metres"),
    ("dataset-bad-scale", _edit_json("dataset.json", lambda v: _set(v, "hdr_scale", -2)), "dataset.json", "hdr_scale", "> 0"),
    ("dataset-bad-source", _edit_json("dataset.json", lambda v: _set(v, "source", "web")), "dataset.json", "source", "expected one of"),
    ("dataset-threshold-range", _edit_json("dataset.json", lambda v: v["thresholds"].update(grow_fraction=1.5)), "dataset.json", "thresholds.grow_fraction", "(0, 1)"),
    ("dataset-no-thresholds", _edit_json("dataset.json", lambda v: v.pop("thresholds")), "dataset.json", "thresholds", "missing"),
    ("home-json-syntax", _write(HOME, b"[1, 2"), "home.json", "line", "invalid JSON"),
    ("home-not-object", _write(HOME, b"[]"), "home.json", "", "expected an object"),
    ("home-id-mismatch", _edit_json(HOME, lambda v: _set(v, "home_id", "other")), "home.json", "home_id", "folder name"),
    ("polygon-not-closed", _edit_json(HOME, lambda v: _room(v)["polygon"].pop()), "home.json", "rooms[0].polygon", "not closed"),
    ("polygon-self-intersecting", _edit_json(HOME, lambda v: _set(_room(v), "polygon", [[0, 0], [4, 3], [4, 0], [0, 3], [0, 0]])), "home.json", "rooms[0].polygon", "not simple"),
    ("polygon-too-few", _edit_json(HOME, lambda v: _set(_room(v), "polygon", [[0, 0], [1, 0], [0, 0]])), "home.json", "rooms[0].polygon", "at least 3"),
    ("polygon-bad-point", _edit_json(HOME, lambda v: _room(v)["polygon"].__setitem__(1, [4, "x"])), "home.json", "rooms[0].polygon[1]", "two finite numbers"),
    ("room-ceiling-below-floor", _edit_json(HOME, lambda v: _set(_room(v), "ceiling_z", -1.0)), "home.json", "rooms[0].ceiling_z", "above floor_z"),
    ("room-bad-kind", _edit_json(HOME, lambda v: _set(_room(v), "kind", "garage")), "home.json", "rooms[0].kind", "expected one of"),
    ("room-duplicate-id", _edit_json(HOME, lambda v: _set(_room(v, 1), "id", "r0")), "home.json", "rooms[1].id", "duplicate room id"),
    ("passage-not-on-wall", _edit_json(HOME, lambda v: _set(_pass(v), "segment", [[2, 1], [2, 2]])), "home.json", "passageways[0].segment", "wall shared"),
    ("passage-unknown-room", _edit_json(HOME, lambda v: _set(_pass(v), "rooms", ["r0", "r9"])), "home.json", "passageways[0].rooms[1]", "'r9'"),
    ("passage-same-room", _edit_json(HOME, lambda v: _set(_pass(v), "rooms", ["r0", "r0"])), "home.json", "passageways[0].rooms", "two different rooms"),
    ("passage-top-below-bottom", _edit_json(HOME, lambda v: _set(_pass(v), "top_z", -0.5)), "home.json", "passageways[0].top_z", "above bottom_z"),
    ("passage-zero-length", _edit_json(HOME, lambda v: _set(_pass(v), "segment", [[4, 1], [4, 1]])), "home.json", "passageways[0].segment", "zero length"),
    ("window-off-wall", _edit_json(HOME, lambda v: _set(v["floors"][0]["windows"][0], "segment", [[1, 1], [2, 1]])), "home.json", "windows[0].segment", "not on a wall"),
    ("pano-unknown-room", _edit_json(HOME, lambda v: _set(v["panoramas"][0], "room", "r7")), "home.json", "panoramas[0].room", "'r7'"),
    ("pano-duplicate-id", _edit_json(HOME, lambda v: _set(v["panoramas"][1], "id", "k0")), "home.json", "panoramas[1].id", "duplicate panorama"),
    ("pano-folder-missing", _edit_json(HOME, lambda v: v["panoramas"].append({"id": "k9", "floor": "f0", "room": "r0"})), "home.json", "panoramas[k9]", "not found"),
    ("pose-not-rigid", _edit_json(f"{PANO}/pose.json", lambda v: v["camera_to_world"][0].__setitem__(0, 2.0)), "pose.json", "camera_to_world", "orthonormal"),
    ("pose-wrong-shape", _edit_json(f"{PANO}/pose.json", lambda v: v["camera_to_world"].pop()), "pose.json", "camera_to_world", "4x4"),
    ("pose-reflection", _edit_json(f"{PANO}/pose.json", lambda v: v["camera_to_world"][2].__setitem__(2, -1.0)), "pose.json", "camera_to_world", "reflection"),
    ("pose-missing", _remove(f"{PANO}/pose.json"), "pose.json", "", "file not found"),
    ("rgb-missing", _remove(f"{PANO}/rgb.exr"), "rgb.exr", "", "file not found"),
    ("rgb-truncated", _truncate(f"{PANO}/rgb.exr"), "rgb.exr", "", "decod"),
    ("rgb-not-exr", _write(f"{PANO}/rgb.exr", b"hello"), "rgb.exr", "", "bad magic"),
    ("rgb-nan", _rgb_edit(lambda a: a.__setitem__((1, 2, 0), np.nan)), "rgb.exr", "RGB", "non-finite"),
    ("rgb-negative", _rgb_edit(lambda a: a.__setitem__((1, 2, 0), -5.0)), "rgb.exr", "RGB", "negative"),
    ("depth-nan", _depth_edit(_depth_nan), "depth.exr", "Z", "NaN"),
    ("depth-negative", _depth_edit(_depth_neg), "depth.exr", "Z", "<= 0"),
    ("depth-size-mismatch", lambda root: hdrio.write_depth(root / PANO / "depth.exr", np.ones((16, 32), np.float32)), "depth.exr", "size", "rgb.exr is 64x32"),
    ("unlisted-pano-folder", lambda root: (root / "homes/h0000/panos/extra").mkdir(), "extra", "", "not listed"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_malformed_input_named(tiny_dataset, case):
    _, mutate, file_part, field_part, msg_part = case
    mutate(tiny_dataset)
    problems = validate_dataset(tiny_dataset)
    assert problems, "expected a problem"
    hits = [p for p in problems if p.path.endswith(file_part) and field_part in p.field and msg_part in p.message]
    assert hits, f"no problem naming {file_part} / {field_part} / {msg_part!r} in {[str(p) for p in problems]}"


def test_enough_distinct_malformed_inputs():
    assert len({c[0] for c in CASES}) >= 25


def test_clean_dataset_passes(tiny_dataset):
    assert validate_dataset(tiny_dataset) == []


def test_cli_exit_codes_and_json(tiny_dataset, capsys):
    assert main(["validate", str(tiny_dataset)]) == 0
    assert main(["validate", str(tiny_dataset), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out == {"ok": True, "problems": []}
    _edit_json(HOME, lambda v: _set(_room(v), "ceiling_z", -1.0))(tiny_dataset)
    assert main(["validate", str(tiny_dataset), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False and set(out["problems"][0]) == {"path", "field", "message"}
    assert main(["validate", str(tiny_dataset / "nope")]) == 2
    assert main(["validate"]) == 2
    assert main(["validate", str(tiny_dataset), "--bogus"]) == 2


def test_cli_one_line_per_problem_no_traceback(tiny_dataset):
    _edit_json(HOME, lambda v: _set(_room(v), "ceiling_z", -1.0))(tiny_dataset)
    _write(f"{PANO}/rgb.exr", b"junk")(tiny_dataset)
    r = subprocess.run([sys.executable, "-m", "cuboidmaps", "validate", str(tiny_dataset)],
                       capture_output=True, text=True)
    assert r.returncode == 1
    assert "Traceback" not in r.stdout + r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 2 and any("home.json: floors[0].rooms[0].ceiling_z" in l for l in lines)
    assert any("rgb.exr" in l and "bad magic" in l for l in lines)


def test_schema_objects_round_trip(tiny_dataset):
    home = schema.load_home(tiny_dataset / "homes/h0000")
    again, probs = schema.parse_home(json.loads(json.dumps(home.to_json())), "x")
    assert probs == [] and again == home
    meta = schema.load_dataset_meta(tiny_dataset)
    again, probs = schema.parse_dataset_meta(meta.to_json(), "x")
    assert probs == [] and again == meta
    pose = schema.load_pose(tiny_dataset / PANO)
    again, probs = schema.parse_pose(schema.pose_json(pose), "x")
    assert probs == [] and np.array_equal(again, pose)


def test_wall_thickness_tolerance():
    """A passageway on the centre line of a 0.2 m wall between rooms whose polygons are the
    inner faces is on both walls; one 0.3 m off is not."""
    def home(x):
        return {"format_version": 1, "home_id": "h", "panoramas": [], "floors": [{"id": "f", "rooms": [
            {"id": "a", "kind": "room", "polygon": [[0, 0], [3.9, 0], [3.9, 3], [0, 3], [0, 0]], "floor_z": 0, "ceiling_z": 2.5},
            {"id": "b", "kind": "room", "polygon": [[4.1, 0], [7, 0], [7, 3], [4.1, 3], [4.1, 0]], "floor_z": 0, "ceiling_z": 2.5}],
            "passageways": [{"id": "p", "kind": "arch", "rooms": ["a", "b"], "segment": [[x, 1], [x, 2]],
                             "bottom_z": 0, "top_z": 2.1, "thickness": 0.2}]}]}
    assert schema.parse_home(home(4.0), "h.json")[1] == []
    assert schema.parse_home(home(4.3), "h.json")[1]
