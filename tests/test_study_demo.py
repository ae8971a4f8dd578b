"""Demo stage `study`: kit from the evaluation's renders, simulated raters, their score."""
import pandas as pd

from cuboidmaps.demo import DemoContext
from cuboidmaps.userstudy import demo_stage
from cuboidmaps.userstudy.testing import make_results


def test_demo_stage_scores_simulated_raters_and_reruns_to_the_same_bytes(tmp_path, monkeypatch):
    monkeypatch.setattr(demo_stage, "BOOTSTRAP", 100)  # the demo's 1000 resamples: same code, 10x the time
    ctx = DemoContext(out=tmp_path, seed=0, preset="tiny")
    assert "skipped" in demo_stage.run(ctx) and not (tmp_path / "study").exists()
    res = make_results(tmp_path / "evaluate", methods=("a", "b", "c"), queries=6)
    # the evaluation's object MSE ranks c < a < b: the simulated raters prefer that order
    pd.DataFrame({"method": ["a", "b", "c", "a"], "metric": ["object-mse"] * 3 + ["full-mse"],
                  "value": [0.2, 0.5, 0.1, 9.0]}).to_parquet(res / "records.parquet")
    first = demo_stage.run(ctx)
    assert first["simulated_preference"] == ["c", "a", "b"]
    # only the careless raters (the last two) can fail; with 4 catch trials a random answerer
    # passes 1 time in 9, so at least one but not necessarily both are caught
    assert first["excluded_raters"] and set(first["excluded_raters"]) <= {"sim-018", "sim-019"}
    assert first["jod"]["c"][0] > first["jod"]["a"][0] == 0 > first["jod"]["b"][0]
    for f in first["files"]:
        assert (tmp_path / f).stat().st_size > 0
    report = (tmp_path / "study/score/report.md").read_bytes()
    assert demo_stage.run(ctx) == first
    assert (tmp_path / "study/score/report.md").read_bytes() == report
