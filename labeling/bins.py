"""Parameter bins for classification (thesis §3.1.2.4, Table 3.1; docs/labels.md).

The thesis's triplet search, for any k: from a discrete set of candidate values, keep the
k-subset whose score, the mean over the training values of the L1 distance to the nearest
chosen candidate, is smallest. Over sorted candidates the chosen values split the sorted
training values into consecutive groups (each value goes to its nearest chosen candidate, the
split between two neighbours is their midpoint), so the search is a 1-D k-medians restricted to
the candidates and dynamic programming solves it exactly in O(k m^2) for m candidates
(`search_k`); `search_k_bruteforce` tries every subset and is kept for tests.

Default candidates are the distinct training values: a 1-D k-medians optimum can always put
its centres on data points (a median of each group), so this finds the best k values overall;
above `MAX_CANDIDATES` distinct values, that many quantiles of the training values are used and
the result is exact over them.

Parameters (PARAMETERS): scalar ones (ambient, light strength, wall and ceiling light size)
are searched as above. The cuboid dimension is a pair (horizontal side, height) in metres:
Table 3.1's (2.5, 2), (4.5, 3), (9, 5) read as "a 2.5 x 2.5 m floor, 2 m high", so that each
size class gives the whole cuboid (w, d, h) the rendering needs (§3.4). It is searched per
component (horizontal on the rooms' widths and depths pooled, height on their heights) and the
i-th smallest of each are paired; a room (w, d, h) is classified by the L1 distance
|w - s| + |d - s| + |h - z| to each pair (s, z).

bins.json (write_bins / load_bins) holds {"format_version": 1, "profile", "k", "parameters":
{name: {"values", "classes", "unit", "score", "n_train", "candidates", "overridden"}},
"provenance"}; `THESIS_BINS` is Table 3.1 as a fixed profile (BIN_PROFILES["thesis"]).
"""
from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from cuboidmaps.errors import CuboidmapsError, Problem
from cuboidmaps.schema import load_with, write_json

BINS_JSON = "bins.json"
BINS_FORMAT_VERSION = 1
#: Above this many distinct training values, candidates are this many quantiles.
MAX_CANDIDATES = 2048
#: Parameter name -> (unit, class names for k = 3).
PARAMETERS: dict[str, tuple[str, tuple[str, ...]]] = {
    "cuboid_dimension": ("m (horizontal side, height)", ("small", "medium", "large")),
    "ambient": ("hdr", ("dark", "intermediate", "bright")),
    "light_strength": ("hdr", ("dark", "intermediate", "bright")),
    "wall_light_size": ("percent of face", ("small", "medium", "large")),
    "ceiling_light_size": ("percent of face", ("small", "medium", "large")),
}
VECTOR_PARAMETERS = ("cuboid_dimension",)


def class_names(name: str, k: int) -> tuple[str, ...]:
    """The classes of a parameter: the thesis's three names for k = 3, else c0 .. c(k-1)."""
    names = PARAMETERS[name][1]
    return names if k == len(names) else tuple(f"c{i}" for i in range(k))


# ---------------------------------------------------------------- the search
def _clean(values, what: str) -> np.ndarray:
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size == 0:
        raise CuboidmapsError(None, what, "no training values")
    if not np.isfinite(x).all():
        i = int(np.argmax(~np.isfinite(x)))
        raise CuboidmapsError(None, what, f"training value {i} is {x[i]}; expected finite numbers")
    return np.sort(x)


def default_candidates(values, max_candidates: int = MAX_CANDIDATES) -> np.ndarray:
    """Distinct training values, or `max_candidates` of their quantiles (data points) when
    there are more: (m,) float64 ascending."""
    x = _clean(values, "values")
    u = np.unique(x)
    if u.size <= max_candidates:
        return u
    q = np.quantile(x, np.linspace(0.0, 1.0, max_candidates), method="inverted_cdf")
    return np.unique(q)


def _candidates(values, candidates, what: str) -> np.ndarray:
    if candidates is None:
        return default_candidates(values)
    c = np.asarray(candidates, dtype=np.float64).ravel()
    if c.size == 0 or not np.isfinite(c).all():
        raise CuboidmapsError(None, f"{what}.candidates", "expected a non-empty set of finite numbers")
    return np.unique(c)


def score(values, chosen) -> float:
    """Mean over `values` of the L1 distance to the nearest of `chosen` (the thesis's score)."""
    x = np.asarray(values, dtype=np.float64).ravel()
    c = np.asarray(chosen, dtype=np.float64).ravel()
    return float(np.abs(x[:, None] - c[None, :]).min(axis=1).mean())


