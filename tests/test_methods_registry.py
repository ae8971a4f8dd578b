"""The smoke test over the whole registry: every registered method, on the tiny analytic dataset,
trains one epoch where it trains, predicts every test query through the one predict loop, and
its maps are finite, non-negative and of the declared size, with a time per query. Parametrized
over the registry at collection, so a method registered tomorrow is covered without an edit."""
import json

import numpy as np
import pytest

from cuboidmaps.baselines import adapters
from cuboidmaps.baselines import cli as bcli
from cuboidmaps.baselines import method as mt
from cuboidmaps.baselines import queries as qs
from cuboidmaps.baselines.references import has_generator_scene
from cuboidmaps.errors import UsageError

KINDS = ("model", "baseline", "adapter", "reference")


@pytest.fixture(scope="module")
def queries(tiny_pairs):
    root, pairs = tiny_pairs
    out = qs.to_query_objects(qs.make_queries(root, pairs, split="test"), root, pairs)
    assert out, "the tiny fixture gives no test query"
    return out


def build(name, tiny_pairs, queries, tmp_path):
    """The method ready to predict: trained one epoch (its tiny demo options), fed example
    predictions (adapters), or created (the rest)."""
    root, pairs = tiny_pairs
    cls = mt.get(name)
    if cls.info.trains:
        options = {**cls.demo_options.get("tiny", {}), "epochs": 1, "seed": 0}
        summary = cls.train(root, pairs, tmp_path / "run", options)
        json.dumps(summary, default=str)  # what `cuboidmaps train --json` prints
        return cls.load(tmp_path / "run")
    if cls.info.kind == "adapter":
        for q in queries:
            adapters.write_example(name, q, tmp_path / "in")
        return cls.create({"root": str(tmp_path / "in")})
    return cls.create({})


@pytest.mark.parametrize("name", mt.names())
def test_every_method_predicts_finite_maps_of_its_declared_size(name, tiny_pairs, queries, tmp_path):
    root, _ = tiny_pairs
    cls = mt.get(name)
    info = cls.info
    assert cls.name == name and info.kind in KINDS
    assert len(info.output) == 2 and all(isinstance(v, int) and v > 0 for v in info.output)
    assert info.reads_truth == any(i in mt.TRUTH_INPUTS for i in info.inputs)
    if info.reads_truth:
        assert info.kind == "reference", "only references may read labels or the generator's truth"
    if "truth" in info.inputs and not has_generator_scene(root):
        pytest.skip("the analytic fixture has no generator scene to render the truth in (slow test in "
                    "test_references.py renders it with Cycles)")
    method = build(name, tiny_pairs, queries, tmp_path)
    index = bcli.predict_queries(name, method, queries, tmp_path / "pred", progress=False)
    assert (index["status"] == "ok").all(), index.loc[index.status != "ok", "error"].tolist()
    assert len(index) == len(queries)
    assert np.isfinite(index["seconds"]).all() and (index["seconds"] > 0).all()
    for row in index.to_dict("records"):
        m = bcli.read_prediction_map(tmp_path / "pred", row)
        assert m.shape == (*info.output, 3) and m.dtype == np.float32
        assert np.isfinite(m).all() and (m >= 0).all()


def test_an_unknown_name_is_answered_with_the_nearest():
    with pytest.raises(UsageError, match="did you mean lighthouse"):
        mt.get("lighthous")
    with pytest.raises(UsageError, match="constant-ambient"):
        mt.get("constant-ambiant")
