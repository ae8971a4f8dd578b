"""Demo stage `study`: the user-study kit from the demo's evaluation, and a score of simulated raters.

Reads the evaluation's RESULTS folder (ctx.out / the evaluate stage's "results", default
ctx.out/evaluate: the folder the leaderboard stage reads too) and writes under ctx.out/study:

    kit/        the study kit (`cuboidmaps study make`): open kit/index.html?rater=ID
    responses/  simulated raters (`cuboidmaps study simulate`): 20 raters, 2 of them careless;
                their true preference is the leaderboard's order by mean object MSE (lower
                first), 0.5 JOD apart, so the score can be read against a known answer
    score/      `cuboidmaps study score`: report.md, matrices.png (Fig. 4.3 style), jod.png

Without RESULTS (no evaluate stage ran) the stage reports itself skipped and writes nothing.
Rerunning gives the same bytes (everything is seeded by ctx.seed).
"""
from __future__ import annotations

from pathlib import Path

RATERS = 20
CARELESS = 2
PER_RATER = 40
GAP_JOD = 0.5
BOOTSTRAP = 1000


def _preference(results: Path, methods: list[str]) -> list[str]:
    """Methods ordered best first by mean object-MSE over the records (the evaluation's
    headline metric; lower is better); methods without it keep their study order after."""
    import pandas as pd

    rec = results / "records.parquet"
    mean = {}
    if rec.is_file():
        df = pd.read_parquet(rec, columns=["method", "metric", "value"])
        df = df[(df["metric"] == "object-mse") & df["method"].isin(methods)]
        mean = df.groupby("method")["value"].mean().dropna().to_dict()
    ranked = sorted((m for m in methods if m in mean), key=lambda m: (mean[m], m))
    return ranked + [m for m in methods if m not in mean]


def run(ctx) -> dict:
    from .make import make_study
    from .score import score_files
    from .simulate import simulate_responses, write_responses

    results = Path(ctx.out) / str((ctx.results.get("evaluate") or {}).get("results", "evaluate"))
    if not (results / "renders.parquet").is_file():
        return {"skipped": f"no evaluation renders at {results.relative_to(ctx.out)}/renders.parquet "
                           "(the evaluate stage did not run)", "files": []}
    out = Path(ctx.out) / "study"
    manifest = make_study(results, out / "kit", per_rater=PER_RATER, seed=ctx.seed)
    order = _preference(results, manifest["methods"])
    quality = {m: -GAP_JOD * k for k, m in enumerate(order)}
    responses = simulate_responses(manifest, quality, RATERS, noise=1.0, careless=CARELESS, seed=ctx.seed)
    for old in (out / "responses").glob("response-*.json") if (out / "responses").is_dir() else ():
        old.unlink()  # responses of an earlier kit would be rejected as foreign
    write_responses(out / "responses", responses)
    res = score_files([out / "responses"], out / "kit", out / "score", bootstrap=BOOTSTRAP, seed=ctx.seed)
    return {"study_id": manifest["study_id"], "methods": manifest["methods"],
            "questions": len(manifest["questions"]), "per_rater": manifest["per_rater"],
            "simulated_preference": order, "raters": RATERS, "excluded_raters": res["excluded_raters"],
            "jod": {m: [round(v, 3) for v in x] for m, x in res["jod"].items()},
            "agreement": res["agreement"]["all"],
            "files": ["study/kit/index.html", "study/score/report.md", "study/score/matrices.png",
                      "study/score/jod.png"]}
