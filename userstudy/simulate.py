"""`cuboidmaps study simulate STUDY --raters N --prefer A>B>C [--noise X] --out DIR`: raters of known
preferences, for tests, the coverage experiment and the demo.

The model (Bradley-Terry in JOD units, the scale the scorer fits): method m has a true quality
q[m] in JOD; `--prefer A>B>C` gives q = 0, -gap, -2 gap, ... (gap 1 JOD unless told). A rater
looking at a pair (left L, right R) perceives d = q[L] - q[R] + e, e logistic with scale
noise / ln 3, so that with noise 1 and no ties P(L preferred) = 1 / (1 + 3^-(q[L] - q[R])):
1 JOD is 75 % preference, exactly the scorer's definition. The rater answers "left" when
d > tie, "right" when d < -tie, else "similar". Catch trials are answered as expected except with
probability `lapse` (then one of the other two answers at random); `careless` raters (the last
ones) answer everything uniformly at random, and should be caught by the catch trials.

With ties, counting a tie as half a win each, the scale the scorer converges to is not q itself
but `implied_scale` (the Bradley-Terry fit of the expected half-win rates); with tie 0 and the
same noise it is q / noise.
"""
from __future__ import annotations

import math
import os
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from cuboidmaps.errors import UsageError
from cuboidmaps.schema import write_json

from .make import CHOICES, FORMAT_VERSION, RESPONSE_FORMAT, rater_questions

#: Timestamps of simulated answers start here (fixed, so the same seed gives the same bytes).
SIM_EPOCH = datetime(2026, 1, 1, tzinfo=timezone.utc)


def parse_prefer(text: str, methods: list[str], *, gap: float = 1.0) -> dict[str, float]:
    """"A>B>C" -> {A: 0, B: -gap, C: -2 gap} (JOD); every study method exactly once."""
    names = [s.strip() for s in text.split(">")]
    problems = []
    if any(not n for n in names):
        problems.append(f"empty name in {text!r} (expected e.g. 'a>b>c')")
    unknown = [n for n in names if n and n not in methods]
    if unknown:
        problems.append(f"unknown method(s) {', '.join(unknown)}; the study has {', '.join(methods)}")
    missing = [m for m in methods if m not in names]
    if missing:
        problems.append(f"every study method must appear once; missing {', '.join(missing)}")
    if len(set(names)) != len(names):
        problems.append(f"a method appears twice in {text!r}")
    if problems:
        raise UsageError(None, "--prefer", "; ".join(problems))
    return {n: -gap * k for k, n in enumerate(names)}


def simulate_responses(manifest: dict, quality: dict[str, float], n_raters: int, *, noise: float = 1.0,
                       tie: float = 0.25, lapse: float = 0.02, careless: int = 0, seed: int = 0,
                       first_rater: int = 0) -> list[dict]:
    """Response dicts (the page's format) of `n_raters` simulated raters "sim-000", ...

    quality: {method: JOD}; noise: the perceptual noise (1 = the JOD model); tie: |d| below this
    (JOD) is "similar"; lapse: probability of missing a catch trial; careless: how many of the
    raters (the last ones) answer at random. Rater k draws from numpy's default_rng([seed, k])."""
    if n_raters < 1:
        raise UsageError(None, "--raters", f"must be >= 1, got {n_raters}")
    # each test is written so that NaN fails it (every comparison with NaN is False)
    for flag, value, ok, expected in (("--noise", noise, noise >= 0, "a number >= 0"),
                                      ("--tie", tie, tie >= 0, "a number >= 0 (JOD)"),
                                      ("--lapse", lapse, 0 <= lapse <= 1, "a probability in [0, 1]"),
                                      ("--careless", careless, 0 <= careless <= n_raters,
                                       f"a count in 0..{n_raters} (--raters)")):
        if not ok:
            raise UsageError(None, flag, f"must be {expected}, got {value}")
    by_id = {q["id"]: q for q in manifest["questions"]}
    scale = noise / math.log(3.0)
    out = []
    for k in range(first_rater, first_rater + n_raters):
        rng = np.random.default_rng([seed, k])
        rater = f"sim-{k:03d}"
        is_careless = k >= first_rater + n_raters - careless
        order = rater_questions(manifest, rater)
        u_noise = rng.random(len(order))
        u_lapse = rng.random(len(order))
        picks = rng.integers(0, 3, len(order))
        seconds = np.round(rng.lognormal(math.log(3.0), 0.4, len(order)), 3)
        t = SIM_EPOCH + timedelta(hours=k)
        started = t
        answers = []
        for i, qid in enumerate(order):
            q = by_id[qid]
            if is_careless:
                choice = CHOICES[picks[i]]
            elif q["kind"] == "pair":
                # logistic noise by inversion: e = scale * logit(u)
                u = min(max(u_noise[i], 1e-12), 1 - 1e-12)
                d = quality[q["left"]["method"]] - quality[q["right"]["method"]] + scale * math.log(u / (1 - u))
                choice = "left" if d > tie else "right" if d < -tie else "similar"
            else:
                choice = q["expected"]
                if u_lapse[i] < lapse:
                    others = [c for c in CHOICES if c != choice]
                    choice = others[picks[i] % 2]
            t += timedelta(seconds=float(seconds[i]))
            answers.append({"question_id": qid, "choice": choice, "seconds": float(seconds[i]),
                            "at": t.isoformat().replace("+00:00", "Z")})
        out.append({"format": RESPONSE_FORMAT, "version": FORMAT_VERSION, "study_id": manifest["study_id"],
                    "rater_id": rater, "started_at": started.isoformat().replace("+00:00", "Z"),
                    "finished_at": t.isoformat().replace("+00:00", "Z"),
                    "user_agent": "cuboidmaps simulated rater", "answers": answers})
    return out


