"""The demo's index.html in headless Chromium: every stage has its section with its headline
numbers, every picture loads, every link points at a file that exists."""
import json
from pathlib import Path

import cv2
import numpy as np

from cuboidmaps.demo import DemoContext
from cuboidmaps.testing import make_tiny_dataset
from cuboidmaps.metrics.leaderboard import demo_index


def _png(path: Path, value: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((20, 30, 3), value, np.uint8))


def _demo_out(tmp_path: Path) -> DemoContext:
    """A demo output as the stages leave it: the data side's stages list no files (found by
    scanning their folders and the paths their summaries name), later stages list theirs."""
    out = tmp_path / "demo_out"
    ctx = DemoContext(out=out, preset="tiny")
    _png(out / "labels" / "homes" / "h0" / "panos" / "p0" / "overlay.png", 90)
    _png(out / "pairs" / "contact_sheet.png", 120)
    _png(out / "envmap" / "path" / "consistency.png", 60)
    (out / "evaluate").mkdir(parents=True)
    (out / "evaluate" / "results.json").write_text("{}")
    _png(out / "leaderboard" / "gallery.png", 200)
    (out / "leaderboard" / "leaderboard.md").write_text("| a |\n")
    (out / "leaderboard" / "leaderboard.html").write_text("<html></html>")
    make_tiny_dataset(out / "dataset")  # a raw dataset: HDR panoramas only (k0, k1)
    ctx.results = {
        "synth": {"dataset": str(out / "dataset"), "homes": 2, "median_panorama_seconds": 1.169},
        "label": {"problems": 0, "check": {"segmentation_miou": 0.99836, "light_recall": 1.0}},
        "pair": {"pairs": 21, "easy": 8, "hard": 13},
        "envmap": {"plot": str(out / "envmap" / "path" / "consistency.png"), "lights": 4},
        "evaluate": {"queries": 2, "records": 40, "files": ["evaluate/results.json"]},
        "leaderboard": {"queries": {"all": 2}, "files": ["leaderboard/leaderboard.html", "leaderboard/leaderboard.md",
                                                         "leaderboard/gallery.png"]},
    }
    out.joinpath("summary.json").write_text(json.dumps({"stages": [{"name": k, "seconds": 1.5, "result": v}
                                                                   for k, v in ctx.results.items()]}))
    out.joinpath("summary.md").write_text("# demo\n")
    return ctx


def test_stage_files_listed_found_and_capped(tmp_path):
    ctx = _demo_out(tmp_path)
    assert demo_index.stage_files("pair", ctx.results["pair"], ctx.out) == ["pairs/contact_sheet.png"]
    assert demo_index.stage_files("label", ctx.results["label"], ctx.out) == ["labels/homes/h0/panos/p0/overlay.png"]
    assert demo_index.stage_files("envmap", ctx.results["envmap"], ctx.out) == ["envmap/path/consistency.png"]
    assert demo_index.stage_files("leaderboard", ctx.results["leaderboard"], ctx.out)[0] == "leaderboard/leaderboard.html"
    # the dataset's panoramas as PNG previews under ctx.out/index/
    assert demo_index.stage_files("synth", ctx.results["synth"], ctx.out) == ["index/synth/h0000_k0.png",
                                                                              "index/synth/h0000_k1.png"]
    assert cv2.imread(str(ctx.out / "index/synth/h0000_k0.png")).shape == (128, 256, 3)
    assert demo_index.stage_files("validate", {"homes": 2}, ctx.out) == []
    for i in range(demo_index.MAX_FOUND + 5):
        _png(ctx.out / "pairs" / "crops" / f"c{i:03d}.png", i)
    assert len(demo_index.stage_files("pair", ctx.results["pair"], ctx.out)) == demo_index.MAX_FOUND
    # a path outside the output is never linked
    assert demo_index.stage_files("x", {"plot": str(tmp_path / "elsewhere.png")}, ctx.out) == []


def test_index_page_in_chromium(tmp_path):
    from cuboidmaps.testing_browser import broken_links, chrome_driver, image_count, images_loaded, open_page

    ctx = _demo_out(tmp_path)
    res = demo_index.demo_stage(ctx)
    assert res["files"] == ["index.html"] and res["stages"] == len(ctx.results)
    with chrome_driver() as driver:
        open_page(driver, ctx.out / "index.html")
        sections = driver.execute_script(
            "return Array.from(document.querySelectorAll('section[data-stage]')).map(s => s.dataset.stage)")
        assert sections == list(ctx.results)
        # 2 panorama previews, overlay, contact sheet, consistency plot, the leaderboard's picture
        assert image_count(driver) == 6 and images_loaded(driver) == []
        assert broken_links(driver) == []
        links = driver.execute_script("return Array.from(document.links).map(a => a.getAttribute('href'))")
        assert "leaderboard/leaderboard.html" in links and "evaluate/results.json" in links
        # headline numbers as the summaries have them
        rows = driver.execute_script("""return Array.from(document.querySelectorAll(
            '#stage-label table.headline tr')).map(r => [r.cells[0].textContent, r.cells[1].textContent])""")
        assert rows == [["problems", "0"], ["check.segmentation_miou", "0.9984"], ["check.light_recall", "1"]]
