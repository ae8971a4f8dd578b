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
