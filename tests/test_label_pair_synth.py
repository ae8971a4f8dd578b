"""Labels and pairs on a tiny Cycles-rendered synthetic dataset: the truth is read only by
--check (labelling a copy with every truth file removed gives identical labels and pairs), and
the scores stay near the demo's. Slow (Blender renders of 2 homes at 128 x 64)."""
import hashlib
import shutil
from pathlib import Path

import pandas as pd
import pytest

from cuboidmaps.datasets.synthetic import generate as gen
from cuboidmaps.labeling.label_stage import label_dataset
from cuboidmaps.labeling.pair_stage import pair_dataset

pytestmark = pytest.mark.slow
TRUTH_FILES = ("truth.json", "faces.exr", "render.json")


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "ds"
    gen.generate(out, gen.resolve_config("tiny", homes=2), executor="local", workers=2, progress=False)
    return out


def _tree(root: Path, suffixes=(".json", ".png", ".exr")) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.suffix in suffixes and p.name != "report.json"}


def test_labels_and_pairs_without_truth_are_identical(synth, tmp_path):
    lab_a, pair_a = tmp_path / "labels_a", tmp_path / "pairs_a"
    rep = label_dataset(synth, lab_a, progress=False, check=True)
    prep = pair_dataset(synth, lab_a, pair_a, progress=False, check=True)
    bare = tmp_path / "bare"
    shutil.copytree(synth, bare)
    removed = [p for p in bare.rglob("*") if p.name in TRUTH_FILES]
    assert removed
    for p in removed:
        p.unlink()
    lab_b, pair_b = tmp_path / "labels_b", tmp_path / "pairs_b"
    label_dataset(bare, lab_b, progress=False)
    pair_dataset(bare, lab_b, pair_b, progress=False)
    assert _tree(lab_a) == _tree(lab_b)
    assert _tree(pair_a) == _tree(pair_b)
    assert pd.read_parquet(lab_a / "labels.parquet").equals(pd.read_parquet(lab_b / "labels.parquet"))
    a = pd.read_parquet(pair_a / "pairs.parquet")
    b = pd.read_parquet(pair_b / "pairs.parquet")
    differ = [c for c in a.columns if not a[c].equals(b[c])]
    assert a.shape == b.shape and not differ, {c: (a[c].tolist()[:4], b[c].tolist()[:4]) for c in differ[:3]}
    # the scores on this tiny set (the demo set's are in the closing notes)
    c = rep["check"]
    assert c["segmentation_miou"] > 0.95 and c["dimension_error_median_m"] < 0.05
    # the thesis rule's precision (sun patches forgiven); the strict headline counts the sun on
    # this set's window sills as false positives (docs/labels.md, --check), so only its recall here
    assert c["thesis_rule"]["light_precision"] is None or c["thesis_rule"]["light_precision"] >= 0.8
    assert c["light_recall"] is None or c["light_recall"] >= 0.9
    assert prep["homes_in_two_splits"] == 0
    assert prep["pair_precision"] >= 0.9 and prep["pair_recall"] >= 0.9


def test_check_refuses_without_truth(synth, tmp_path):
    bare = tmp_path / "bare"
    shutil.copytree(synth, bare)
    for p in bare.rglob("truth.json"):
        p.unlink()
    from cuboidmaps.errors import CuboidmapsError

    with pytest.raises(CuboidmapsError, match="needs the synthetic truth"):
        label_dataset(bare, tmp_path / "l", progress=False, check=True)
