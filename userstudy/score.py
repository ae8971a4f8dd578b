"""`cuboidmaps study score RESPONSES... --study STUDY --out DIR [--json]`: validate response files,
flag careless raters, and score the study.

Per answer on a method-pair question, from the row method's side: +1 preferred, 0 similar, -1
not (thesis §4.2.3). What is computed (EVALUATION.md, "User-study scoring"):

- Validation: each response file against the manifest (format, study id, rater id, answers that
  are the rater's own assignment, no question twice, choices and timings well-formed). A bad or
  foreign file is rejected with its reasons; the valid ones are kept. A second file of a rater
  already seen is rejected.
- Catch trials: a rater fails when they miss more than manifest["catch_rule"]["max_missed_fraction"]
  (25 %) of the catch trials they answered, or answered none; failed raters are excluded unless
  keep_flagged.
- Matrices per difficulty and overall: M[i, j] = mean over all answers comparing i and j of the
  score of i (antisymmetric; NaN where never compared), with 95 % percentile bootstrap intervals
  over raters (raters resampled with replacement).
- Sign tests per method pair (ties dropped; two-sided exact binomial, scipy), Holm-corrected
  within each difficulty group.
- Scale: Bradley-Terry by choix's `ilsr_pairwise_dense` on the win matrix with a tie as half a
  win each and a small regularisation (ALPHA), converted to JOD: choix's P(i beats j) =
  1 / (1 + exp(theta_j - theta_i)) and 1 JOD is 75 % preference, so JOD = theta / ln 3 (a
  difference of ln 3 in theta is odds 3:1). The reference (first method, or `reference`) is 0.
  Intervals: 95 % jackknife-t over raters (point +/- t(0.975, R - 1) x the leave-one-rater-out
  jackknife standard error; the percentile bootstrap under-covered at 20 raters, see the
  coverage experiment in docs/userstudy.md).
- Inter-rater agreement: Krippendorff's alpha, ordinal, on the -1 / 0 / +1 answers ("left" = +1)
  of the pair questions answered by two or more raters (the `krippendorff` package).
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from cuboidmaps import durable
from cuboidmaps.errors import CuboidmapsError, UsageError
from cuboidmaps.schema import read_json, write_json

from .make import CHOICES, FORMAT_VERSION, RESPONSE_FORMAT, rater_questions

#: choix's Markov-chain regularisation: keeps the fit finite when a method wins every comparison
#: in a bootstrap sample; tiny next to a study's counts (tens to thousands per pair).
ALPHA = 0.01
LN3 = math.log(3.0)
CHOICE_SCORE = {"left": 1, "similar": 0, "right": -1}
ALL = "all"


# ---------------------------------------------------------------- validation
def validate_response(value, manifest: dict, *, assignment_cache: dict | None = None) -> list[str]:
    """Reasons why `value` (a decoded response file) is not a valid response to `manifest`;
    empty when it is valid."""
    if not isinstance(value, dict):
        return [f"not a JSON object (got {type(value).__name__})"]
    if value.get("format") != RESPONSE_FORMAT or value.get("version") != FORMAT_VERSION:
        return [f"not a {RESPONSE_FORMAT} version {FORMAT_VERSION} file (format {value.get('format')!r}, "
                f"version {value.get('version')!r})"]
    if value.get("study_id") != manifest["study_id"]:
        return [f"foreign: made for study {value.get('study_id')!r}, this study is {manifest['study_id']!r}"]
    rater = value.get("rater_id")
    if not isinstance(rater, str) or not rater.strip():
        return ["rater_id: must be a non-empty string"]
    answers = value.get("answers")
    if not isinstance(answers, list) or not answers:
        return ["answers: must be a non-empty list"]
    cache = assignment_cache if assignment_cache is not None else {}
    if rater not in cache:
        cache[rater] = set(rater_questions(manifest, rater))
    assigned = cache[rater]
    reasons, seen = [], set()
    for i, a in enumerate(answers):
        if not isinstance(a, dict):
            reasons.append(f"answers[{i}]: not an object")
            continue
        qid, choice, sec = a.get("question_id"), a.get("choice"), a.get("seconds")
        if not isinstance(qid, str) or qid not in assigned:
            reasons.append(f"answers[{i}].question_id: {qid!r} is not in rater {rater!r}'s assignment")
        elif qid in seen:
            reasons.append(f"answers[{i}].question_id: {qid!r} answered twice")
        seen.add(qid)
        if choice not in CHOICES:
            reasons.append(f"answers[{i}].choice: {choice!r} is not one of {', '.join(CHOICES)}")
        if isinstance(sec, bool) or not isinstance(sec, (int, float)) or not math.isfinite(sec) or sec < 0:
            reasons.append(f"answers[{i}].seconds: {sec!r} is not a number >= 0")
        if len(reasons) >= 5:
            reasons.append("(further problems not listed)")
            break
    return reasons


def load_responses(paths: list[str | os.PathLike], manifest: dict) -> tuple[list[dict], list[dict]]:
    """(valid responses with "path" added, rejected [{"path", "reasons"}]). Folders are expanded
    to their *.json files (sorted)."""
    files: list[Path] = []
    for p in map(Path, paths):
        files += sorted(p.glob("*.json")) if p.is_dir() else [p]
    valid, rejected, raters, cache = [], [], {}, {}
    for f in files:
        if not f.is_file():
            rejected.append({"path": str(f), "reasons": ["no such file"]})
            continue
        value, probs = read_json(f)
        reasons = [p.message for p in probs] or validate_response(value, manifest, assignment_cache=cache)
        if not reasons and value["rater_id"] in raters:
            reasons = [f"rater {value['rater_id']!r} already has a response file ({raters[value['rater_id']]})"]
        if reasons:
            rejected.append({"path": str(f), "reasons": reasons})
            continue
        raters[value["rater_id"]] = str(f)
        valid.append({**value, "path": str(f)})
    return valid, rejected


# ---------------------------------------------------------------- statistics
def holm(pvalues) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values (same order as given; NaN passed through)."""
    p = np.asarray(pvalues, dtype=float)
    out = np.full_like(p, np.nan)
    ok = np.flatnonzero(~np.isnan(p))
    m = len(ok)
    order = ok[np.argsort(p[ok], kind="stable")]
    running = 0.0
    for rank, idx in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[idx]))
        out[idx] = running
    return out


