"""`cuboidmaps study simulate / score`: known answers, validation, catch trials, recovery, coverage."""
import json
import math

import numpy as np
import pytest
from scipy.stats import kendalltau

from cuboidmaps.cli import main
from cuboidmaps.errors import CuboidmapsError, UsageError
from cuboidmaps.userstudy import make, score, simulate
from cuboidmaps.userstudy.testing import make_results

METHODS = ("a", "b", "c", "d")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    res = make_results(root / "res", methods=METHODS, queries=8)
    return root / "study", make.make_study(res, root / "study", per_rater=24, seed=0)


def _response(manifest, rater, choose):
    """A hand-made response: rater answers their assignment with choose(question) -> choice."""
    by_id = {q["id"]: q for q in manifest["questions"]}
    return {"format": make.RESPONSE_FORMAT, "version": 1, "study_id": manifest["study_id"], "rater_id": rater,
            "started_at": "2026-01-01T00:00:00Z", "finished_at": None, "user_agent": "test",
            "answers": [{"question_id": q, "choice": choose(by_id[q]), "seconds": 1.0, "at": "x"}
                        for q in make.rater_questions(manifest, rater)]}


def _prefers(best):
    """Always prefer the side whose method comes first in `best`; catch trials as expected."""
    def choose(q):
        if q["kind"] != "pair":
            return q["expected"]
        return "left" if best.index(q["left"]["method"]) < best.index(q["right"]["method"]) else "right"
    return choose


def test_holm_known_answer():
    # p = (0.01, 0.04, 0.03, 0.005): sorted 0.005 * 4, 0.01 * 3, 0.03 * 2, 0.04 * 1, made monotone
    assert np.allclose(score.holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02])
    out = score.holm([0.5, float("nan"), 0.5])
    assert np.isnan(out[1]) and np.allclose(out[[0, 2]], [1.0, 1.0])


def test_jod_known_answer_75_percent_is_one_jod():
    # two methods, 750 : 250 -> Bradley-Terry difference ln 3 -> exactly 1 JOD (up to ALPHA)
    assert score.fit_jod(np.array([[0, 750.0], [250.0, 0]])) == pytest.approx([0, -1.0], abs=1e-3)
    assert score.fit_jod(np.array([[0, 250.0], [750.0, 0]]), reference=1) == pytest.approx([-1.0, 0], abs=1e-3)
    # a chain 75 % at each step: 0, -1, -2 JOD
    w = np.array([[0, 750, 900], [250, 0, 750], [100, 250, 0]], float)
    assert score.fit_jod(w) == pytest.approx([0, -1, -2], abs=1e-2)


def test_agreement_known_answers():
    nan = np.nan
    # Krippendorff (2011), "Computing Krippendorff's alpha-reliability", the 4 coders x 12 units
    # example on values 1..5: ordinal alpha 0.815 (the library's ordinal metric on our -1/0/+1 domain
    # is the same computation; this checks the wrapper's NaN handling and unit filter)
    d = [[1, 2, 3, 3, 2, 1, 4, 1, 2, nan, nan, nan], [1, 2, 3, 3, 2, 2, 4, 1, 2, 5, nan, 3],
         [nan, 3, 3, 3, 2, 3, 4, 2, 2, 5, 1, nan], [1, 2, 3, 3, 2, 4, 4, 1, 2, 5, 1, nan]]
    import krippendorff
    assert krippendorff.alpha(reliability_data=d, level_of_measurement="ordinal") == pytest.approx(0.815, abs=5e-4)
    # hand example on -1/0/+1: two raters, three questions, perfect agreement -> 1
    assert score.agreement(np.array([[1, 0, -1], [1, 0, -1]], float)) == pytest.approx(1.0)
    # units answered once are dropped; all answers equal -> undefined
    assert score.agreement(np.array([[1, nan], [1, 0]], float)) is None
    # hand computation: raters (1, -1) on unit 1 and (1, 1) on unit 2: values 1, 1, 1, -1 (n = 4,
    # n_1 = 3, n_-1 = 1); coincidences o(1,-1) = o(-1,1) = 1, o(1,1) = 2; ordinal distance
    # d(-1, 1) = (n_-1 + n_0 + n_1 - (n_-1 + n_1) / 2)^2 = 4; alpha = 1 - (n - 1) sum o d / sum n_c n_k d
    # = 1 - 3 * (2 * 4) / (2 * 3 * 1 * 4) = 0
    assert score.agreement(np.array([[1, 1], [-1, 1]], float)) == pytest.approx(0.0, abs=1e-12)


