"""`cuboidmaps bench methods --quick`: a row per registered method, and the NI++ / cuboid ratio
the envmap bench points to (the kernel's bench imports no method)."""
import json

import pytest

from cuboidmaps.baselines import method as mt
from cuboidmaps.cli import main


def test_bench_methods_quick_rows_and_ratio(capsys):
    assert main(["bench", "methods", "--json", "--quick"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert sorted(r["method"] for r in out["table"]) == sorted(mt.names())
    ms = out["ms_per_query"]
    assert "cuboid" in ms and "ni++" in ms and all(v > 0 for v in ms.values())
    assert out["ni_pp_over_cuboid"] == pytest.approx(ms["ni++"] / ms["cuboid"])