def fit_jod(wins: np.ndarray, reference: int = 0) -> np.ndarray:
    """JOD scale (M,) float64 from a win matrix (M, M) (wins[i, j]: times i beat j, ties as 0.5
    each): Bradley-Terry (choix.ilsr_pairwise_dense, ALPHA) divided by ln 3, reference at 0."""
    import choix

    theta = choix.ilsr_pairwise_dense(np.asarray(wins, dtype=float), alpha=ALPHA, max_iter=500, tol=1e-10)
    return (theta - theta[reference]) / LN3


def _connected(counts: np.ndarray) -> bool:
    m = len(counts)
    seen, stack = {0}, [0]
    while stack:
        i = stack.pop()
        for j in np.flatnonzero((counts[i] + counts[:, i]) > 0):
            if int(j) not in seen:
                seen.add(int(j))
                stack.append(int(j))
    return len(seen) == m


def _percentile_interval(samples: np.ndarray, axis=0) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(all="ignore"):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanpercentile(samples, 2.5, axis=axis), np.nanpercentile(samples, 97.5, axis=axis)


def agreement(values: np.ndarray) -> float | None:
    """Krippendorff's alpha (ordinal) of a (raters, questions) array of -1 / 0 / +1 with NaN
    where a rater did not answer; only questions with >= 2 answers count. None when no question
    has two answers or every answer is the same value (alpha undefined)."""
    import krippendorff

    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return None
    keep = (~np.isnan(values)).sum(axis=0) >= 2
    data = values[:, keep]
    if data.shape[1] == 0 or len(np.unique(data[~np.isnan(data)])) < 2:
        return None
    return float(krippendorff.alpha(reliability_data=data, level_of_measurement="ordinal",
                                    value_domain=[-1, 0, 1]))