def test_matrix_and_sign_tests_from_hand_made_raters(study):
    d, m = study
    rs = [_response(m, f"r{k}", _prefers(["a", "b", "c", "d"])) for k in range(6)]
    res = score.score(m, rs, bootstrap=50)
    mat = np.array([[np.nan if v is None else v for v in row] for row in res["matrix"]["all"]])
    # everyone prefers the earlier method: +1 above the diagonal, -1 below
    assert np.allclose(np.triu(mat, 1)[np.triu_indices(4, 1)], 1) and np.allclose(mat[np.tril_indices(4, -1)], -1)
    assert res["excluded_raters"] == [] and res["agreement"]["all"] == pytest.approx(1.0)
    t = res["sign_tests"]["all"]
    assert all(r["b_preferred"] == 0 and r["a_preferred"] > 0 and r["similar"] == 0 for r in t)
    ab = next(r for r in t if (r["a"], r["b"]) == ("a", "b"))
    assert ab["p"] == pytest.approx(2 * 0.5 ** ab["a_preferred"])
    assert ab["p_holm"] >= ab["p"]
    j = res["jod"]
    assert j["a"][0] == 0 and j["a"][0] > j["b"][0] > j["c"][0] > j["d"][0]
    # "similar" everywhere: a zero matrix and a flat scale
    rs = [_response(m, f"s{k}", lambda q: q["expected"] if q["kind"] != "pair" else "similar") for k in range(4)]
    res = score.score(m, rs, bootstrap=20)
    assert all(v in (None, 0.0) for row in res["matrix"]["all"] for v in row)
    assert all(abs(v[0]) < 1e-6 for v in res["jod"].values())
    assert all(r["p"] is None for r in res["sign_tests"]["all"])


def test_validation_rejects_bad_and_foreign_files_keeps_good_ones(study, tmp_path):
    d, m = study
    good = _response(m, "good", _prefers(list(METHODS)))
    files = {"good.json": good, "foreign.json": {**good, "study_id": "0000"},
             "choice.json": {**good, "rater_id": "c", "answers": [{**good["answers"][0], "choice": "maybe"}]},
             "notmine.json": {**_response(m, "x", _prefers(list(METHODS))), "rater_id": "y"},
             "twice.json": {**good, "rater_id": "t"}, "zz-again.json": good, "list.json": [1, 2]}
    for name, v in files.items():
        (tmp_path / name).write_text(json.dumps(v))
    (tmp_path / "broken.json").write_text("{not json")
    valid, rejected = score.load_responses([tmp_path], m)
    assert [v["rater_id"] for v in valid] == ["good"]
    why = {r["path"].split("/")[-1]: " ".join(r["reasons"]) for r in rejected}
    assert "foreign" in why["foreign.json"] and "'maybe'" in why["choice.json"]
    assert "assignment" in why["notmine.json"] and "assignment" in why["twice.json"]
    assert "already has a response file" in why["zz-again.json"] and "JSON object" in why["list.json"]
    assert why["broken.json"]
    with pytest.raises(CuboidmapsError, match="no valid response"):
        score.score_files([tmp_path / "foreign.json"], d, tmp_path / "out")


def test_catch_trials_flag_and_exclude_careless_raters(study):
    d, m = study
    q = simulate.parse_prefer("a>b>c>d", m["methods"])
    rs = simulate.simulate_responses(m, q, 12, noise=0.5, careless=3, lapse=0.0, seed=1)
    res = score.score(m, rs, bootstrap=20)
    assert res["excluded_raters"] == ["sim-009", "sim-010", "sim-011"]
    kept = score.score(m, rs, bootstrap=20, keep_flagged=True)
    assert kept["excluded_raters"] == [] and kept["flagged_raters"] == res["excluded_raters"]
    assert kept["raters_scored"] == 12 and res["raters_scored"] == 9


def test_recovers_the_order_at_low_noise(study):
    d, m = study
    for order in ("a>b>c>d", "c>a>d>b"):
        q = simulate.parse_prefer(order, m["methods"], gap=0.5)
        res = score.score(m, simulate.simulate_responses(m, q, 20, noise=0.2, seed=2), bootstrap=50)
        est = [res["jod"][x][0] for x in m["methods"]]
        assert kendalltau(est, [q[x] for x in m["methods"]]).statistic == pytest.approx(1.0)


def test_intervals_cover_the_true_scale_at_the_stated_rate(study):
    d, m = study
    q = simulate.parse_prefer("a>b>c>d", m["methods"], gap=0.5)
    r = simulate.coverage_experiment(m, q, repeats=100, raters=20, bootstrap=20, seed=0,
                                     intervals=(score.DEFAULT_INTERVAL,))
    # the scorer's jackknife-t intervals, 300 seeded intervals with nominal 95 % (100 studies x 3
    # non-reference methods): a binomial sd is 0.013, so 0.92 and 0.99 are 2.4 and 3 sd away;
    # too wide fails as well as too narrow
    assert r["interval"] == score.DEFAULT_INTERVAL == "jackknife-t"
    assert 0.92 <= r["coverage"] <= 0.99
    assert r["kendall_tau_mean"] > 0.8  # noise 1 at 0.5 JOD gaps: the order is usually, not always, right
    # no ties and noise 1: the true scale is the preference gaps themselves
    assert simulate.implied_scale(m["methods"], q, noise=1.0, tie=0.0) == pytest.approx(
        {k: v for k, v in q.items()}, abs=1e-3)