def search_k(values, k: int, candidates=None) -> tuple[np.ndarray, float]:
    """The best k candidates for `values`, exactly, by dynamic programming.

    values: training values (any shape, finite); candidates: (m,) or None for
    default_candidates. Returns (chosen (k,) float64 ascending, score). Ties between subsets of
    equal score go to the one found first (smaller candidate indices at the top level).
    """
    x = _clean(values, "values")
    c = _candidates(x, candidates, "values")
    m, n = c.size, x.size
    if not 1 <= k <= m:
        raise CuboidmapsError(None, "k", f"expected 1 <= k <= {m} (the number of distinct candidates), got {k}")
    pre = np.concatenate([[0.0], np.cumsum(x)])

    def cost(a, i0, i1):
        """Sum over x[i0:i1] of |x - a| (arrays broadcast): a split at the first x >= a."""
        j = np.clip(np.searchsorted(x, a, "left"), i0, i1)
        return a * (j - i0) - (pre[j] - pre[i0]) + (pre[i1] - pre[j]) - a * (i1 - j)

    lo = np.searchsorted(x, c, "left")             # values below candidate j: x[:lo[j]]
    # seg[i, j] (i < j): values in x[lo[i]:lo[j]] to the nearer of c[i], c[j]
    ii, jj = np.triu_indices(m, 1)
    mid = np.searchsorted(x, (c[ii] + c[jj]) / 2.0, "left")
    mid = np.clip(mid, lo[ii], lo[jj])
    seg = np.full((m, m), np.inf)
    seg[ii, jj] = cost(c[ii], lo[ii], mid) + cost(c[jj], mid, lo[jj])
    g = cost(c, 0, lo)                              # one candidate: everything below goes to it
    back = []
    for _ in range(k - 1):
        tot = g[:, None] + seg                      # previous chosen i, next chosen j
        arg = np.argmin(tot, axis=0)
        g = tot[arg, np.arange(m)]
        back.append(arg)
    final = g + cost(c, lo, n)                      # everything from c[j] up goes to the last
    j = int(np.argmin(final))
    best = float(final[j])
    idx = [j]
    for arg in reversed(back):
        j = int(arg[j])
        idx.append(j)
    chosen = c[np.array(idx[::-1])]
    return chosen, best / n


def search_k_bruteforce(values, k: int, candidates=None) -> tuple[np.ndarray, float]:
    """Every k-subset of the candidates, scored directly (the thesis's text; for tests)."""
    x = _clean(values, "values")
    c = _candidates(x, candidates, "values")
    if not 1 <= k <= c.size:
        raise CuboidmapsError(None, "k", f"expected 1 <= k <= {c.size}, got {k}")
    d = np.abs(c[:, None] - x[None, :])
    best, best_s = None, math.inf
    for sub in itertools.combinations(range(c.size), k):
        s = float(d[list(sub)].min(axis=0).mean())
        if s < best_s:
            best, best_s = sub, s
    return c[list(best)], best_s


# ---------------------------------------------------------------- bins and classification
@dataclass(frozen=True)
class ParameterBins:
    """The k bin values of one parameter.

    values: k floats ascending, or for cuboid_dimension k pairs (horizontal side m, height m);
    classes: k names; unit; score (mean L1 on the training values, None for a fixed profile);
    n_train and candidates (counts, None for a fixed profile); overridden: indices of values
    set by hand rather than by the search (the thesis picked two by eye).
    """

    name: str
    values: tuple
    classes: tuple[str, ...]
    unit: str
    score: float | None = None
    n_train: int | None = None
    candidates: int | None = None
    overridden: tuple[int, ...] = ()

    @property
    def k(self) -> int:
        return len(self.values)

    def classify(self, value) -> int | None:
        """Index of the nearest bin value (ties: the lower bin); None for None or NaN (an
        undefined label, e.g. the ambient of a face with no pixels). cuboid_dimension takes
        (w, d, h) metres."""
        if value is None:
            return None
        if self.name in VECTOR_PARAMETERS:
            v = np.asarray(value, dtype=np.float64).ravel()
            if v.shape != (3,):
                raise CuboidmapsError(None, self.name, f"expected (width, depth, height) metres, got {value!r}")
            if not np.isfinite(v).all():
                return None
            b = np.asarray(self.values, dtype=np.float64)
            dist = np.abs(v[0] - b[:, 0]) + np.abs(v[1] - b[:, 0]) + np.abs(v[2] - b[:, 1])
            return int(np.argmin(dist))
        v = float(value)
        if math.isnan(v):
            return None
        b = np.asarray(self.values, dtype=np.float64)
        return int(np.argmin(np.abs(v - b)))

    def class_name(self, value) -> str | None:
        i = self.classify(value)
        return None if i is None else self.classes[i]

    def to_json(self) -> dict:
        vals = [list(map(float, v)) for v in self.values] if self.name in VECTOR_PARAMETERS \
            else [float(v) for v in self.values]
        return {"values": vals, "classes": list(self.classes), "unit": self.unit, "score": self.score,
                "n_train": self.n_train, "candidates": self.candidates, "overridden": list(self.overridden)}