def rater_tensors(manifest: dict, responses: list[dict], groups: list[str]):
    """Per-rater tallies of the pair answers, each float64 (R, G, M, M) for R responses, G groups
    (difficulties, then ALL: every pair answer; a difficulty not listed counts in ALL only), M = len(manifest["methods"]): wins (i beat j, a tie 0.5 each),
    total (sum of +1 / 0 / -1 from i's side), counts (answers comparing i and j, both orders),
    strict (int64: i strictly preferred); and values (G, R, pair questions): -1 / 0 / +1 with
    "left" = +1, NaN where unanswered (for agreement)."""
    methods = manifest["methods"]
    idx = {m: i for i, m in enumerate(methods)}
    by_id = {q["id"]: q for q in manifest["questions"]}
    pair_col = {q["id"]: k for k, q in enumerate(q for q in manifest["questions"] if q["kind"] == "pair")}
    R, G, M = len(responses), len(groups), len(methods)
    g_idx = {g: k for k, g in enumerate(groups)}
    wins = np.zeros((R, G, M, M))      # i beat j, ties 0.5 each
    total = np.zeros((R, G, M, M))     # sum of +1 / 0 / -1 from i's side
    counts = np.zeros((R, G, M, M))    # answers comparing i and j (both orders filled)
    strict = np.zeros((R, G, M, M), dtype=np.int64)  # i strictly preferred over j
    values = np.full((G, R, len(pair_col)), np.nan)  # for agreement
    for r_k, r in enumerate(responses):
        for a in r["answers"]:
            q = by_id[a["question_id"]]
            if q["kind"] != "pair":
                continue
            s = CHOICE_SCORE[a["choice"]]
            i, j = idx[q["left"]["method"]], idx[q["right"]["method"]]
            for g in ([g_idx[q["difficulty"]]] if q["difficulty"] in g_idx else []) + [g_idx[ALL]]:
                total[r_k, g, i, j] += s
                total[r_k, g, j, i] -= s
                counts[r_k, g, i, j] += 1
                counts[r_k, g, j, i] += 1
                wins[r_k, g, i, j] += (s + 1) / 2
                wins[r_k, g, j, i] += (1 - s) / 2
                if s:
                    strict[r_k, g, (i if s > 0 else j), (j if s > 0 else i)] += 1
                values[g, r_k, pair_col[q["id"]]] = s
    return wins, total, counts, strict, values


#: JOD interval methods (see jod_interval); "jackknife-t" is the scorer's, chosen by the coverage
#: experiment in docs/userstudy.md: closest to 95 % at 12 and 20 raters (the percentile and BCa
#: bootstraps covered about 90 %, the bootstrap-t about 93.5 %).
INTERVALS = ("t", "percentile", "bca", "jackknife-t")
DEFAULT_INTERVAL = "jackknife-t"
JOD_INTERVAL_TEXT = "jackknife-t over raters: value +/- t(0.975, raters - 1) x leave-one-rater-out jackknife se"


def jod_boot_samples(wins: np.ndarray, resample: np.ndarray, reference: int) -> tuple[np.ndarray, np.ndarray]:
    """(point (M,), boots (B, M)) JOD from per-rater win matrices (R, M, M) and bootstrap rater
    weights (B, R) (multinomial counts): the fit of all raters and the fit of each resample."""
    point = fit_jod(wins.sum(0), reference)
    boots = np.array([fit_jod(np.einsum("r,rij->ij", w, wins), reference) for w in resample])
    return point, boots


