"""`cuboidmaps study make RESULTS --out STUDY`: a pairwise user-study kit from an evaluation's renders.

A question shows three images, "1 | truth | 2": two methods' renders of the same object at the
same query point on either side of the truth (thesis §4.2.3, Fig. 4.3), and the rater answers
"1 is better", "similar" or "2 is better". The kit is a folder that works from a local disk or
any static host (no server):

    STUDY/manifest.json    every question (sides, images, difficulty, expected answer of catch trials)
    STUDY/manifest.js      the same, as `window.STUDY_MANIFEST = {...}` (file:// pages cannot fetch JSON)
    STUDY/index.html, study.js, study.css   the page (userstudy/page/)
    STUDY/images/          every image a question shows (hard links or copies of RESULTS' PNGs,
                           plus the catch trials' deliberately wrong renders)

Inputs (contract 9): RESULTS/renders.parquet (query_id, home, difficulty, object, method, png,
exr, mask; png relative to RESULTS) and RESULTS/results.json. The truth in the middle is the
method "physical" (the object rendered inside the synthetic room), else "ground-truth" (the
render lit by the true map), or the one named by `truth=`.

Questions: per scene (query_id, object) with the truth and >= 2 methods, one question per method
pair, the pair's sides drawn from the seed. Catch trials per scene: an identical pair (one
method's render on both sides; expected "similar") and the truth against a clearly wrong render
(the truth image inverted and its channels rotated; expected: the side showing the truth).

Per-rater assignment (`rater_questions`): a rater sees `per_rater` questions, `catch_per_rater`
of them catch trials (identical and wrong alternately), the rest drawn round-robin across the
difficulties (Easy and Hard balanced while both last), in an order seeded by the study id and the
rater id. The page (study.js) runs the same algorithm with the same PRNG (FNV-1a 32-bit hash of
"study_id\\nrater_id" seeding mulberry32), so any rater id gets its assignment with no server,
and the scorer recomputes it to check a response.
"""
from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import numpy as np

from cuboidmaps import durable
from cuboidmaps import provenance, schema
from cuboidmaps.errors import CuboidmapsError, Problem, UsageError
from cuboidmaps.schema import read_json, write_json

MANIFEST_FORMAT = "cuboidmaps-study"
RESPONSE_FORMAT = "cuboidmaps-study-response"
FORMAT_VERSION = 1
RENDER_COLUMNS = ("query_id", "home", "difficulty", "object", "method", "png", "exr", "mask")
TRUTH_DEFAULTS = ("physical", "ground-truth")
KINDS = ("pair", "identical", "wrong")
CHOICES = ("left", "similar", "right")
#: A rater fails the catch trials when they miss more than this fraction of those they answered.
MAX_CATCH_MISSED = 0.25
PAGE_FILES = ("index.html", "study.js", "study.css")
PAGE_DIR = Path(__file__).resolve().parent / "page"

_M32 = 0xFFFFFFFF


# ---------------------------------------------------------------- the shared PRNG (study.js mirrors it)
def fnv1a32(text: str) -> int:
    """32-bit FNV-1a of the UTF-8 bytes of `text` (study.js: `fnv1a32`)."""
    h = 0x811C9DC5
    for b in text.encode("utf-8"):
        h = ((h ^ b) * 0x01000193) & _M32
    return h


class Mulberry32:
    """mulberry32: a 32-bit PRNG, written bit for bit as in study.js; `next()` -> float in [0, 1)."""

    def __init__(self, seed: int):
        self.state = seed & _M32

    def next(self) -> float:
        self.state = (self.state + 0x6D2B79F5) & _M32
        a = self.state
        t = ((a ^ (a >> 15)) * (1 | a)) & _M32
        t = ((t + (((t ^ (t >> 7)) * (61 | t)) & _M32)) & _M32) ^ t
        return ((t ^ (t >> 14)) & _M32) / 4294967296.0

    def shuffle(self, items: list) -> list:
        """Fisher-Yates in place (from the end), as study.js `shuffle`."""
        for i in range(len(items) - 1, 0, -1):
            j = int(self.next() * (i + 1))
            items[i], items[j] = items[j], items[i]
        return items


