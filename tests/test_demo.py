"""The main job end to end on the tiny preset: every registered stage runs, in order, and writes
its summary; a second run resumes (the synthetic homes are not rendered again). Slow."""
import json
import subprocess
import sys

import pytest

from cuboidmaps.demo import STAGES

pytestmark = pytest.mark.slow


def test_demo_tiny_runs_every_stage_and_resumes(tmp_path):
    out = tmp_path / "demo"
    cmd = [sys.executable, "-m", "cuboidmaps", "demo", "--preset", "tiny", "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert [s["name"] for s in summary["stages"]] == [name for name, _ in STAGES]
    res = {s["name"]: s["result"] for s in summary["stages"]}
    assert res["validate"]["ok"] is True
    assert res["label"]["check"]["segmentation_miou"] > 0.95
    assert res["pair"]["homes_in_two_splits"] == 0
    assert (out / "summary.md").read_text().startswith("# cuboidmaps demo")
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stderr[-3000:]
    first = json.loads((out / "summary.json").read_text())["stages"][0]
    assert first["name"] == "synth" and first["result"].get("skipped", 0) == first["result"].get("homes")
