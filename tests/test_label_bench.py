"""Labelling's speed-ups change no label (issue 14: label_8k_s): a room's panoramas on one or two
threads, glibc's allocator kept or left alone, the segmentation's row bands of any height, all
give the same files byte for byte; and the helpers behind them do what they say."""
from __future__ import annotations

import filecmp
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from cuboidmaps import hdrio, schema
from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.labeling import floorplan as fp
from cuboidmaps.labeling import label as lb
from cuboidmaps.labeling import segmentation as sg
from cuboidmaps.labeling.label_pipeline_bench import BENCH_PANOS, write_bench_home


@pytest.fixture(scope="module")
def bench_home(tmp_path_factory) -> Path:
    """`bench label`'s home (one room, two panoramas, lights and a window) at 256 x 512."""
    return write_bench_home(tmp_path_factory.mktemp("label_bench") / "ds", 256, 512)


def _files(root: Path) -> list[Path]:
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


def _label(root: Path, out: Path, monkeypatch, threads: int, allocator: bool = True,
           panorama_threads: int | None = None, background: bool | None = None) -> dict:
    with monkeypatch.context() as m:
        m.setenv("CUBOIDMAPS_THREADS", str(threads))  # EXR decoding; background I/O when > 1
        if not allocator:
            m.setattr(lb, "_glibc", lambda: None)
        return lb.label_home(str(root), "bench", str(out), background=background,
                             panorama_threads=threads if panorama_threads is None else panorama_threads)


def test_label_home_writes_the_same_bytes_on_one_or_two_threads_with_or_without_the_allocator(
        bench_home, tmp_path, monkeypatch):
    one = _label(bench_home, tmp_path / "one", monkeypatch, 1, allocator=False)
    two = _label(bench_home, tmp_path / "two", monkeypatch, 2)
    assert one == two
    # the default on two cores: one panorama at a time, reads ahead and writes in the background
    ahead = _label(bench_home, tmp_path / "ahead", monkeypatch, 2, panorama_threads=1)
    assert ahead == one
    for rel in _files(tmp_path / "one"):
        assert filecmp.cmp(tmp_path / "one" / rel, tmp_path / "ahead" / rel, shallow=False), rel
    room = two["rooms"]["r0"]
    assert room["panoramas"] == ["k0", "k1"] and len(two["panoramas"]) == BENCH_PANOS
    # not a vacuous comparison: the bench panoramas' lights are labelled
    assert any((f["light"] or {}).get("present") for f in room["faces"].values())
    files = _files(tmp_path / "one")
    assert files == _files(tmp_path / "two")
    assert {p.name for p in files} >= {"labels.json", "mask.png", "legend.json", "overlay.png"}
    for rel in files:
        assert filecmp.cmp(tmp_path / "one" / rel, tmp_path / "two" / rel, shallow=False), rel
    # the mask written from the int16 segmentation viewed as uint16 holds the legend's values
    pdir = tmp_path / "two" / "homes" / "bench" / "panos" / "k1"
    mask = cv2.imread(str(pdir / "mask.png"), cv2.IMREAD_UNCHANGED)
    legend = json.loads((pdir / "legend.json").read_text())["legend"]
    assert mask.dtype == np.uint16 and mask.shape == (256, 512)
    assert set(np.unique(mask).tolist()) == {e["index"] for e in legend}