def rater_questions(manifest: dict, rater_id: str) -> list[str]:
    """The question ids rater `rater_id` sees, in order (study.js `raterQuestions` is the same).

    Pools: identical catch trials, wrong catch trials, and the method-pair questions per
    difficulty (manifest["difficulties"] order), each shuffled; catch trials taken alternately
    from the two catch pools up to catch_per_rater, pair questions round-robin across the
    difficulties up to per_rater minus the catch trials taken; then the whole list shuffled."""
    rng = Mulberry32(fnv1a32(f"{manifest['study_id']}\n{rater_id}"))
    qs = manifest["questions"]
    catch_pools = [rng.shuffle([q["id"] for q in qs if q["kind"] == k]) for k in ("identical", "wrong")]
    pair_pools = [rng.shuffle([q["id"] for q in qs if q["kind"] == "pair" and q["difficulty"] == d])
                  for d in manifest["difficulties"]]
    chosen = _round_robin(catch_pools, manifest["catch_per_rater"])
    chosen += _round_robin(pair_pools, manifest["per_rater"] - len(chosen))
    return rng.shuffle(chosen)


def _round_robin(pools: list[list[str]], n: int) -> list[str]:
    out, pos = [], [0] * len(pools)
    while len(out) < n and any(pos[k] < len(p) for k, p in enumerate(pools)):
        for k, p in enumerate(pools):
            if len(out) < n and pos[k] < len(p):
                out.append(p[pos[k]])
                pos[k] += 1
    return out


# ---------------------------------------------------------------- inputs
def load_renders(results_dir: str | os.PathLike):
    """RESULTS/renders.parquet as a DataFrame, checked: the pinned columns, non-empty strings,
    PNG files that exist. Raises CuboidmapsError naming every problem."""
    results_dir = Path(results_dir)
    path = results_dir / "renders.parquet"
    df = schema.read_table(path, RENDER_COLUMNS, "renders",
                           "a RESULTS folder needs renders.parquet (`cuboidmaps evaluate`)")
    problems = []
    for col in ("query_id", "difficulty", "object", "method", "png"):
        bad = [i for i, v in enumerate(df[col]) if not isinstance(v, str) or not v]
        if bad:
            problems.append(Problem(str(path), f"{col}[{bad[0]}]", f"must be a non-empty string ({len(bad)} rows are not)"))
    if problems:
        raise CuboidmapsError.from_problems(problems)
    df = df.assign(difficulty=df["difficulty"].str.lower())
    dup = df.duplicated(["query_id", "object", "method"])
    if dup.any():
        i = int(np.flatnonzero(dup.to_numpy())[0])
        problems.append(Problem(str(path), f"row {i}", "duplicate (query_id, object, method)"))
    for i, png in enumerate(df["png"]):
        if not (results_dir / png).is_file():
            problems.append(Problem(str(path), f"png[{i}]", f"{png!r} does not exist under {results_dir}"))
            if len(problems) > 20:
                break
    diff = df.groupby("query_id")["difficulty"].nunique()
    for q in diff[diff > 1].index:
        problems.append(Problem(str(path), "difficulty", f"query {q!r} has several difficulties"))
    if problems:
        raise CuboidmapsError.from_problems(problems)
    return df


def choose_truth(methods: set[str], truth: str | None, path) -> str:
    if truth is not None:
        if truth not in methods:
            raise UsageError(path, "--truth", f"no renders of method {truth!r}; have {', '.join(sorted(methods))}")
        return truth
    for name in TRUTH_DEFAULTS:
        if name in methods:
            return name
    raise CuboidmapsError(path, "method", f"no truth renders: none of {', '.join(TRUTH_DEFAULTS)} "
                                          f"among {', '.join(sorted(methods))} (name one with --truth)")


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text)[:60]


