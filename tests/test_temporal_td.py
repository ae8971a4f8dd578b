"""The temporal-difference error against a ground-truth sequence (metrics.temporal, issue 15
item 4): known answers for the truth itself, a frozen sequence, the path reversed, the truth
x 10, and a sequence that follows the truth's changes with an offset."""
import numpy as np
import pytest

from cuboidmaps.errors import CuboidmapsError
from cuboidmaps.metrics import temporal


def truth_sequence(T=8, H=16, W=32):
    """A bright blob sweeping across the map over a dim ambient: the changes are real."""
    y, x = np.mgrid[0:H, 0:W]
    seq = []
    for t in range(T):
        cx = 4 + 3 * t
        blob = 50.0 * np.exp(-((x - cx) ** 2 + (y - H / 2) ** 2) / 6.0)
        seq.append(np.repeat((1.0 + blob)[..., None], 3, axis=2).astype(np.float32))
    return seq


def test_truth_scores_zero_and_an_offset_copy_too():
    g = truth_sequence()
    r = temporal.temporal_difference_error(g, g)
    assert r["td_map_error_mean"] == 0 and r["td_irradiance_error_mean"] == 0
    shifted = [m + 5.0 for m in g]  # wrong level, right changes: the frame error sees it, td does not
    r = temporal.temporal_difference_error(shifted, g)
    assert r["td_map_error_mean"] == pytest.approx(0, abs=1e-5)
    assert temporal.frame_errors(shifted, g)["map_error_mean"] > 0.5


def test_frozen_reversed_and_scaled_sequences_score_badly():
    g = truth_sequence()
    frozen = temporal.temporal_difference_error([g[0]] * len(g), g)
    assert frozen["td_map_error_mean"] == pytest.approx(1.0)
    assert frozen["td_irradiance_error_mean"] == pytest.approx(1.0)
    rev = temporal.temporal_difference_error(g[::-1], g)
    # worse than frozen: the changes point the wrong way (exactly 2 where dG is antisymmetric)
    assert rev["td_map_error_mean"] > 1.5 and rev["td_irradiance_error_mean"] > 1.2
    x10 = temporal.temporal_difference_error([10 * m for m in g], g)
    assert x10["td_map_error_mean"] == pytest.approx(9.0, rel=1e-5)
    assert x10["td_irradiance_error_pooled"] == pytest.approx(9.0, rel=1e-5)
    # the old magnitude ratio called the frozen sequence steadier than the truth (ratio 0)
    rep = temporal.compare({"frozen": [g[0]] * len(g), "truth": g}, truth="truth")
    assert rep["sequences"]["frozen"]["map_change_ratio"] == 0
    assert rep["sequences"]["frozen"]["vs_truth"]["td_map_error_mean"] == pytest.approx(1.0)


def test_steps_where_the_truth_holds_still():
    g = truth_sequence(T=3)
    g[2] = g[1]
    r = temporal.temporal_difference_error(g, g)
    assert r["td_map_error"][1] == 0.0
    moving = [g[0], g[1], g[1] + 1.0]
    r = temporal.temporal_difference_error(moving, g)
    assert r["td_map_error"][1] is None and r["td_map_error_mean"] == pytest.approx(0.0)


def test_bad_input_is_refused():
    g = truth_sequence(T=3)
    with pytest.raises(CuboidmapsError, match="truth"):
        temporal.temporal_difference_error(g, g[:2])
    with pytest.raises(CuboidmapsError, match="non-finite"):
        temporal.temporal_difference_error(g, [g[0], g[1], np.full_like(g[2], np.nan)])
    with pytest.raises(CuboidmapsError, match="shape"):
        temporal.temporal_difference_error(g, [g[0], g[1], g[2][:8]])


def test_plot_draws_the_td_panel(tmp_path):
    g = truth_sequence(T=4)
    rep = temporal.compare({"cuboid": [m * 1.1 for m in g], "truth": g}, positions=np.arange(12.0).reshape(4, 3),
                           truth="truth")
    png = temporal.plot(rep, tmp_path / "c.png")
    assert png.stat().st_size > 1000
