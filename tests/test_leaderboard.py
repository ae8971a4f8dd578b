"""Leaderboard: statistics with known answers, tables and marks on synthetic records, the
Markdown / JSON / HTML outputs, and the page in headless Chromium (numbers equal the JSON's,
every image loads, sorting works)."""
import json
import math

import cv2
import numpy as np
import pandas as pd
import pytest

from cuboidmaps.metrics import leaderboard
from cuboidmaps.metrics.leaderboard import stats, tables

# ------------------------------------------------------------------ statistics, known answers


def test_holm_known_answer():
    # sorted 0.01, 0.03, 0.04 -> 3*0.01, max(0.03, 2*0.03), max(0.06, 1*0.04)
    assert stats.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert stats.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])
    out = stats.holm([math.nan, 0.02])
    assert math.isnan(out[0]) and out[1] == pytest.approx(0.02)


def test_wilcoxon_known_answer():
    a = np.arange(10.0)
    # every difference -1: the exact two-sided p is 2 / 2^10
    stat, p, nz = stats.wilcoxon_p(a, a + 1)
    assert (stat, nz) == (0.0, 10) and p == pytest.approx(2 / 1024)
    assert stats.wilcoxon_p(a, a) == (0.0, 1.0, 0)


def test_bootstrap_known_answers():
    iv = stats.bootstrap_mean([2.0, 2.0, 2.0])
    assert (iv.mean, iv.lo, iv.hi, iv.n) == (2.0, 2.0, 2.0, 3)
    one = stats.bootstrap_mean([5.0])
    assert (one.lo, one.hi) == (5.0, 5.0)
    # two values 0 and 1, n = 2: resampled means are 0, 0.5, 1 with probabilities 1/4, 1/2, 1/4,
    # so the 2.5 % and 97.5 % quantiles of 2000 resamples are 0 and 1
    iv = stats.bootstrap_mean([0.0, 1.0], seed=3)
    assert (iv.mean, iv.lo, iv.hi) == (0.5, 0.0, 1.0)
    v = np.random.default_rng(1).normal(10, 1, 50)
    a, b = stats.bootstrap_mean(v, seed=7), stats.bootstrap_mean(v, seed=7)
    assert a == b and a.lo < a.mean < a.hi
    # the percentile interval of a mean of 50 N(10, 1) values is about +-1.96 / sqrt(50)
    assert a.hi - a.lo == pytest.approx(2 * 1.96 / math.sqrt(50), rel=0.2)
    with pytest.raises(ValueError):
        stats.bootstrap_mean([])
    # the median's interval: of 0, 0, 10 the resampled medians are 0 or 10; P(median = 10) =
    # P(at least two 10s in three draws) = 7/27, so the 97.5 % quantile is 10 and the 2.5 % one 0
    med = stats.bootstrap([0.0, 0.0, 10.0], statistic="median", seed=0)
    assert (med.value, med.mean, med.lo, med.hi, med.statistic) == (0.0, 10 / 3, 0.0, 10.0, "median")


def test_paired_tests_mark_the_better_method():
    q = {f"q{i}": float(i) for i in range(12)}
    per = {"low": q, "high": {k: v + 1.0 + 0.01 * i for i, (k, v) in enumerate(q.items())}, "same": dict(q)}
    rows = {(r["a"], r["b"]): r for r in stats.paired_tests(per, higher_is_better=False)}
    assert rows[("high", "low")]["significant"] and rows[("high", "low")]["better"] == "low"
    assert rows[("high", "low")]["p_holm"] == pytest.approx(min(1, 3 * rows[("high", "low")]["p"]))
    assert not rows[("low", "same")]["significant"] and rows[("low", "same")]["p"] == 1.0
    flipped = {(r["a"], r["b"]): r for r in stats.paired_tests(per, higher_is_better=True)}
    assert flipped[("high", "low")]["better"] == "high"


# ------------------------------------------------------------------ synthetic records

OBJECTS = ("diffuse-sphere", "glossy-sphere")