def test_segmentation_is_the_same_whatever_the_row_band(bench_home, monkeypatch):
    hd = bench_home / schema.HOMES_DIR / "bench"
    home, _ = fp.load_plan(hd)
    pd = hd / schema.PANOS_DIR / "k0"
    depth = hdrio.read_depth(pd / schema.DEPTH_EXR)
    depth[40:60, 100:180] *= 0.5  # an occluder
    depth[90, :] = np.nan  # invalid pixels
    pose = schema.load_pose(pd)
    got = []
    for pixels in (depth.shape[1], 7 * depth.shape[1] + 3, 1 << 30):  # one row, ragged, one band
        monkeypatch.setattr(sg, "UPRIGHT_BAND_PIXELS", pixels)
        got.append(sg.segment_panorama(home, "r0", depth, pose, heights=(0.01, 2.79)))
    kinds = {e["kind"] for e in got[0].legend}
    assert {"floor", "ceiling", "wall", "window", "occluded", "invalid"} <= kinds
    for s in got[1:]:
        assert np.array_equal(s.mask, got[0].mask)
        assert np.array_equal(s.model_distance, got[0].model_distance)
        assert s.legend == got[0].legend
    # labelling's call: the same mask without the model distance
    for pixels in (depth.shape[1], 1 << 30):
        monkeypatch.setattr(sg, "UPRIGHT_BAND_PIXELS", pixels)
        s = sg.segment_panorama(home, "r0", depth, pose, heights=(0.01, 2.79), model_distance=False)
        assert s.model_distance is None
        assert np.array_equal(s.mask, got[0].mask) and s.legend == got[0].legend


def test_label_threads_follow_the_job_runner_then_the_cpu_affinity(monkeypatch):
    monkeypatch.setenv("CUBOIDMAPS_THREADS", "3")
    assert lb.label_threads() == 3
    monkeypatch.delenv("CUBOIDMAPS_THREADS")
    assert lb.label_threads() == len(os.sched_getaffinity(0))


def test_map_in_order_keeps_the_order_on_threads():
    import threading
    import time

    names = []

    def slow_first(i):
        time.sleep(0.05 if i == 0 else 0.0)  # the first item finishes last
        names.append(threading.current_thread().name)
        return i * i

    assert lb._map_in_order(slow_first, 5, 2) == [0, 1, 4, 9, 16]
    assert any(n.startswith("label-pano") for n in names)
    assert lb._map_in_order(lambda i: i, 3, 1) == [0, 1, 2]


class _FakeLibc:
    def __init__(self):
        self.calls = []

    def mallopt(self, param, value):
        self.calls.append(("mallopt", param, value))
        return 1

    def malloc_trim(self, pad):
        self.calls.append(("malloc_trim", pad))
        return 1


def test_freed_memory_kept_puts_glibc_back_even_on_failure(monkeypatch):
    fake = _FakeLibc()
    monkeypatch.setattr(lb, "_glibc", lambda: fake)
    with pytest.raises(RuntimeError):
        with lb._freed_memory_kept():
            assert ("mallopt", lb._M_MMAP_MAX, 0) in fake.calls
            raise RuntimeError("a failing home")
    set_, back = fake.calls[:3], fake.calls[3:]
    assert {c[1] for c in set_} == {lb._M_MMAP_MAX, lb._M_TRIM_THRESHOLD, lb._M_ARENA_MAX}
    assert back == [("mallopt", lb._M_MMAP_MAX, lb._DEFAULT_MMAP_MAX),
                    ("mallopt", lb._M_TRIM_THRESHOLD, lb._DEFAULT_TRIM_THRESHOLD),
                    ("mallopt", lb._M_ARENA_MAX, lb._DEFAULT_ARENA_MAX), ("malloc_trim", 0)]


def test_set_decode_threads_returns_the_previous_count_and_label_home_restores_it(bench_home, tmp_path,
                                                                                  monkeypatch):
    before = hdrio.set_decode_threads(0)
    try:
        assert hdrio.set_decode_threads(2) == 0
        assert hdrio.set_decode_threads(0) == 2
        monkeypatch.setenv("CUBOIDMAPS_THREADS", "2")
        lb.label_home(str(bench_home), "bench", str(tmp_path / "out"))
        assert hdrio.set_decode_threads(0) == 0
    finally:
        hdrio.set_decode_threads(before)