@dataclass(frozen=True)
class BinSet:
    """Bins of every parameter: profile ("thesis" or "search"), k, {name: ParameterBins},
    provenance (free-form: training homes, seed, notes)."""

    profile: str
    k: int
    parameters: dict
    provenance: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> ParameterBins:
        return self.parameters[name]

    def to_json(self) -> dict:
        return {"format_version": BINS_FORMAT_VERSION, "profile": self.profile, "k": self.k,
                "parameters": {n: p.to_json() for n, p in sorted(self.parameters.items())},
                "provenance": self.provenance}


def _fixed(name, values, overridden=()) -> ParameterBins:
    return ParameterBins(name=name, values=tuple(values), classes=class_names(name, len(values)),
                         unit=PARAMETERS[name][0], overridden=tuple(overridden))


#: Table 3.1 as a fixed profile. Overridden: the thesis says it picked "the largest light
#: strength and medium light size" by eye; which light size is not said, so both are marked.
THESIS_BINS = BinSet(profile="thesis", k=3, parameters={
    "cuboid_dimension": _fixed("cuboid_dimension", ((2.5, 2.0), (4.5, 3.0), (9.0, 5.0))),
    "ambient": _fixed("ambient", (250.0, 1250.0, 3500.0)),
    "light_strength": _fixed("light_strength", (14000.0, 22000.0, 42500.0), overridden=(2,)),
    "wall_light_size": _fixed("wall_light_size", (5.0, 50.0, 92.5), overridden=(1,)),
    "ceiling_light_size": _fixed("ceiling_light_size", (2.5, 17.5, 50.0), overridden=(1,)),
}, provenance={"source": "thesis Table 3.1 (§3.1.2.4)",
               "note": "cuboid_dimension pairs read as (horizontal side, height) metres; the table row "
                       "is OCR-damaged"})
BIN_PROFILES = {"thesis": THESIS_BINS}