def jod_interval(point: np.ndarray, boots: np.ndarray, wins: np.ndarray, reference: int,
                 method: str = DEFAULT_INTERVAL) -> tuple[np.ndarray, np.ndarray]:
    """95 % interval (low, high), each (M,) JOD, for a scale `point` (M,) with bootstrap fits
    `boots` (B, M) over R raters (wins: their win matrices (R, M, M), used by "bca").

    - "t": point +/- t(0.975, R - 1) x the bootstrap standard deviation (ddof 1): the raters
      are the sampling unit, so R - 1 degrees of freedom widen the normal interval for a
      study of a few tens of raters.
    - "percentile": the 2.5 and 97.5 % quantiles of the bootstrap fits.
    - "bca": bias-corrected and accelerated percentiles (Efron 1987): bias from the share of
      fits below the point, acceleration from a leave-one-rater-out jackknife (R more fits).
    - "jackknife-t": point +/- t(0.975, R - 1) x the leave-one-rater-out jackknife standard
      error, sqrt((R - 1) / R x sum (fit_-r - mean)^2) (R fits; boots unused).
    The reference's value is 0 in every fit, so its interval is [0, 0]."""
    from scipy.stats import norm, t as student_t

    if method not in INTERVALS:
        raise UsageError(None, "interval", f"{method!r} is not one of {', '.join(INTERVALS)}")
    if method == "percentile":
        return _percentile_interval(boots)
    t_quantile = student_t.ppf(0.975, max(len(wins) - 1, 1))
    if method == "t":
        half = t_quantile * boots.std(axis=0, ddof=1 if len(boots) > 1 else 0)
        return point - half, point + half
    total = wins.sum(0)
    jack = np.array([fit_jod(total - w, reference) for w in wins])  # (R, M) leave one rater out
    d = jack.mean(0) - jack
    if method == "jackknife-t":
        half = t_quantile * np.sqrt((len(wins) - 1) / len(wins) * (d ** 2).sum(0))
        return point - half, point + half
    spread = (d ** 2).sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        # raters alike (or the reference): the jackknife spread is rounding noise, and so would
        # its skew ratio be; no acceleration then
        accel = np.where(spread > 1e-18, (d ** 3).sum(0) / (6.0 * spread ** 1.5), 0.0)
        share = ((boots < point).sum(0) + 0.5 * (boots == point).sum(0)) / len(boots)
        z0 = norm.ppf(np.clip(share, 0.5 / len(boots), 1 - 0.5 / len(boots)))
        bounds = []
        for z in (norm.ppf(0.025), norm.ppf(0.975)):
            level = norm.cdf(z0 + (z0 + z) / (1 - accel * (z0 + z)))
            bounds.append(np.array([np.quantile(boots[:, k], level[k]) for k in range(boots.shape[1])]))
    return bounds[0], bounds[1]


def jod_bootstrap(wins: np.ndarray, resample: np.ndarray, reference: int, interval: str = DEFAULT_INTERVAL):
    """(point, low, high, sd), each (M,) JOD, from per-rater win matrices (R, M, M) and
    bootstrap rater weights (B, R) (multinomial counts): 95 % intervals by `interval` (see
    jod_interval) and the standard error behind them: the bootstrap sd, or for "jackknife-t"
    (which makes no bootstrap fits, so `resample` is unused) the jackknife standard error."""
    if interval == "jackknife-t":
        point = fit_jod(wins.sum(0), reference)
        lo, hi = jod_interval(point, np.empty((0, len(point))), wins, reference, interval)
        from scipy.stats import t as student_t

        return point, lo, hi, (hi - lo) / 2 / student_t.ppf(0.975, max(len(wins) - 1, 1))
    point, boots = jod_boot_samples(wins, resample, reference)
    lo, hi = jod_interval(point, boots, wins, reference, interval)
    return point, lo, hi, boots.std(axis=0)


def rater_resample(n_raters: int, bootstrap: int, seed: int) -> np.ndarray:
    """(bootstrap, n_raters) float64: how often each rater is drawn in each resample."""
    rng = np.random.default_rng(seed)
    return rng.multinomial(n_raters, np.full(n_raters, 1.0 / n_raters), size=bootstrap).astype(float)


