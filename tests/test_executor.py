"""The kernel's executor on cheap jobs (no Blender): order, retries, reports, bad options."""
import pytest

from cuboidmaps.errors import UsageError
from cuboidmaps.executor import Job, check_options, run_jobs

ECHO = "cuboidmaps.executor:echo"


def _jobs(tmp_path):
    jobs = [Job(f"j{i}", ECHO, {"i": i}) for i in range(3)]
    jobs.insert(1, Job("once", "cuboidmaps.executor:crash_first",
                       {"target": ECHO, "kwargs": {"x": 1}, "marker_dir": str(tmp_path / "once"), "crashes": 1}))
    jobs.append(Job("always", "cuboidmaps.executor:crash_first",
                    {"target": ECHO, "kwargs": {"x": 2}, "marker_dir": str(tmp_path / "always"), "crashes": 99}))
    return jobs


def _check(results):
    by = {r.key: r for r in results}
    assert [r.key for r in results] == ["j0", "once", "j1", "j2", "always"]  # the jobs' order
    assert all(by[f"j{i}"].ok and by[f"j{i}"].result == {"i": i} and by[f"j{i}"].attempts == 1 for i in range(3))
    assert by["once"].ok and by["once"].attempts == 2 and by["once"].result == {"x": 1}  # crashed, retried
    assert not by["always"].ok and by["always"].attempts == 2 and "code -9" in by["always"].error


@pytest.mark.parametrize("executor", ["serial", "local"])
def test_crashing_job_is_retried_and_reported_the_rest_completes(tmp_path, executor):
    seen = []
    results = run_jobs(_jobs(tmp_path), executor=executor, workers=2, retries=1, progress=False,
                       on_result=lambda r: seen.append(r.key))
    _check(results)
    assert sorted(seen) == sorted(r.key for r in results)


@pytest.mark.slow
def test_ray_executor_retries_in_fresh_workers(tmp_path):
    pytest.importorskip("ray")
    _check(run_jobs(_jobs(tmp_path), executor="ray", workers=2, retries=1, progress=False))


def test_bad_options_and_duplicate_keys():
    for kw, flag in (({"executor": "dask"}, "--executor"), ({"workers": 0}, "--workers"),
                     ({"retries": -1}, "--retries"), ({"threads": 0}, "--threads")):
        args = {"executor": "serial", "workers": 1, "retries": 0, **kw}
        with pytest.raises(UsageError) as e:
            check_options(**args)
        assert e.value.field == flag
    with pytest.raises(ValueError, match="unique"):
        run_jobs([Job("a", ECHO, {}), Job("a", ECHO, {})], progress=False)
    assert run_jobs([], progress=False) == []


def test_a_crashing_child_is_reported_in_one_line_with_its_whole_output_kept(tmp_path):
    """A job that raises something other than OSError / CuboidmapsError (a bug) exits with a
    traceback: the report is one line (the exception) naming a log file that holds all of it."""
    from pathlib import Path

    import pytest

    from cuboidmaps.blender import BlenderJobError, run_job

    with pytest.raises(BlenderJobError) as e:
        run_job("json:loads", {"s": "{not json"})
    assert "\n" not in str(e.value) and "JSONDecodeError" in str(e.value)
    log = Path(str(e.value).rsplit("whole output: ", 1)[1].rstrip(")"))
    assert "Traceback" in log.read_text()
    log.unlink()
