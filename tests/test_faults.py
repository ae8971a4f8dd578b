"""The fault suite (cuboidmaps/metrics/faults_bench.py): kill -9 of the real command's process
group at 10 seeded random points per stage, then a rerun whose output tree hashes the same as
an uninterrupted run's. The counts are printed in the run's "cuboidmaps summaries" section;
`cuboidmaps bench faults` runs 20 trials per stage."""
import json
import signal

import pytest

from cuboidmaps.metrics import faults_bench as fb

TRIALS = 10


def test_tree_digest_ignores_timings_only(tmp_path):
    """Known answers: timing keys / columns and the run log leave the digest alone; any other
    change moves it."""
    import pandas as pd

    (tmp_path / "out").mkdir()
    j = tmp_path / "out" / "summary.json"
    pq = tmp_path / "out" / "records.parquet"
    log = tmp_path / "out" / "synth_runs.jsonl"

    def write(seconds, value, labelled_now=3):
        j.write_text(json.dumps({"rows": 12, "seconds": seconds, "labelled_now": labelled_now,
                                 "history": [{"loss": value, "step_seconds": seconds}]}))
        pd.DataFrame({"value": [value, 2.0], "seconds_render": [seconds, seconds]}).to_parquet(pq)
        log.write_text(json.dumps({"seconds": seconds}))

    write(1.0, 0.5)
    a = fb.tree_digest([tmp_path / "out"], tmp_path)
    assert set(a) == {"out/summary.json", "out/records.parquet"}
    write(7.0, 0.5, labelled_now=0)
    assert fb.tree_digest([tmp_path / "out"], tmp_path) == a
    write(1.0, 0.25)
    b = fb.tree_digest([tmp_path / "out"], tmp_path)
    assert fb.tree_differences(a, b) == ["differs: out/records.parquet", "differs: out/summary.json"]
    (tmp_path / "out" / "extra.exr").write_bytes(b"x")
    assert fb.tree_differences(b, fb.tree_digest([tmp_path / "out"], tmp_path)) == ["only in the rerun: out/extra.exr"]


def test_checkpoint_digest_ignores_history_timings(tmp_path):
    import torch

    def save(seconds, weight):
        torch.save({"model": {"w": torch.full((2, 2), weight)}, "epoch": torch.tensor(3),
                    "history": [{"loss": 1.0, "seconds": seconds}]}, tmp_path / "c.pt")
        return fb.file_digest(tmp_path / "c.pt")

    assert save(1.0, 0.5) == save(9.0, 0.5) != save(1.0, 0.75)


def test_zygote_kills_the_whole_group(tmp_path):
    """A killed command reports SIGKILL; a command that ends on its own, its exit code."""
    with fb.Zygote() as z:
        pid = z.start(["validate", str(tmp_path / "nowhere")], tmp_path / "a.log", tmp_path)
        assert z.wait() == 2  # usage: no such dataset
        pid = z.start(["bench", "faults-sleeper-that-does-not-exist"], tmp_path / "b.log", tmp_path)
        assert z.wait() == 2
        # a long command (a real synth with Blender children) killed at once
        pid = z.start(["synth", "--out", str(tmp_path / "ds"), "--preset", "tiny", "--homes", "1",
                       "--resolution", "32", "--samples", "1", "--workers", "1", "--no-progress"],
                      tmp_path / "c.log", tmp_path)
        assert z.wait(timeout=0.3) is None
        z.kill(pid)
        assert z.wait() == -signal.SIGKILL


@pytest.mark.slow
@pytest.mark.parametrize("stage", list(fb.SCENARIOS))
def test_killed_runs_rerun_to_the_same_files(stage, tmp_path, record_property):
    (report,) = fb.run_suite([stage], tmp_path, trials=TRIALS, seed=0)
    line = fb.summary_line([report]) + f" (uninterrupted {report.reference_seconds:.2f} s)"
    record_property("cuboidmaps_summary", line)
    print(line)
    assert not report.failures, "\n".join(report.failures)
    assert report.trials == TRIALS and report.identical == TRIALS
    # the kills landed in the work, not all after the end (the window is 95 % of the faster
    # uninterrupted run; a rerun under another load may be faster still, so not every kill lands)
    assert report.killed >= 3, report.to_json()