# ---------------------------------------------------------------- scoring
def score(manifest: dict, responses: list[dict], *, rejected: list[dict] | None = None, bootstrap: int = 1000,
          seed: int = 0, reference: str | None = None, keep_flagged: bool = False) -> dict:
    """Score valid responses (see the module docstring). Returns a JSON-able dict: methods,
    reference, groups, raters (per rater: answers, catch answered / missed, flagged, excluded),
    excluded_raters, rejected, matrix {group: M x M (None where never compared)},
    matrix_low / matrix_high, counts, sign_tests, jod {method: [value, low, high]}, jod_groups
    {group: same}, agreement {group: alpha}, bootstrap, alpha."""
    methods = list(manifest["methods"])
    if reference is not None and reference not in methods:
        raise UsageError(None, "--reference", f"{reference!r} is not a study method ({', '.join(methods)})")
    ref = methods.index(reference) if reference else 0
    if bootstrap < 1:
        raise UsageError(None, "--bootstrap", f"must be >= 1, got {bootstrap}")
    groups = [*manifest["difficulties"], ALL]
    by_id = {q["id"]: q for q in manifest["questions"]}
    max_missed = manifest.get("catch_rule", {}).get("max_missed_fraction", 0.25)

    raters, kept = [], []
    for r in responses:
        catch = [(a, by_id[a["question_id"]]) for a in r["answers"] if by_id[a["question_id"]]["kind"] != "pair"]
        missed = sum(a["choice"] != q["expected"] for a, q in catch)
        flagged = (manifest["catch_per_rater"] > 0 and not catch) or (bool(catch) and missed > max_missed * len(catch))
        row = {"rater_id": r["rater_id"], "path": r.get("path"), "answers": len(r["answers"]),
               "catch_answered": len(catch), "catch_missed": int(missed), "flagged": bool(flagged),
               "excluded": bool(flagged and not keep_flagged),
               "median_seconds": float(np.median([a["seconds"] for a in r["answers"]]))}
        raters.append(row)
        if not row["excluded"]:
            kept.append(r)
    if not kept:
        raise CuboidmapsError(None, "responses", "no rater left to score (all rejected or excluded)")

    R, G, M = len(kept), len(groups), len(methods)
    g_idx = {g: k for k, g in enumerate(groups)}
    wins, total, counts, strict, values = rater_tensors(manifest, kept, groups)

    resample = rater_resample(R, bootstrap, seed)  # (B, R) rater weights
    with np.errstate(invalid="ignore", divide="ignore"):
        matrix = total.sum(0) / counts.sum(0)
        boot_matrix = np.einsum("br,rgij->bgij", resample, total) / np.einsum("br,rgij->bgij", resample, counts)
    m_low, m_high = _percentile_interval(boot_matrix)

    from scipy.stats import binomtest

    sign_tests = {}
    for g_k, g in enumerate(groups):
        rows = []
        st = strict[:, g_k].sum(0)
        for i in range(M):
            for j in range(i + 1, M):
                n = int(st[i, j] + st[j, i])
                p = binomtest(int(st[i, j]), n, 0.5).pvalue if n else float("nan")
                rows.append({"a": methods[i], "b": methods[j], "a_preferred": int(st[i, j]),
                             "b_preferred": int(st[j, i]),
                             "similar": int(counts[:, g_k, i, j].sum() - n), "p": float(p)})
        for row, adj in zip(rows, holm([r["p"] for r in rows])):
            never = math.isnan(row["p"])  # no strict preference either way: no test
            row["p"], row["p_holm"] = (None, None) if never else (row["p"], float(adj))
            row["significant"] = bool(not never and adj < 0.05)
        sign_tests[g] = rows

    jod_groups = {}
    for g_k, g in enumerate(groups):
        if not _connected(counts[:, g_k].sum(0)):
            jod_groups[g] = None  # some methods were never compared with the others here
            continue
        point, lo, hi, _ = jod_bootstrap(wins[:, g_k], resample, ref)
        jod_groups[g] = {m: [float(point[k]), float(lo[k]), float(hi[k])] for k, m in enumerate(methods)}
    if jod_groups[ALL] is None:
        raise CuboidmapsError(None, "responses", "the methods are not all connected by comparisons; no common scale")

    def mat(a, g_k):
        return [[None if (i == j or not np.isfinite(a[g_k, i, j])) else float(a[g_k, i, j]) for j in range(M)]
                for i in range(M)]

    return {
        "study_id": manifest["study_id"], "methods": methods, "reference": methods[ref], "groups": groups,
        "raters": raters, "excluded_raters": [r["rater_id"] for r in raters if r["excluded"]],
        "flagged_raters": [r["rater_id"] for r in raters if r["flagged"]],
        "rejected": list(rejected or []), "raters_scored": R,
        "answers_scored": int(counts[:, g_idx[ALL]].sum() / 2),
        "matrix": {g: mat(matrix, k) for k, g in enumerate(groups)},
        "matrix_low": {g: mat(m_low, k) for k, g in enumerate(groups)},
        "matrix_high": {g: mat(m_high, k) for k, g in enumerate(groups)},
        "counts": {g: counts[:, k].sum(0).astype(int).tolist() for k, g in enumerate(groups)},
        "sign_tests": sign_tests, "jod": jod_groups[ALL], "jod_groups": jod_groups,
        "agreement": {g: agreement(values[k]) for k, g in enumerate(groups)},
        "agreement_measure": "Krippendorff's alpha, ordinal, -1/0/+1, pair questions with >= 2 raters",
        "jod_interval": JOD_INTERVAL_TEXT,
        "bootstrap": bootstrap, "alpha": ALPHA, "max_catch_missed": max_missed,
        "jod_definition": "Bradley-Terry (choix.ilsr_pairwise_dense, ties half wins) / ln 3: 1 JOD = 75 % preference",
    }


