"""`cuboidmaps study make | simulate | score`: the pairwise user study (docs/userstudy.md)."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("study", help="pairwise user study: make the kit, simulate raters, score responses",
                       description="A pairwise user study (thesis §4.2.3): `make` a static study kit from an "
                                   "evaluation's renders, `simulate` raters of known preferences, `score` "
                                   "response files (docs/userstudy.md).")
    ss = p.add_subparsers(dest="study_command", required=True, metavar="{make,simulate,score}")

    m = ss.add_parser("make", help="study kit (manifest, page, images) from RESULTS/renders.parquet")
    m.add_argument("results", help="RESULTS folder (renders.parquet, results.json)")
    m.add_argument("--out", required=True, help="STUDY folder to write")
    m.add_argument("--per-rater", type=int, default=None, help="questions per rater, catch trials included (default: all)")
    m.add_argument("--catch", type=int, default=None, help="catch trials per rater (default: max(4, per-rater / 10))")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--truth", default=None, help="method shown as the truth (default: physical, else ground-truth)")
    m.add_argument("--json", action="store_true", help="print a JSON summary")
    m.set_defaults(func=main_make)

    s = ss.add_parser("simulate", help="simulated raters of known preferences (response files)")
    s.add_argument("study", help="STUDY folder (made by `study make`)")
    s.add_argument("--raters", type=int, required=True)
    s.add_argument("--prefer", required=True, help="true order, best first, e.g. 'cuboid>ni-pp>lighthouse'")
    s.add_argument("--gap", type=float, default=1.0, help="true JOD between neighbours in --prefer (default 1)")
    s.add_argument("--noise", type=float, default=1.0, help="perceptual noise; 1 = the JOD model (default 1)")
    s.add_argument("--tie", type=float, default=0.25, help="|difference| (JOD) answered 'similar' (default 0.25)")
    s.add_argument("--lapse", type=float, default=0.02, help="chance of missing a catch trial (default 0.02)")
    s.add_argument("--careless", type=int, default=0, help="how many raters answer at random (default 0)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True, help="folder for the response files")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=main_simulate)

    c = ss.add_parser("score", help="validate and score response files")
    c.add_argument("responses", nargs="+", help="response JSON files or folders of them")
    c.add_argument("--study", required=True, help="STUDY folder whose manifest the responses answer")
    c.add_argument("--out", required=True, help="folder for score.json, report.md, matrices.png, jod.png")
    c.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples over raters (default 1000)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--reference", default=None, help="method fixed at 0 JOD (default: the first)")
    c.add_argument("--keep-flagged", action="store_true", help="score raters who failed the catch trials too")
    c.add_argument("--json", action="store_true", help="print methods, jod, excluded_raters, matrix as JSON")
    c.set_defaults(func=main_score)


def main_make(args) -> int:
    from .make import make_study

    m = make_study(args.results, args.out, per_rater=args.per_rater, catch_per_rater=args.catch,
                   seed=args.seed, truth=args.truth)
    kinds = {k: sum(q["kind"] == k for q in m["questions"]) for k in ("pair", "identical", "wrong")}
    summary = {"study": str(args.out), "study_id": m["study_id"], "methods": m["methods"], "truth": m["truth"],
               "questions": kinds, "per_rater": m["per_rater"], "catch_per_rater": m["catch_per_rater"],
               "page": str(Path(args.out) / "index.html")}
    print(json.dumps(summary, indent=1) if args.json else
          f"study {m['study_id']}: {kinds['pair']} pair questions + {kinds['identical'] + kinds['wrong']} catch trials, "
          f"{m['per_rater']} per rater; open {summary['page']}?rater=YOUR_ID")
    return 0


def main_simulate(args) -> int:
    from .make import load_manifest
    from .simulate import parse_prefer, simulate_responses, write_responses

    manifest = load_manifest(args.study)
    quality = parse_prefer(args.prefer, manifest["methods"], gap=args.gap)
    responses = simulate_responses(manifest, quality, args.raters, noise=args.noise, tie=args.tie,
                                   lapse=args.lapse, careless=args.careless, seed=args.seed)
    paths = write_responses(args.out, responses)
    summary = {"out": str(args.out), "files": len(paths), "quality": quality}
    print(json.dumps(summary, indent=1) if args.json else f"{len(paths)} response files in {args.out}")
    return 0


def main_score(args) -> int:
    from .score import dumps, score_files, summary_json

    res = score_files(args.responses, args.study, args.out, bootstrap=args.bootstrap, seed=args.seed,
                      reference=args.reference, keep_flagged=args.keep_flagged)
    for r in res["rejected"]:
        print(f"cuboidmaps study score: rejected {r['path']}: {'; '.join(r['reasons'])}", file=sys.stderr)
    if args.json:
        print(dumps(summary_json(res)))
    else:
        print(f"{res['raters_scored']} raters scored, {len(res['excluded_raters'])} excluded, "
              f"{len(res['rejected'])} files rejected; report {Path(args.out) / 'report.md'}")
        for m, (v, lo, hi) in res["jod"].items():
            print(f"  {m:>20s}  {v:+.2f} JOD  [{lo:+.2f}, {hi:+.2f}]")
    return 0

