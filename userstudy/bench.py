"""`cuboidmaps bench study`: seconds to score a study of 100 raters x 200 answers, and the
measured coverage of the scale's 95 % intervals.

- score_100x200_s: wall seconds of `score_files` (read and validate 100 response files of 200
  answers each, catch trials, matrices with 1000 bootstrap resamples over raters, sign tests,
  JOD scale per difficulty and overall with jackknife-t intervals (R refits each), agreement,
  report and figures),
  median of 3 runs (1 with --quick). The study: 5 methods, 24 scenes (240 method-pair
  questions, 48 catch trials), 200 questions per rater (20 catch trials).
- the table splits that time: loading and validating the files, scoring, writing the outputs.
- coverage_95: the fraction of the scorer's 95 % JOD intervals (jackknife-t; 4 non-reference
  methods x 200 seeded repeats, 10 with --quick) that contain the true scale, for simulated
  studies of 20 raters x 40 answers, noise 1, ties 0.25 JOD, 200 bootstrap resamples;
  coverage_by_interval and width_by_interval: the same for every interval method on the same
  studies (bootstrap-t, percentile, BCa, jackknife-t); kendall_tau_mean beside it;
  coverage_bootstrap_sd vs coverage_empirical_sd (the mean bootstrap sd of a JOD value against
  its sd over the repeats: equal when the intervals have the right width) and
  coverage_mean_bias_jod (the estimate minus the truth, averaged).
"""
from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path


def run(args) -> dict:
    from .make import load_manifest, make_study
    from .score import load_responses, plot_jod, plot_matrices, report_markdown, score, score_files
    from .simulate import coverage_experiment, parse_prefer, simulate_responses, write_responses
    from .testing import make_results

    quick = bool(getattr(args, "quick", False))
    methods = ("m1", "m2", "m3", "m4", "m5")
    with tempfile.TemporaryDirectory(prefix="cuboidmaps-bench-study-") as tmp:
        tmp = Path(tmp)
        res = make_results(tmp / "res", methods=methods, queries=24, size=16)
        manifest = make_study(res, tmp / "study", per_rater=200, seed=0)
        quality = parse_prefer(">".join(methods), manifest["methods"], gap=0.5)
        write_responses(tmp / "resp", simulate_responses(manifest, quality, 100, noise=1.0, careless=5, seed=0))
        runs = []
        for k in range(1 if quick else 3):
            t = time.perf_counter()
            out = score_files([tmp / "resp"], tmp / "study", tmp / f"out{k}", bootstrap=1000)
            runs.append(time.perf_counter() - t)
        # the parts, timed once
        t0 = time.perf_counter()
        m = load_manifest(tmp / "study")
        valid, rejected = load_responses([tmp / "resp"], m)
        t1 = time.perf_counter()
        r = score(m, valid, rejected=rejected, bootstrap=1000)
        t2 = time.perf_counter()
        plot_matrices(r, tmp / "m.png")
        plot_jod(r, tmp / "j.png")
        report_markdown(r)
        t3 = time.perf_counter()

        cov_study = make_study(res, tmp / "cov", per_rater=40, seed=1)
        t = time.perf_counter()
        cov = coverage_experiment(cov_study, parse_prefer(">".join(methods), cov_study["methods"], gap=0.5),
                                  repeats=10 if quick else 200, raters=20, bootstrap=200, seed=0)
        cov_s = time.perf_counter() - t
    answers = sum(x["answers"] for x in out["raters"])
    return {
        "score_100x200_s": round(statistics.median(runs), 3),
        "runs_s": [round(x, 3) for x in runs],
        "raters": len(out["raters"]), "answers": answers, "excluded_raters": len(out["excluded_raters"]),
        "coverage_95": round(cov["coverage"], 3), "coverage_interval": cov["interval"],
        "coverage_by_interval": {k: round(v, 3) for k, v in cov["coverage_by_interval"].items()},
        "width_by_interval": {k: round(v, 3) for k, v in cov["width_by_interval"].items()},
        "coverage_per_method": cov["per_method"],
        "coverage_repeats": cov["repeats"], "kendall_tau_mean": round(cov["kendall_tau_mean"], 3),
        "coverage_bootstrap_sd": round(cov["bootstrap_sd_mean"], 4), "coverage_empirical_sd": round(cov["empirical_sd"], 4),
        "coverage_mean_bias_jod": round(cov["mean_bias"], 4),
        "coverage_seconds": round(cov_s, 1), "quick": quick,
        "table": [{"part": "load + validate 100 files", "seconds": round(t1 - t0, 3)},
                  {"part": "score (matrix bootstrap 1000, JOD jackknife, 3 groups)", "seconds": round(t2 - t1, 3)},
                  {"part": "figures + report", "seconds": round(t3 - t2, 3)}],
    }