def make_results(root, *, queries=8, drop=None, seed=0):
    """An evaluation folder as `cuboidmaps evaluate` writes it, from known per-method errors:
    ground-truth 0 on truth envmap, good ~0.1, bad ~1 (worse on Hard), partial ~0.5 missing one
    query; small PNG renders for the gallery. Returns the folder."""
    rng = np.random.default_rng(seed)
    base = {"ground-truth": 0.02, "good": 0.1, "bad": 1.0, "partial": 0.5}
    qs = [{"query_id": f"h0-p{i:02d}-{i % 2}", "home": f"h{i % 3}", "difficulty": "easy" if i < queries // 2 else "hard"}
          for i in range(queries)]
    rows, renders = [], []
    (root / "renders").mkdir(parents=True)
    for m, level in base.items():
        for qi, q in enumerate(qs):
            if m == "partial" and qi == (drop if drop is not None else 0):
                continue
            for obj in OBJECTS:
                png = f"renders/{m}-{q['query_id']}-{obj}.png"
                img = np.full((12, 16, 3), (40 * qi) % 255, np.uint8)
                cv2.imwrite(str(root / png), img)
                renders.append({**{k: q[k] for k in ("query_id", "home", "difficulty")}, "object": obj, "method": m,
                                "png": png, "exr": png.replace(".png", ".exr"), "mask": png})
                for truth in ("envmap", "physical"):
                    for metric, scale in (("object-mse", 1.0), ("full-mse", 0.05)):
                        err = 0.0 if (m == "ground-truth" and truth == "envmap") else \
                            level * scale * (1.5 if q["difficulty"] == "hard" else 1.0) * (1 + 0.2 * rng.random())
                        rows.append({"method": m, **q, "object": obj, "truth": truth, "metric": metric, "value": err,
                                     "higher_is_better": False, "kind": "render", "aggregate": "mean",
                                     "metric_version": "1",
                                     "seconds_predict": 0.5 if m != "bad" else 0.1, "seconds_render": 2.0})
            rows.append({"method": m, **q, "object": "", "truth": "envmap", "metric": "envmap-log-rmse",
                         "value": level + rng.random() * 0.01, "higher_is_better": False, "kind": "envmap",
                         "aggregate": "mean", "metric_version": "1", "seconds_predict": 0.5, "seconds_render": 0.0})
            rows.append({"method": m, **q, "object": "", "truth": "envmap", "metric": "weber-rmse",
                         "value": level * (10.0 if qi == 0 else 1.0), "higher_is_better": False, "kind": "sphere",
                         "aggregate": "median", "metric_version": "1", "seconds_predict": 0.5, "seconds_render": 0.0})
    for q in qs:
        for obj in OBJECTS:
            png = f"renders/physical-{q['query_id']}-{obj}.png"
            cv2.imwrite(str(root / png), np.zeros((12, 16, 3), np.uint8))
            renders.append({**{k: q[k] for k in ("query_id", "home", "difficulty")}, "object": obj, "method": "physical",
                            "png": png, "exr": png, "mask": png})
    pd.DataFrame(rows).to_parquet(root / "records.parquet", index=False)
    pd.DataFrame(renders).to_parquet(root / "renders.parquet", index=False)
    meta = {"methods": [{"name": "ground-truth", "kind": "reference"}, {"name": "good", "kind": "model"},
                        {"name": "bad", "kind": "baseline"}, {"name": "partial", "kind": "baseline"}],
            "queries": qs, "dataset": {"name": "synthetic-test", "digest": "0" * 16}, "code_version": "test"}
    (root / "results.json").write_text(json.dumps(meta))
    return root


@pytest.fixture(scope="module")
def board_dir(tmp_path_factory):
    root = make_results(tmp_path_factory.mktemp("results"))
    board = leaderboard.write_leaderboard(root, resamples=500)
    return root, root / "leaderboard", board


def _table(board, tid):
    return next(t for t in board["tables"] if t["id"] == tid)


def test_tables_strict_marks_and_layout(board_dir):
    _, _, board = board_dir
    assert [t["id"] for t in board["tables"]] == ["render-envmap", "render-physical", "envmap", "sphere"]
    # Weber's metrics are medians (one outlying query does not move them), the others means
    weber = {r["method"]: r["cells"]["weber-rmse|all"] for r in _table(board, "sphere")["rows"]}
    assert weber["good"]["statistic"] == "median" and weber["good"]["value"] == pytest.approx(0.1)
    assert weber["good"]["mean"] == pytest.approx(0.1 * (10 + 7) / 8)
    t = _table(board, "render-envmap")
    # Table 4.2's layout: object then full MSE, Easy, Hard, all
    assert [c["key"] for c in t["columns"]] == [f"{m}|{d}" for m in ("object-mse", "full-mse")
                                                for d in ("Easy", "Hard", "all")]
    rows = {r["method"]: r["cells"] for r in t["rows"]}
    assert rows["ground-truth"]["object-mse|all"]["mean"] == 0.0
    assert rows["ground-truth"]["object-mse|all"]["mark"] == "best"
    assert rows["bad"]["object-mse|all"]["mark"] == "worse"
    assert rows["partial"]["object-mse|all"]["strict"] is False
    assert rows["partial"]["object-mse|all"]["mark"] == "incomplete"
    assert rows["partial"]["object-mse|all"]["n"] == 7 and rows["partial"]["object-mse|all"]["n_total"] == 8
    # a query's value is the mean over objects; the cell the mean over queries
    rec = pd.read_parquet(board_dir[0] / "records.parquet")
    sel = rec[(rec.method == "bad") & (rec.truth == "envmap") & (rec.metric == "full-mse") & (rec.difficulty == "hard")]
    assert rows["bad"]["full-mse|Hard"]["mean"] == pytest.approx(sel.groupby("query_id")["value"].mean().mean())
    c = rows["good"]["object-mse|all"]
    assert c["lo"] <= c["mean"] <= c["hi"]


def test_timing_order_and_paper_rows(board_dir):
    _, out, board = board_dir
    tm = {t["method"]: t for t in board["timing"]}
    assert tm["bad"]["predict_s_per_query"] == pytest.approx(0.1)
    # two objects per query, 2 s each: 4 s of render per query, one render per object (not per truth)
    assert tm["good"]["render_s_per_query"] == pytest.approx(4.0) and tm["good"]["renders"] == 16
    assert tm["good"]["renders_per_s"] == pytest.approx(0.5)
    order = {o["truth"]: o for o in board["reference_order"]}
    assert order["envmap"]["order"] == ["ground-truth"] and order["envmap"]["expected_holds"] is None
    assert [p["object-mse"] for p in board["paper"]["rows"]] == [1.98, 1.64, 0.58, 0.31, 0.29]
    md = (out / "leaderboard.md").read_text()
    assert tables.PAPER_LABEL in md and "**0 [0, 0]**" in md and "(7/8)" in md
    assert json.loads((out / "leaderboard.json").read_text()) == json.loads(json.dumps(board))


def test_same_records_same_bytes(board_dir, tmp_path):
    root, out, _ = board_dir
    again = tmp_path / "again"
    leaderboard.write_leaderboard(root, again, resamples=500)
    assert (again / "leaderboard.json").read_bytes() == (out / "leaderboard.json").read_bytes()
    assert (again / "leaderboard.md").read_bytes() == (out / "leaderboard.md").read_bytes()


def test_leaderboard_command(board_dir, tmp_path, capsys):
    from cuboidmaps.cli import main

    root, _, board = board_dir
    assert main(["leaderboard", str(root), "--out", str(tmp_path / "lb"), "--resamples", "500", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["headline"]["envmap"]["good"]["object-mse"] == _table(board, "render-envmap")["rows"][1]["cells"][
        "object-mse|all"]["value"]
    assert main(["leaderboard", str(tmp_path / "none")]) == 1
    assert main(["leaderboard", str(root), "--resamples", "0"]) == 2
    assert "records" in capsys.readouterr().err


def test_missing_records_is_one_clear_error(tmp_path):
    from cuboidmaps.errors import CuboidmapsError
    with pytest.raises(CuboidmapsError, match="records"):
        leaderboard.write_leaderboard(tmp_path)
    assert not (tmp_path / "leaderboard").exists()


# ------------------------------------------------------------------ the page in Chromium


def test_page_in_chromium(board_dir):
    from cuboidmaps.testing_browser import chrome_driver, image_count, images_loaded, open_page, table_cells

    root, out, board = board_dir
    with chrome_driver() as driver:
        open_page(driver, out / "leaderboard.html")
        # 8 queries x 2 objects x (4 methods + physical), less the query "partial" missed
        assert image_count(driver) == 8 * 2 * 5 - 2 == len(pd.read_parquet(root / "renders.parquet"))
        assert images_loaded(driver) == []
        for t in board["tables"]:
            got = driver.execute_script("""
                return Array.from(document.querySelectorAll('#' + arguments[0] + ' tbody:not(.paper) tr')).map(
                    r => [r.cells[0].textContent, Array.from(r.cells).slice(1).map(
                        c => [c.getAttribute('data-value'), c.textContent])]);""", t["id"])
            assert [g[0] for g in got] == [r["method"] for r in t["rows"]]
            for (_, cells), r in zip(got, t["rows"]):
                for (dv, text), col in zip(cells, t["columns"]):
                    c = r["cells"][col["key"]]
                    assert float(dv) == c["value"]  # the page's number is the JSON's, bit for bit
                    assert text.startswith(tables.format_value(c["value"]))
        paper = driver.execute_script("""return Array.from(document.querySelectorAll(
            '#render-envmap tbody.paper tr')).map(r => r.cells[3].getAttribute('data-value'));""")
        assert [float(v) for v in paper] == [p["object-mse"] for p in board["paper"]["rows"]]
        timing = table_cells(driver, "#timing")
        assert [r[0] for r in timing[1:]] == [t["method"] for t in board["timing"]]
        # sorting: click object-mse (all) twice -> descending by the JSON's means
        header = driver.find_elements("css selector", "#render-envmap thead th")[3]
        header.click()
        header.click()
        order = [r[0] for r in table_cells(driver, "#render-envmap")[1:1 + len(_table(board, "render-envmap")["rows"])]]
        means = {r["method"]: r["cells"]["object-mse|all"]["value"] for r in _table(board, "render-envmap")["rows"]}
        assert order == sorted(means, key=lambda m: -means[m])
        assert "sorted-desc" in header.get_attribute("class")