def _place(src: Path, dst: Path) -> None:
    """dst as a hard link to src where the file system allows, else a copy."""
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def wrong_render(truth_png: Path, out_png: Path) -> None:
    """The catch trials' clearly wrong render: the truth image with its values inverted and its
    colour channels rotated (dark where light, strongly recoloured), deterministic."""
    import cv2

    img = cv2.imread(str(truth_png), cv2.IMREAD_COLOR)
    if img is None:
        raise CuboidmapsError(truth_png, "", "not a readable image")
    wrong = np.ascontiguousarray(255 - img[:, :, [1, 2, 0]])
    with durable.atomic_path(out_png, suffix=".png") as tmp:  # fsynced, renamed; removed on failure
        if not cv2.imwrite(str(tmp), wrong):
            raise CuboidmapsError(out_png, "", "could not write the image")


# ---------------------------------------------------------------- the kit
def _questions_and_images(results_dir: Path, scenes: list, truth: str, images: Path, seed: int) -> list[dict]:
    """The questions of every scene (pairs with seeded sides, then the two catch trials), their
    images placed in `images` (the kit's images/ folder, or its temporary stand-in)."""
    rng = np.random.default_rng(seed)
    questions = []

    def image(k: int, method: str, row: dict) -> str:
        name = f"s{k:04d}-{_slug(method)}.png"
        _place(results_dir / row["png"], images / name)
        return f"images/{name}"

    def question(kind, scene, left, right, truth_img, expected):
        qid, obj, by_method, _ = scene
        t = by_method[truth]
        questions.append({"id": f"q{len(questions):05d}", "kind": kind, "query_id": qid, "object": obj,
                          "home": str(t["home"]), "difficulty": str(t["difficulty"]),
                          "left": left, "truth": truth_img, "right": right, "expected": expected})

    for k, scene in enumerate(scenes):
        qid, obj, by_method, others = scene
        imgs = {m: image(k, m, by_method[m]) for m in [truth, *others]}
        truth_img = {"image": imgs[truth]}
        for a in range(len(others)):
            for b in range(a + 1, len(others)):
                pair = [others[a], others[b]]
                if rng.random() < 0.5:
                    pair.reverse()
                question("pair", scene, {"method": pair[0], "image": imgs[pair[0]]},
                         {"method": pair[1], "image": imgs[pair[1]]}, truth_img, None)
        same = others[int(rng.integers(len(others)))]
        question("identical", scene, {"method": same, "image": imgs[same]},
                 {"method": same, "image": imgs[same]}, truth_img, "similar")
        wrong_name = f"s{k:04d}-catch-wrong.png"
        wrong_render(results_dir / by_method[truth]["png"], images / wrong_name)
        sides = [{"method": truth, "image": imgs[truth]}, {"method": "catch-wrong", "image": f"images/{wrong_name}"}]
        flip = rng.random() < 0.5
        if flip:
            sides.reverse()
        question("wrong", scene, sides[0], sides[1], truth_img, "right" if flip else "left")

    return questions