def test_panorama_io_reads_ahead_what_was_released_and_in_place_out_of_order(monkeypatch):
    import threading

    calls = []

    def fake_read(path, where):
        calls.append((path.name, threading.current_thread().name))
        return path.name, where

    monkeypatch.setattr(lb, "_read_prepared", fake_read)
    order = [(k, Path(f"{k}.exr"), f"w/{k}") for k in ("a", "b", "c")]
    io = lb._PanoramaIO(order, background=True)
    try:
        assert io.read_rgb("a", Path("a.exr"), "w/a") == ("a.exr", "w/a")
        io.released("a")  # b is decoded ahead now
        io.reader.submit(lambda: None).result()  # the reader thread is done with b
        assert io.read_rgb("b", Path("b.exr"), "w/b") == ("b.exr", "w/b")
        io.released("b")  # c ahead, but a caller asks for another path: read in place
        assert io.read_rgb("c", Path("other.exr"), "w/c") == ("other.exr", "w/c")
        # work beside the labelling runs on the reader's thread, its error raised to the caller
        assert io.beside(lambda: threading.current_thread().name)().startswith("label-read")
        failed = io.beside(lambda: 1 // 0)
        with pytest.raises(ZeroDivisionError):
            failed()
    finally:
        io.close()
    by_thread = {name: t.startswith("label-read") for name, t in calls}
    by_thread.pop("c.exr", None)  # read ahead, then dropped (cancelled, or read and let go)
    assert by_thread == {"a.exr": True, "b.exr": True, "other.exr": False}
    assert [n for n, _ in calls if n != "c.exr"] == ["a.exr", "b.exr", "other.exr"]
    # in place: no thread, the same values
    calls.clear()
    io = lb._PanoramaIO(order, background=False)
    assert io.read_rgb("b", Path("b.exr"), "w/b") == ("b.exr", "w/b") and io.reader is None
    io.released("b")
    assert [t for _, t in calls] == [threading.current_thread().name]
    assert io.beside(lambda: threading.current_thread().name)() == threading.current_thread().name


def test_panorama_io_raises_a_read_error_at_the_read_and_a_write_error_at_flush(monkeypatch):
    def broken(path, where):
        raise CuboidmapsError(path, "", "cannot be decoded")

    monkeypatch.setattr(lb, "_read_prepared", broken)
    io = lb._PanoramaIO([("a", Path("a.exr"), "w/a")], background=True)
    try:
        with pytest.raises(CuboidmapsError, match="cannot be decoded"):
            io.read_rgb("a", Path("a.exr"), "w/a")
        done = []
        io.write(lambda: done.append(1))

        def failing():
            raise CuboidmapsError("mask.png", "", "could not be written")

        io.write(failing)  # queued behind the first
        with pytest.raises(CuboidmapsError, match="could not be written"):
            io.flush()
        assert done == [1]
        io.flush()  # reported once
        for _ in range(io.WRITES_QUEUED):
            io.write(failing)
        with pytest.raises(CuboidmapsError, match="could not be written"):
            io.write(lambda: done.append(2))  # one more than may wait: the oldest's error
        with pytest.raises(CuboidmapsError, match="could not be written"):
            io.flush()  # the other queued one
        assert done == [1, 2]
    finally:
        io.close()


def test_ambient_over_the_region_rows_is_the_same_bits_as_over_the_whole_panorama():
    from cuboidmaps.labeling import lights as lt

    rng = np.random.default_rng(3)
    h, w = 96, 192
    rgb = (rng.random((h, w, 3), dtype=np.float32) * 3).astype(np.float32)
    rgb[10:25, 20:80] = 40000.0  # a light (thesis light_min 15000)
    prep = lt.prepare(rgb)
    faces = np.zeros((h, w), np.int8)
    faces[:30] = 1
    faces[30:70, : w // 2] = 2
    faces[30:70, w // 2:] = 3
    faces[60:64, 170:192] = 1  # a face in two bands: its rows span both
    faces[0, 5] = 3  # one stray pixel far from its face
    for k in range(4):
        region = faces == k
        det = lt.detect_lights(prep, region)
        x0, y0, x1, y1 = det.region_bbox
        n = int(np.count_nonzero(region))
        whole = lt._ambient(prep, region, n, lt.THESIS_THRESHOLDS.ambient_max, det.lights)
        band = lt._ambient(prep, region, n, lt.THESIS_THRESHOLDS.ambient_max, det.lights, rows=(y0, y1))
        assert det.ambient == whole == band  # exact: float64 sums in the same order
        assert whole.pixels > 0
        if k == 1:
            assert det.lights  # the light is left out of the ambient
