import pytest

from cuboidmaps.testing import make_tiny_dataset

# Hypothesis: deterministic and bounded, so the suite is the same on every run.
try:
    from hypothesis import settings

    settings.register_profile("cuboidmaps", derandomize=True, deadline=None, max_examples=60)
    settings.load_profile("cuboidmaps")
except ImportError:  # pragma: no cover
    pass


@pytest.fixture
def tiny_dataset(tmp_path):
    """A valid two-room analytic dataset (no Blender) in a temporary folder."""
    return make_tiny_dataset(tmp_path / "ds")


@pytest.fixture(scope="session")
def tiny_pairs(tmp_path_factory):
    """(dataset, pairs_dir): a six-home analytic dataset (no Blender) labelled and paired in
    process: 12 pairs (10 train, 2 test), crops 256x256. Shared by the session: read it, never
    write into it (copy it to tmp_path first)."""
    from cuboidmaps.labeling import label_stage, pair_stage

    root = make_tiny_dataset(tmp_path_factory.mktemp("tiny_pairs") / "ds", homes=6)
    label_stage.label_dataset(root, progress=False)
    pair_stage.pair_dataset(root, progress=False)
    return root, root / pair_stage.DEFAULT_OUT


# ---------------------------------------------------------------- the errors catalogue's coverage
# Which raise sites of docs/errors.md the tests raise (cuboidmaps/errors_catalogue.py, Recorder):
# every process records the CuboidmapsErrors constructed in it; xdist workers hand their keys to
# the controller, which prints the count and caches the list of sites never raised.
def pytest_configure(config):
    from cuboidmaps.errors_catalogue import Recorder

    config._cuboidmaps_errors = Recorder()
    config._cuboidmaps_errors.install()
    config._cuboidmaps_errors_keys = set()


@pytest.fixture
def recorder():
    """A Recorder installed for one test (nested inside the session's, which keeps recording):
    `recorder.raised_keys()` are the catalogue keys of the errors raised during the test, in
    this process and in the Blender children it started."""
    from cuboidmaps.errors_catalogue import Recorder

    rec = Recorder()
    rec.install()
    yield rec
    rec.uninstall()


def pytest_sessionfinish(session):
    config = session.config
    recorder = getattr(config, "_cuboidmaps_errors", None)
    if recorder is None:
        return
    keys = recorder.raised_keys()
    recorder.uninstall()
    if hasattr(config, "workeroutput"):  # an xdist worker
        config.workeroutput["cuboidmaps_errors_raised"] = sorted(keys)
    else:
        config._cuboidmaps_errors_keys |= keys


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    node.config._cuboidmaps_errors_keys |= set(getattr(node, "workeroutput", {}).get("cuboidmaps_errors_raised", ()))


def _errors_coverage_summary(terminalreporter, config):
    recorder = getattr(config, "_cuboidmaps_errors", None)
    if recorder is None or hasattr(config, "workeroutput") or recorder.sites is None:
        return
    raised = config._cuboidmaps_errors_keys
    total = {s.key for s in recorder.sites}
    uncovered = sorted(total - raised)
    if getattr(config, "cache", None) is not None:
        config.cache.set("cuboidmaps/errors_uncovered", uncovered)
    terminalreporter.write_line(
        f"errors catalogue: {len(total & raised)} of {len(total)} raise sites (docs/errors.md) raised by the tests "
        f"of this run, {len(uncovered)} not (listed in .pytest_cache/v/cuboidmaps/errors_uncovered)")


# ---------------------------------------------------------------- summary lines in the test output
# A test adds `record_property("cuboidmaps_summary", "one line")` (the fault suite's counts, the
# hypothesis suites' examples per property); the lines reach the controller with each report
# (xdist included) and are printed at the end of the run.
_SUMMARY_LINES: list[str] = []


def pytest_runtest_logreport(report):
    if report.when == "call":
        _SUMMARY_LINES.extend(v for k, v in report.user_properties if k == "cuboidmaps_summary")


def pytest_terminal_summary(terminalreporter, config):
    if _SUMMARY_LINES and not hasattr(config, "workeroutput"):
        terminalreporter.section("cuboidmaps summaries")
        for line in _SUMMARY_LINES:
            terminalreporter.write_line(line)
    _errors_coverage_summary(terminalreporter, config)
