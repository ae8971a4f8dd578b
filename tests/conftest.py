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
