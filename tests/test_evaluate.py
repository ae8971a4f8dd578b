"""evaluate: the query subset, method resolution, and (slow) the whole loop on the tiny analytic
pairs: records with provenance, renders, resume without rendering again, same bytes."""
import pandas as pd
import pytest

from cuboidmaps.baselines import queries as qs
from cuboidmaps.errors import UsageError
from cuboidmaps.metrics import evaluate as ev


def _queries(n_pairs_easy, n_pairs_hard):
    rows = []
    for d, n in (("easy", n_pairs_easy), ("hard", n_pairs_hard)):
        for p in range(n):
            for spot in (0, 1):
                rows.append({"query_id": f"h{p}-{d}-q{spot}", "home": f"h{p}", "source": "k0", "passageway": "d0",
                             "dest_room": f"r-{d}", "difficulty": d, "spot": spot})
    return pd.DataFrame(rows)


def test_select_queries_keeps_pairs_and_both_difficulties():
    df = _queries(5, 5)
    sub = qs.select_queries(df, 6, seed=0)
    assert len(sub) == 6 and set(sub["difficulty"]) == {"easy", "hard"}
    assert list(sub["query_id"]) == sorted(sub["query_id"])
    # whole pairs: both spots of every chosen pair
    assert (sub.groupby(["home", "dest_room"]).size() == 2).all()
    assert sub.equals(qs.select_queries(df, 6, seed=0))
    assert not sub.equals(qs.select_queries(df, 6, seed=1))
    assert len(qs.select_queries(df, None)) == len(df) == len(qs.select_queries(df, 100))
    # only Hard pairs exist: the subset is all Hard, never short
    assert len(qs.select_queries(_queries(0, 4), 4)) == 4


def test_resolve_methods_ground_truth_first_and_clear_errors(tmp_path):
    src = ev.resolve_methods(["source-panorama"], [], {})
    assert [s.name for s in src] == ["ground-truth", "source-panorama"]
    assert src[0].kind == "reference"
    with pytest.raises(UsageError, match="did you mean"):
        ev.resolve_methods(["sorce-panorama"], [], {})
    with pytest.raises(UsageError, match="--runs"):
        ev.resolve_methods(["constant-ambient"], [], {})  # trains: needs its run folder
    with pytest.raises(UsageError, match="not a run folder"):
        ev.resolve_methods([], [tmp_path], {})


def test_settings_refuse_bad_values():
    with pytest.raises(UsageError, match="--objects"):
        ev.Settings(objects=("teapot",)).check()
    with pytest.raises(UsageError, match="--samples"):
        ev.Settings(samples=0).check()
    with pytest.raises(UsageError, match="sphere"):
        ev.Settings(sphere_scale=0.0).check()


@pytest.mark.slow
def test_evaluate_records_resume_and_same_values(tiny_pairs, tmp_path):
    """The whole loop on the analytic pairs (Cycles renders, 32 x 24, 2 samples). The analytic
    dataset has no generator scene, so its "true" maps are given as a predictions folder (here
    cuboid-gt's maps, predicted under the name ground-truth), the path `--predictions` offers
    for truths made elsewhere; the physical truth is skipped for the same reason."""
    from cuboidmaps.baselines import cli as bcli
    from cuboidmaps.baselines import method as mt
    from cuboidmaps.baselines import queries as qs
    from cuboidmaps.metrics import images, leaderboard

    dataset, pairs = tiny_pairs
    qdf = qs.select_queries(qs.make_queries(dataset, pairs), 2)
    gt_pred = tmp_path / "gt"
    bcli.predict_queries("ground-truth", mt.get("cuboid-gt").create(), qs.to_query_objects(qdf, dataset, pairs),
                         gt_pred, progress=False)
    qpath = qs.write_queries(tmp_path / "q.parquet", qdf)
    settings = ev.Settings(objects=("diffuse-sphere",), width=32, height=24, samples=2, spheres=False)
    out = tmp_path / "results"

    def run():
        return ev.evaluate(dataset, pairs, ["source-panorama", "cuboid-gt"], out, predictions={"ground-truth": gt_pred},
                           queries_path=qpath, settings=settings, workers=1, progress=False)  # one Blender child

    res = run()
    rec = pd.read_parquet(out / ev.RECORDS)
    assert list(rec.columns) == ev.RECORD_COLUMNS
    n_render = len([m for m in images.METRICS.values()
                    if m.kind == "render"])
    n_map = len([m for m in images.METRICS.values()
                 if m.kind == "envmap"])
    # 3 methods x 2 queries x (1 object x 1 truth x render metrics + map metrics)
    assert len(rec) == 3 * 2 * (n_render + n_map) == res["records"]
    assert res["truths"] == ["envmap"] and not res["failures"]
    same = rec[rec.method.isin(["ground-truth", "cuboid-gt"]) & (rec.metric == "object-mse")]
    assert (same.value == 0).all()  # the same map rendered twice: identical renders
    sp = rec[(rec.method == "source-panorama") & (rec.metric == "object-mse")]
    assert (sp.value > 0).all()
    assert (rec.dataset_id != "").all() and rec.code_version.str.startswith(("git:", "cuboidmaps")).all()
    assert rec.renderer.str.contains("Cycles").all()
    assert (rec.loc[rec.kind == "render", "seconds_render"] > 0).all()
    renders = pd.read_parquet(out / ev.RENDERS)
    assert len(renders) == 3 * 2 and all((out / p).is_file() for p in renders.png)

    # a finished run again: nothing rendered, the same bytes
    before = (out / ev.RECORDS).read_bytes()
    stamps = {p: p.stat().st_mtime_ns for p in (out / "renders").rglob("result.json")}
    run()
    assert (out / ev.RECORDS).read_bytes() == before
    assert {p: p.stat().st_mtime_ns for p in (out / "renders").rglob("result.json")} == stamps

    # a run killed before one item and its render were done: continues, same values
    victim = renders[renders.method == "source-panorama"].iloc[0]
    (out / "items" / "source-panorama" / f"{victim.query_id}.json").unlink()
    for f in (out / victim.png).parent.iterdir():
        f.unlink()
    run()
    again = pd.read_parquet(out / ev.RECORDS)
    cols = [c for c in ev.RECORD_COLUMNS if not c.startswith("seconds")]
    pd.testing.assert_frame_equal(again[cols], rec[cols])

    board = leaderboard.write_leaderboard(out, resamples=100)
    assert {r["method"] for r in board["tables"][0]["rows"]} == {"ground-truth", "source-panorama", "cuboid-gt"}


def test_evaluate_command_usage_errors_write_nothing(tiny_pairs, tmp_path, capsys):
    from cuboidmaps.cli import main

    dataset, pairs = tiny_pairs
    out = tmp_path / "results"
    base = ["evaluate", str(dataset), "--pairs", str(pairs), "--out", str(out)]
    assert main(base + ["--methods", "sorce-panorama"]) == 2
    assert "did you mean source-panorama" in capsys.readouterr().err
    assert main(base + ["--methods", "source-panorama", "--objects", "teapot"]) == 2
    assert main(base + ["--predictions", "ground-truth"]) == 2
    assert main(base + ["--method-option", "samples=3"]) == 2
    assert main(["evaluate", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    assert not out.exists()