def half_win_probability(delta, *, noise: float, tie: float):
    """P(left preferred) + P(similar) / 2 for a true difference `delta` (JOD) under the model."""
    delta = np.asarray(delta, dtype=float)
    if noise == 0:
        return np.where(delta > tie, 1.0, np.where(delta < -tie, 0.0, 0.5))
    s = noise / math.log(3.0)
    above = 1 / (1 + np.exp(-(delta - tie) / s))
    below = 1 / (1 + np.exp(-(-tie - delta) / s))
    return 0.5 * (1 + above - below)


def implied_scale(methods: list[str], quality: dict[str, float], *, noise: float, tie: float,
                  reference: str | None = None) -> dict[str, float]:
    """The JOD scale the scorer converges to with many raters answering every pair equally
    often: the Bradley-Terry fit (choix) of the expected half-win matrix, reference at 0."""
    from .score import fit_jod

    q = np.array([quality[m] for m in methods])
    wins = half_win_probability(q[:, None] - q[None, :], noise=noise, tie=tie) * 1000.0
    np.fill_diagonal(wins, 0.0)
    jod = fit_jod(wins, methods.index(reference) if reference else 0)
    return dict(zip(methods, (float(v) for v in jod)))


def write_responses(out_dir: str | os.PathLike, responses: list[dict]) -> list[Path]:
    """One file per rater, DIR/response-<study_id>-<rater_id>.json (the page's file name)."""
    out_dir = Path(out_dir)
    return [write_json(out_dir / f"response-{r['study_id']}-{r['rater_id']}.json", r) for r in responses]


def coverage_experiment(manifest: dict, quality: dict[str, float], *, repeats: int = 50, raters: int = 20,
                        noise: float = 1.0, tie: float = 0.25, bootstrap: int = 200, seed: int = 0,
                        reference: str | None = None, intervals: tuple[str, ...] | None = None) -> dict:
    """How often the scorer's 95 % JOD intervals (bootstrap over raters, all answers) cover the
    true scale (`implied_scale`), over `repeats` seeded simulated studies of `raters` raters each
    (repeat k uses raters sim-(k*raters) ...: new answers and new assignments). Every interval
    method in `intervals` (default: all of score.INTERVALS) is computed from the same bootstrap
    fits, so they are compared on the same studies. Returns {"coverage" (the scorer's method:
    fraction of (repeat, non-reference method) intervals covering the truth), "interval" (its
    name), "coverage_by_interval" {method: fraction}, "width_by_interval" {method: mean width,
    JOD}, "per_method", "bootstrap_sd_mean", "empirical_sd", "mean_bias" (JOD),
    "kendall_tau_mean", "kendall_tau_min", "truth", "repeats", "raters", "bootstrap",
    "nominal": 0.95}."""
    from scipy.stats import kendalltau

    from .score import ALL, DEFAULT_INTERVAL, INTERVALS, jod_boot_samples, jod_interval, rater_resample, rater_tensors

    intervals = tuple(intervals or INTERVALS)
    if DEFAULT_INTERVAL not in intervals:
        intervals = (DEFAULT_INTERVAL, *intervals)
    methods = list(manifest["methods"])
    ref = methods.index(reference) if reference else 0
    truth = implied_scale(methods, quality, noise=noise, tie=tie, reference=reference)
    t = np.array([truth[m] for m in methods])
    others = [k for k in range(len(methods)) if k != ref]
    hits = {iv: np.zeros((repeats, len(others)), dtype=bool) for iv in intervals}
    widths = {iv: np.zeros((repeats, len(others))) for iv in intervals}
    taus, points, sds = [], [], []
    for rep in range(repeats):
        responses = simulate_responses(manifest, quality, raters, noise=noise, tie=tie, lapse=0.0, seed=seed,
                                       first_rater=rep * raters)
        wins = rater_tensors(manifest, responses, [ALL])[0][:, 0]
        point, boots = jod_boot_samples(wins, rater_resample(raters, bootstrap, seed + rep), ref)
        for iv in intervals:
            lo, hi = jod_interval(point, boots, wins, ref, iv)
            hits[iv][rep] = (lo[others] <= t[others]) & (t[others] <= hi[others])
            widths[iv][rep] = hi[others] - lo[others]
        taus.append(float(kendalltau(point, t).statistic))
        points.append(point[others])
        sds.append(boots.std(axis=0)[others])
    points, sds = np.array(points), np.array(sds)
    main = hits[DEFAULT_INTERVAL]
    return {"coverage": float(main.mean()), "interval": DEFAULT_INTERVAL,
            "coverage_by_interval": {iv: float(h.mean()) for iv, h in hits.items()},
            "width_by_interval": {iv: float(w.mean()) for iv, w in widths.items()},
            "per_method": {methods[k]: float(main[:, n].mean()) for n, k in enumerate(others)},
            # is the interval's width right? the bootstrap sd against the spread over repeats,
            # and the estimate's bias against the truth (both per method, then averaged)
            "bootstrap_sd_mean": float(sds.mean()), "empirical_sd": float(points.std(axis=0).mean()),
            "mean_bias": float((points - t[others]).mean()),
            "kendall_tau_mean": float(np.mean(taus)), "kendall_tau_min": float(np.min(taus)),
            "truth": truth, "repeats": repeats, "raters": raters, "bootstrap": bootstrap, "noise": noise,
            "tie": tie, "nominal": 0.95}