def test_jod_interval_known_answers():
    point = np.array([0.0, -1.0])
    boots = np.array([[0.0, -1.2], [0.0, -1.0], [0.0, -0.8]])  # sd (ddof 1) of the second: 0.2
    wins = np.array([[[0, 3], [1, 0]]] * 5, dtype=float)  # 5 raters
    lo, hi = score.jod_interval(point, boots, wins, 0, "t")
    half = 2.7764451051977987 * 0.2  # t(0.975, 4 degrees of freedom) x sd
    assert lo == pytest.approx([0.0, -1.0 - half]) and hi == pytest.approx([0.0, -1.0 + half])
    lo, hi = score.jod_interval(point, boots, wins, 0, "percentile")
    assert lo[1] == pytest.approx(-1.19) and hi[1] == pytest.approx(-0.81)  # numpy's linear quantiles
    # every rater alike: the jackknife has no spread, so BCa is the bias-corrected percentile
    # interval; the point is the median fit, so no bias correction either
    assert score.jod_interval(point, boots, wins, 0, "bca")[0] == pytest.approx(lo)
    assert np.allclose(score.jod_interval(point, boots, wins, 0, "jackknife-t"), point, atol=1e-6)
    # two kinds of rater: the leave-one-out fits differ, the jackknife se is no longer 0
    mixed = np.concatenate([wins[:3], np.array([[[0, 1], [3, 0]]] * 2, dtype=float)])
    lo, hi = score.jod_interval(point, boots, mixed, 0, "jackknife-t")
    assert lo[0] == hi[0] == 0.0 and hi[1] - lo[1] > 0.1 and hi[1] + lo[1] == pytest.approx(2 * point[1])
    # the scorer's path makes no bootstrap fits for it and gives the same interval
    p2, lo2, hi2, se = score.jod_bootstrap(mixed, score.rater_resample(5, 3, 0), 0)
    lo3, hi3 = score.jod_interval(p2, boots, mixed, 0, "jackknife-t")
    assert lo2 == pytest.approx(lo3) and hi2 == pytest.approx(hi3) and se[1] > 0
    with pytest.raises(UsageError):
        score.jod_interval(point, boots, wins, 0, "normal")


def test_simulated_responses_are_the_page_format_and_seeded(study, tmp_path):
    d, m = study
    q = simulate.parse_prefer("b>a>c>d", m["methods"])
    a = simulate.simulate_responses(m, q, 3, seed=4)
    assert a == simulate.simulate_responses(m, q, 3, seed=4) != simulate.simulate_responses(m, q, 3, seed=5)
    assert all(score.validate_response(r, m) == [] for r in a)
    with pytest.raises(UsageError, match="missing d"):
        simulate.parse_prefer("a>b>c", m["methods"])
    with pytest.raises(UsageError, match="unknown"):
        simulate.parse_prefer("a>b>c>d>zz", m["methods"])


def test_cli_simulate_then_score_json(study, tmp_path, capsys):
    d, m = study
    assert main(["study", "simulate", str(d), "--raters", "8", "--prefer", "d>c>b>a", "--noise", "0.3",
                 "--careless", "1", "--out", str(tmp_path / "resp")]) == 0
    (tmp_path / "resp" / "junk.json").write_text("[]")
    capsys.readouterr()
    assert main(["study", "score", str(tmp_path / "resp"), "--study", str(d), "--out", str(tmp_path / "out"),
                 "--bootstrap", "50", "--json"]) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert {"methods", "jod", "excluded_raters", "matrix"} <= set(out)
    assert out["excluded_raters"] == ["sim-007"] and "junk.json" in cap.err
    v = {k: x[0] for k, x in out["jod"].items()}
    assert v["d"] > v["c"] > v["b"] > v["a"] == 0
    assert all(lo <= val <= hi for val, lo, hi in out["jod"].values())
    for f in ("score.json", "report.md", "matrices.png", "jod.png"):
        assert (tmp_path / "out" / f).stat().st_size > 0
    assert "| **a** |" in (tmp_path / "out" / "report.md").read_text()
    assert main(["study", "simulate", str(d), "--raters", "2", "--prefer", "a>b", "--out", str(tmp_path / "x")]) == 2
    assert main(["study", "score", str(tmp_path / "resp"), "--study", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