def search_parameter(name: str, values, k: int = 3, candidates=None) -> ParameterBins:
    """Search one parameter's bins. Scalars: values (n,). cuboid_dimension: values (n, 3) of
    (width, depth, height) metres, searched per component and paired (module docstring);
    candidates then is None or a pair (horizontal candidates, height candidates)."""
    if name not in PARAMETERS:
        raise CuboidmapsError(None, "parameter", f"unknown parameter {name!r}; expected one of "
                                                 f"{', '.join(PARAMETERS)}")
    if name in VECTOR_PARAMETERS:
        v = np.asarray(values, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise CuboidmapsError(None, name, f"expected (n, 3) rows of (width, depth, height) metres, "
                                              f"got shape {v.shape}")
        ch, cz = (None, None) if candidates is None else candidates
        horiz = v[:, :2].ravel()
        sh, _ = search_k(horiz, k, ch)
        sz, _ = search_k(v[:, 2], k, cz)
        pairs = tuple((float(a), float(b)) for a, b in zip(np.sort(sh), np.sort(sz)))
        pb = ParameterBins(name=name, values=pairs, classes=class_names(name, k), unit=PARAMETERS[name][0],
                           n_train=int(v.shape[0]),
                           candidates=int(_candidates(horiz, ch, name).size + _candidates(v[:, 2], cz, name).size))
        dist = [min(abs(w - s) + abs(d - s) + abs(h - z) for s, z in pairs) for w, d, h in v]
        return replace(pb, score=float(np.mean(dist)))
    chosen, sc = search_k(values, k, candidates)
    x = np.asarray(values, dtype=np.float64).ravel()
    return ParameterBins(name=name, values=tuple(float(c) for c in chosen), classes=class_names(name, k),
                         unit=PARAMETERS[name][0], score=sc, n_train=int(x.size),
                         candidates=int(_candidates(x, candidates, name).size))


def search_bins(train: dict, k: int = 3, candidates: dict | None = None, provenance: dict | None = None) -> BinSet:
    """Bins for every parameter in `train` ({name: training values}); `candidates` per name
    (optional). Parameters with no training values are left out (e.g. no lit ceilings)."""
    params = {}
    for name, values in train.items():
        if values is None or np.asarray(values).size == 0:
            continue
        params[name] = search_parameter(name, values, k, (candidates or {}).get(name))
    return BinSet(profile="search", k=k, parameters=params, provenance=dict(provenance or {}))


# ---------------------------------------------------------------- bins.json
def write_bins(path: str | os.PathLike, bins: BinSet) -> Path:
    """Write bins.json atomically (same value, same bytes)."""
    return write_json(path, bins.to_json())


def parse_bins(v: Any, path: str) -> tuple[BinSet | None, list[Problem]]:
    """bins.json -> (BinSet, []) or (None, problems naming the field)."""
    probs: list[Problem] = []

    def bad(f, m):
        probs.append(Problem(path, f, m))

    if not isinstance(v, dict):
        return None, [Problem(path, "", "expected a JSON object")]
    if v.get("format_version") != BINS_FORMAT_VERSION:
        bad("format_version", f"expected {BINS_FORMAT_VERSION}, got {v.get('format_version')!r}")
    prof = v.get("profile")
    if not isinstance(prof, str) or not prof:
        bad("profile", f"expected a non-empty string, got {prof!r}")
    k = v.get("k")
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        bad("k", f"expected an integer >= 1, got {k!r}")
        k = None
    params_v = v.get("parameters")
    params = {}
    if not isinstance(params_v, dict):
        bad("parameters", "expected an object {parameter: bins}")
        params_v = {}
    for name, pv in params_v.items():
        f = f"parameters.{name}"
        if name not in PARAMETERS:
            bad(f, f"unknown parameter; expected one of {', '.join(PARAMETERS)}")
            continue
        if not isinstance(pv, dict):
            bad(f, "expected an object")
            continue
        vals = pv.get("values")
        vec = name in VECTOR_PARAMETERS

        def num(x):
            return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

        ok = isinstance(vals, list) and len(vals) >= 1 and all(
            (isinstance(e, list) and len(e) == 2 and all(num(c) for c in e)) if vec else num(e) for e in vals)
        if not ok:
            bad(f"{f}.values", "expected a list of pairs [horizontal m, height m]" if vec
                else "expected a list of finite numbers")
            continue
        if k is not None and len(vals) != k:
            bad(f"{f}.values", f"expected k = {k} values, got {len(vals)}")
            continue
        keyv = [e[0] for e in vals] if vec else vals
        if any(b < a for a, b in zip(keyv, keyv[1:])):
            bad(f"{f}.values", "expected ascending values")
            continue
        classes = pv.get("classes")
        if not isinstance(classes, list) or len(classes) != len(vals) or not all(isinstance(c, str) for c in classes):
            bad(f"{f}.classes", f"expected {len(vals)} class names")
            continue
        over = pv.get("overridden", [])
        if not isinstance(over, list) or not all(isinstance(i, int) and 0 <= i < len(vals) for i in over):
            bad(f"{f}.overridden", "expected a list of value indices")
            continue
        opt = {}
        for key, kind in (("score", float), ("n_train", int), ("candidates", int)):
            x = pv.get(key)
            if x is not None and (isinstance(x, bool) or not isinstance(x, (int, float)) or
                                  (kind is int and not isinstance(x, int)) or not math.isfinite(x)):
                bad(f"{f}.{key}", f"expected a number or null, got {x!r}")
                x = None
            opt[key] = x
        unit = pv.get("unit", PARAMETERS[name][0])
        params[name] = ParameterBins(
            name=name, values=tuple(tuple(float(c) for c in e) for e in vals) if vec else tuple(float(e) for e in vals),
            classes=tuple(classes), unit=str(unit), score=None if opt["score"] is None else float(opt["score"]),
            n_train=opt["n_train"], candidates=opt["candidates"], overridden=tuple(over))
    prov = v.get("provenance", {})
    if not isinstance(prov, dict):
        bad("provenance", "expected an object")
        prov = {}
    if probs:
        return None, probs
    return BinSet(profile=prof, k=k, parameters=params, provenance=prov), []


def load_bins(path: str | os.PathLike) -> BinSet:
    """Read and check bins.json; CuboidmapsError with every problem (file, field, expectation)."""
    return load_with(path, parse_bins)


def get_bins_profile(name: str) -> BinSet:
    if name not in BIN_PROFILES:
        raise CuboidmapsError(None, "bins profile", f"unknown bins profile {name!r}; expected one of "
                                                    f"{', '.join(sorted(BIN_PROFILES))}")
    return BIN_PROFILES[name]
