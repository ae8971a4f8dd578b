"""The consistency demo stage: every method's maps along the envmap stage's path through the
method interface, against the truth by the temporal-difference error (known answers: the
truth's own sequence scores 0, a frozen one exactly 1)."""
import json
import shutil

import numpy as np
import pytest

from cuboidmaps import hdrio, schema
from cuboidmaps.demo import DemoContext
from cuboidmaps.metrics import consistency_stage as cs
from cuboidmaps.metrics import envmap_stage


def test_area_resize_is_the_box_average():
    m = np.arange(4 * 8 * 3, dtype=np.float32).reshape(4, 8, 3)
    half = cs.area_resize(m, 2, 4)
    want = m.reshape(2, 2, 4, 2, 3).mean(axis=(1, 3))
    assert half.dtype == np.float32 and np.allclose(half, want, rtol=1e-6)
    assert cs.area_resize(m, 4, 8) is m


def test_path_pair_prefers_the_test_split(tmp_path):
    import pandas as pd

    rows = [{"home": "h0", "dest_room": "r0", "source": "p2", "passageway": "d0", "split": "train"},
            {"home": "h0", "dest_room": "r0", "source": "p9", "passageway": "d1", "split": "test"},
            {"home": "h0", "dest_room": "r0", "source": "p1", "passageway": "d3", "split": "test"},
            {"home": "h0", "dest_room": "r1", "source": "p0", "passageway": "d0", "split": "test"}]
    pd.DataFrame(rows).to_parquet(tmp_path / "pairs.parquet")
    assert cs.path_pair(tmp_path, "h0", "r0")["source"] == "p1"
    assert cs.path_pair(tmp_path, "h0", "r7") is None


def test_methods_along_the_path_against_a_truth(tiny_pairs, tmp_path):
    dataset, pairs = tiny_pairs
    ctx = DemoContext(out=tmp_path / "demo", preset="tiny")
    ctx.out.mkdir()
    (ctx.out / "dataset").symlink_to(dataset, target_is_directory=True)
    (ctx.out / "pairs").symlink_to(pairs, target_is_directory=True)
    ctx.results["envmap"] = envmap_stage.demo_stage(ctx)
    # the analytic dataset has no generator scene, so no Cycles truth: the summary says so
    first = cs.demo_stage(ctx)
    assert "truth_note" in first and "consistency/consistency.md" not in first["files"]
    assert set(first["sequences"]["cuboid-gt"]) == {"map_change_mean"}
    a_map = ctx.out / "consistency" / "cuboid-gt" / "maps" / "path_0003.exr"
    stamp = a_map.stat().st_mtime_ns
    # stand the thesis blend's frames in for the truth (they change at every step), so that the
    # answers are known: that sequence scores 0, a frozen one exactly 1
    path_json = ctx.out / "envmap" / "path" / "consistency.json"
    rep, _ = schema.read_json(path_json)
    truth_dir = ctx.out / "stand_in_truth"
    truth_dir.mkdir()
    rep["sequence_paths"]["truth"] = [str(shutil.copy(p, truth_dir / f"t{k}.exr"))
                                     for k, p in enumerate(rep["sequence_paths"]["blended"])]
    schema.write_json(path_json, rep)
    res = cs.demo_stage(ctx)
    json.dumps(res)
    assert a_map.stat().st_mtime_ns == stamp  # resumed: the maps are not predicted again
    seqs = res["sequences"]
    # the methods that run without training answer at every point; trained ones without a
    # run, adapters and the truth-reading reference are skipped with their reason
    assert {"source-panorama", "cuboid-gt"} <= set(seqs)
    assert "not trained" in res["skipped"]["cuboid"] and "truth" in res["skipped"]["ground-truth"]
    assert "adapter" in res["skipped"]["equirect-folder"]
    assert seqs[cs.ENVMAP_SEQUENCES["blended"]]["td_map_error_mean"] == 0.0
    assert seqs["source-panorama"]["td_map_error_mean"] == pytest.approx(1.0, abs=1e-9)  # the same map everywhere
    assert seqs["cuboid-gt"]["td_map_error_mean"] > 0  # it moves, and not as the stand-in does
    assert res["pair"]["split"] in ("train", "test") and res["frames"] == 12
    assert {"consistency/consistency.png", "consistency/consistency.md"} <= set(res["files"])
    table = (ctx.out / "consistency" / "consistency.md").read_text()
    assert "| source-panorama | 1.000 |" in table
    # the maps were predicted through the method interface at the methods' size
    m = hdrio.read_rgb(ctx.out / "consistency" / "cuboid-gt" / "maps" / "path_0000.exr")
    assert m.shape == (128, 256, 3)