# ---------------------------------------------------------------- outputs
def _fmt(v, digits=2):
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:+.{digits}f}"


def _p(v):
    return "n/a" if v is None else f"{v:.3g}"


def report_markdown(res: dict) -> str:
    methods = res["methods"]
    out = [f"# User study {res['study_id']}", "",
           f"{res['raters_scored']} raters scored ({res['answers_scored']} pair answers); "
           f"excluded (failed catch trials): {', '.join(res['excluded_raters']) or 'none'}; "
           f"rejected files: {len(res['rejected'])}.", "",
           "## Preference matrices", "",
           "Row method vs column method: mean of +1 (row preferred) / 0 (similar) / -1, "
           "[95 % bootstrap interval over raters].", ""]
    for g in res["groups"]:
        out += [f"### {g.capitalize()}", "", "| | " + " | ".join(methods) + " |",
                "|---|" + "---|" * len(methods)]
        for i, a in enumerate(methods):
            cells = []
            for j in range(len(methods)):
                v = res["matrix"][g][i][j]
                cells.append("" if v is None else f"{_fmt(v)} [{_fmt(res['matrix_low'][g][i][j])}, "
                                                  f"{_fmt(res['matrix_high'][g][i][j])}]")
            out.append(f"| **{a}** | " + " | ".join(cells) + " |")
        out.append("")
    out += ["## Scale (JOD, 1 JOD = 75 % preference)", "",
            f"Reference {res['reference']} = 0; 95 % intervals: {res['jod_interval']}.", "",
            "| method | " + " | ".join(res["groups"]) + " |", "|---|" + "---|" * len(res["groups"])]
    for m in methods:
        cells = []
        for g in res["groups"]:
            j = res["jod_groups"][g]
            cells.append("n/a" if j is None else f"{_fmt(j[m][0])} [{_fmt(j[m][1])}, {_fmt(j[m][2])}]")
        out.append(f"| {m} | " + " | ".join(cells) + " |")
    out += ["", "## Sign tests (ties dropped; Holm-corrected per group)", "",
            "| group | method 1 | method 2 | 1 preferred | 2 preferred | similar | p | p (Holm) |",
            "|---|---|---|---|---|---|---|---|"]
    for g in res["groups"]:
        for t in res["sign_tests"][g]:
            out.append(f"| {g} | {t['a']} | {t['b']} | {t['a_preferred']} | {t['b_preferred']} | {t['similar']} | "
                       f"{_p(t['p'])} | {_p(t['p_holm'])}{' *' if t['significant'] else ''} |")
    out += ["", "## Agreement", "", f"{res['agreement_measure']}: " +
            ", ".join(f"{g} {('n/a' if v is None else f'{v:.3f}')}" for g, v in res["agreement"].items()), "",
            "## Raters", "", "| rater | answers | catch answered | catch missed | flagged | excluded |",
            "|---|---|---|---|---|---|"]
    for r in res["raters"]:
        out.append(f"| {r['rater_id']} | {r['answers']} | {r['catch_answered']} | {r['catch_missed']} | "
                   f"{'yes' if r['flagged'] else ''} | {'yes' if r['excluded'] else ''} |")
    if res["rejected"]:
        out += ["", "## Rejected files", ""] + [f"- {r['path']}: {'; '.join(r['reasons'])}" for r in res["rejected"]]
    return "\n".join(out) + "\n"


