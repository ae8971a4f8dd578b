"""Statistics of the leaderboard: bootstrap intervals of a mean over queries, paired tests
between methods on the same queries, Holm's step-down correction.

Choices (docs/evaluation.md): the unit of resampling is the query (objects of one query are not
independent draws, so a query's value is first averaged over its objects); intervals are
percentile intervals of the mean from a seeded bootstrap (2000 resamples, numpy's PCG64), so the
same records give the same bytes; differences between two methods are tested with the Wilcoxon
signed-rank test on their per-query values over the queries both answered (scipy, two-sided,
zero differences dropped as Wilcoxon's original test does), and the p-values of one family
(every pair of methods for one truth, metric and difficulty) are Holm-corrected.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RESAMPLES = 2000
LEVEL = 0.95
ALPHA = 0.05


STATISTICS = ("mean", "median")


@dataclass(frozen=True)
class Interval:
    """`value`: the statistic ("mean" or "median") of the values; [lo, hi]: its bootstrap
    percentile interval at `level`; mean and median of the values; n values."""
    value: float
    lo: float
    hi: float
    mean: float
    median: float
    n: int
    statistic: str = "mean"

    def to_json(self) -> dict:
        return {"value": self.value, "lo": self.lo, "hi": self.hi, "mean": self.mean, "median": self.median,
                "n": self.n, "statistic": self.statistic}


def bootstrap(values, *, statistic: str = "mean", seed: int = 0, resamples: int = RESAMPLES,
              level: float = LEVEL) -> Interval:
    """Percentile bootstrap interval of the mean (or median) of `values` ((n,) float, n >= 1).

    Resamples n values with replacement `resamples` times with numpy.random.default_rng(seed);
    the interval is the (1 - level) / 2 and (1 + level) / 2 quantiles of the resampled
    statistics (numpy's default linear interpolation). One value gives a zero-width interval."""
    if statistic not in STATISTICS:
        raise ValueError(f"bootstrap: statistic must be one of {STATISTICS}, got {statistic!r}")
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        raise ValueError("bootstrap: no values")
    if not np.isfinite(v).all():
        raise ValueError("bootstrap: values must be finite")
    f = np.mean if statistic == "mean" else np.median
    value = float(f(v))
    if v.size == 1:
        lo = hi = value
    else:
        rng = np.random.default_rng(seed)
        idx = rng.integers(0, v.size, size=(resamples, v.size))
        stats = f(v[idx], axis=1)
        lo, hi = (float(q) for q in np.quantile(stats, [(1 - level) / 2, (1 + level) / 2]))
    return Interval(value, lo, hi, float(v.mean()), float(np.median(v)), int(v.size), statistic)


def bootstrap_mean(values, **kw) -> Interval:
    """bootstrap(values, statistic="mean", ...)."""
    return bootstrap(values, statistic="mean", **kw)


def holm(pvalues) -> list[float]:
    """Holm's step-down adjusted p-values, in the input order: sort ascending, multiply the k-th
    smallest (k from 0) by (m - k), take the running maximum, cap at 1. NaN stays NaN and does
    not count towards m."""
    p = [float(x) for x in pvalues]
    valid = [i for i, x in enumerate(p) if not math.isnan(x)]
    m = len(valid)
    out = [math.nan] * len(p)
    running = 0.0
    for k, i in enumerate(sorted(valid, key=lambda i: (p[i], i))):
        running = max(running, min(1.0, (m - k) * p[i]))
        out[i] = running
    return out


def wilcoxon_p(a, b) -> tuple[float, float, int]:
    """(statistic, two-sided p, n non-zero differences) of the Wilcoxon signed-rank test of
    paired values a, b ((n,) each). All differences zero: (0, 1, 0) (no evidence of a
    difference)."""
    from scipy.stats import wilcoxon

    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    nz = int(np.count_nonzero(d))
    if nz == 0:
        return 0.0, 1.0, 0
    res = wilcoxon(d, zero_method="wilcox", alternative="two-sided")
    return float(res.statistic), float(res.pvalue), nz


def paired_tests(per_query: dict[str, dict[str, float]], *, higher_is_better: bool, alpha: float = ALPHA) -> list[dict]:
    """Every pair of methods on the queries both answered.

    per_query: method -> {query_id: value}. Returns one dict per unordered pair (a < b by name):
    a, b, n (shared queries), n_nonzero, mean_diff (mean of a - b), statistic, p, p_holm,
    significant (p_holm < alpha), better (the method with the better mean when significant,
    else None). Holm runs over the pairs of this call (one family)."""
    methods = sorted(per_query)
    rows = []
    for i, a in enumerate(methods):
        for b in methods[i + 1:]:
            shared = sorted(set(per_query[a]) & set(per_query[b]))
            if not shared:
                rows.append({"a": a, "b": b, "n": 0, "n_nonzero": 0, "mean_diff": None, "statistic": None,
                             "p": math.nan})
                continue
            va = np.array([per_query[a][q] for q in shared])
            vb = np.array([per_query[b][q] for q in shared])
            stat, p, nz = wilcoxon_p(va, vb)
            rows.append({"a": a, "b": b, "n": len(shared), "n_nonzero": nz, "mean_diff": float((va - vb).mean()),
                         "statistic": stat, "p": p})
    for r, ph in zip(rows, holm([r["p"] for r in rows])):
        r["p_holm"] = None if math.isnan(ph) else ph
        if math.isnan(r["p"]):
            r["p"] = None
        r["significant"] = r["p_holm"] is not None and r["p_holm"] < alpha
        if r["significant"]:
            a_better = (r["mean_diff"] > 0) == higher_is_better
            r["better"] = r["a"] if a_better else r["b"]
        else:
            r["better"] = None
    return rows