def make_study(results_dir: str | os.PathLike, out_dir: str | os.PathLike, *, per_rater: int | None = None,
               catch_per_rater: int | None = None, seed: int = 0, truth: str | None = None) -> dict:
    """Build the study kit in `out_dir` (see the module docstring) and return the manifest.

    per_rater: questions per rater, catch trials included (None: every pair question, plus
    catch trials); catch_per_rater: catch trials per rater (None: max(4, a tenth of per_rater)).
    The same inputs and seed give the same manifest bytes."""
    results_dir, out_dir = Path(results_dir), Path(out_dir)
    if per_rater is not None and per_rater < 1:
        raise UsageError(None, "--per-rater", f"must be >= 1, got {per_rater}")
    if catch_per_rater is not None and catch_per_rater < 0:
        raise UsageError(None, "--catch", f"must be >= 0, got {catch_per_rater}")
    df = load_renders(results_dir)
    truth = choose_truth(set(df["method"]), truth, results_dir / "renders.parquet")
    info, probs = read_json(results_dir / "results.json") if (results_dir / "results.json").is_file() else ({}, [])
    if probs:
        raise CuboidmapsError.from_problems(probs)
    info = info if isinstance(info, dict) else {}

    scenes = []
    for (qid, obj), g in df.groupby(["query_id", "object"], sort=True):
        by_method = {m: r for m, r in zip(g["method"], g.to_dict("records"))}
        others = sorted(m for m in by_method if m != truth and m not in TRUTH_DEFAULTS)
        if truth in by_method and len(others) >= 2:
            scenes.append((qid, obj, by_method, others))
    if not scenes:
        raise CuboidmapsError(results_dir / "renders.parquet", "", f"no scene (query_id, object) has the truth "
                              f"({truth}) and at least two methods' renders")
    # results.json lists methods as names or as {"name", "kind"} (the evaluation's order)
    listed = [m.get("name") if isinstance(m, dict) else m
              for m in (info.get("methods") if isinstance(info.get("methods"), list) else [])]
    present = sorted({m for s in scenes for m in s[3]})
    methods = [m for m in listed if m in present] + [m for m in present if m not in listed]
    difficulties = sorted({str(s[2][truth]["difficulty"]) for s in scenes},
                          key=lambda d: (d != "easy", d != "hard", d))

    # images go to a temporary folder beside the kit's and replace it only once every one is
    # written: a failed run leaves an earlier kit in the folder as it was
    images = out_dir / f".images.{os.getpid()}.tmp"
    if images.exists():
        shutil.rmtree(images)
    images.mkdir(parents=True)
    try:
        questions = _questions_and_images(results_dir, scenes, truth, images, seed)
    except BaseException:
        shutil.rmtree(images, ignore_errors=True)
        raise
    n_pair = sum(q["kind"] == "pair" for q in questions)
    n_catch = len(questions) - n_pair
    if catch_per_rater is None:
        catch_per_rater = max(4, (per_rater if per_rater is not None else n_pair) // 10)
    catch_per_rater = min(catch_per_rater, n_catch, per_rater if per_rater is not None else n_catch)
    if per_rater is None:
        per_rater = n_pair + catch_per_rater
    per_rater = min(per_rater, n_pair + catch_per_rater)
    manifest = {
        "format": MANIFEST_FORMAT, "version": FORMAT_VERSION, "seed": seed,
        "truth": truth, "methods": methods, "difficulties": difficulties,
        "per_rater": per_rater, "catch_per_rater": catch_per_rater,
        "catch_rule": {"max_missed_fraction": MAX_CATCH_MISSED,
                       "text": f"a rater fails when they miss more than {MAX_CATCH_MISSED:.0%} of the catch "
                               "trials they answered (identical pair: 'similar'; truth vs wrong render: the "
                               "truth's side), or answered none"},
        "results": {**{k: info[k] for k in ("dataset", "dataset_identity", "dataset_id", "code_version") if k in info},
                    "results_json_digest": provenance.config_digest(info)},
        "code_version": provenance.code_version(),
        "questions": questions,
    }
    # the id covers what a rater sees and answers, not the code that made it
    manifest["study_id"] = provenance.config_digest(
        {k: v for k, v in manifest.items() if k != "code_version"})
    final = out_dir / "images"
    if final.exists():
        shutil.rmtree(final)
    durable.replace(images, final)
    for name in PAGE_FILES:
        durable.write_bytes(out_dir / name, (PAGE_DIR / name).read_bytes())
    write_manifest_js(out_dir, manifest)
    write_json(out_dir / "manifest.json", manifest)
    return manifest


def write_manifest_js(out_dir: Path, manifest: dict) -> None:
    import json

    durable.write_text(out_dir / "manifest.js",
                       "window.STUDY_MANIFEST = " + json.dumps(manifest, indent=1, sort_keys=True) + ";\n")


def load_manifest(study_dir: str | os.PathLike) -> dict:
    """STUDY/manifest.json, checked for the fields the scorer relies on."""
    path = Path(study_dir) / "manifest.json"
    if not path.is_file():
        raise CuboidmapsError(path, "", "missing: not a study folder (make one with `cuboidmaps study make`)")
    m, probs = read_json(path)
    if probs:
        raise CuboidmapsError.from_problems(probs)
    if not isinstance(m, dict) or m.get("format") != MANIFEST_FORMAT or m.get("version") != FORMAT_VERSION:
        raise CuboidmapsError(path, "format", f"not a {MANIFEST_FORMAT} version {FORMAT_VERSION} manifest")
    for key in ("study_id", "methods", "difficulties", "questions", "per_rater", "catch_per_rater"):
        if key not in m:
            raise CuboidmapsError(path, key, "missing")
    return m