def _save_figure(fig, path: Path) -> None:
    with durable.atomic_path(path, suffix=".png") as tmp:  # fsynced, renamed; removed on failure
        fig.savefig(tmp, dpi=110, metadata={"Software": None})


def plot_matrices(res: dict, path: Path) -> None:
    """Fig. 4.3-like: one preference matrix per difficulty (row vs column, -1 .. +1), annotated."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [g for g in res["groups"] if g != ALL] or [ALL]
    methods = res["methods"]
    n = len(methods)
    fig, axes = plt.subplots(1, len(groups), figsize=(1.2 + 1.1 * n * len(groups), 0.9 + 0.9 * n), squeeze=False)
    for ax, g in zip(axes[0], groups):
        a = np.array([[np.nan if v is None else v for v in row] for row in res["matrix"][g]])
        im = ax.imshow(a, cmap="RdBu", vmin=-1, vmax=1)
        for i in range(n):
            for j in range(n):
                if np.isfinite(a[i, j]):
                    ax.text(j, i, f"{a[i, j]:+.2f}", ha="center", va="center", fontsize=8,
                            color="white" if abs(a[i, j]) > 0.6 else "black")
        ax.set_xticks(range(n), methods, rotation=45, ha="right", fontsize=8)
        ax.set_yticks(range(n), methods, fontsize=8)
        ax.set_title(g.capitalize())
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.8, label="row preferred (+1) .. column preferred (-1)")
    _save_figure(fig, path)
    plt.close(fig)


def plot_jod(res: dict, path: Path) -> None:
    """The JOD scale per method with its 95 % intervals, one series per group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = res["methods"]
    groups = [g for g in res["groups"] if res["jod_groups"][g] is not None]
    fig, ax = plt.subplots(figsize=(1.5 + 0.9 * len(methods), 3.2))
    width = 0.8 / len(groups)
    for k, g in enumerate(groups):
        j = res["jod_groups"][g]
        x = np.arange(len(methods)) + (k - (len(groups) - 1) / 2) * width
        v = np.array([j[m][0] for m in methods])
        err = np.array([[v[i] - j[m][1], j[m][2] - v[i]] for i, m in enumerate(methods)]).T
        ax.errorbar(x, v, yerr=err, fmt="o", capsize=3, label=g)
    ax.axhline(0, color="0.7", lw=0.8)
    ax.set_xticks(range(len(methods)), methods, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel(f"JOD (reference {res['reference']} = 0)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save_figure(fig, path)
    plt.close(fig)


def score_files(paths: list, study_dir, out_dir, *, bootstrap: int = 1000, seed: int = 0,
                reference: str | None = None, keep_flagged: bool = False) -> dict:
    """Load, validate and score response files; write out_dir/score.json, report.md,
    matrices.png and jod.png. Returns the score dict with "files"."""
    from .make import load_manifest

    manifest = load_manifest(study_dir)
    valid, rejected = load_responses(paths, manifest)
    if not valid:
        reasons = "; ".join(f"{r['path']}: {r['reasons'][0]}" for r in rejected[:5])
        raise CuboidmapsError(None, "responses", f"no valid response file ({reasons or 'none given'})")
    res = score(manifest, valid, rejected=rejected, bootstrap=bootstrap, seed=seed, reference=reference,
                keep_flagged=keep_flagged)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_matrices(res, out_dir / "matrices.png")
    plot_jod(res, out_dir / "jod.png")
    durable.write_text(out_dir / "report.md", report_markdown(res))
    res["files"] = ["score.json", "report.md", "matrices.png", "jod.png"]
    write_json(out_dir / "score.json", res)
    return res


def summary_json(res: dict) -> dict:
    """The `--json` view: methods, jod, excluded_raters, matrix (and rejected files)."""
    return {k: res[k] for k in ("methods", "jod", "excluded_raters", "matrix", "rejected", "reference",
                                "raters_scored", "agreement")}


def dumps(value) -> str:
    return json.dumps(value, indent=1, sort_keys=True, allow_nan=False)
