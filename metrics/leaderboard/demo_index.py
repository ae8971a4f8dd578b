"""Demo stage `index` (registered last): ctx.out/index.html, one static page linking every
stage's pictures and tables, grouped by stage, with each stage's headline numbers.

A stage's files are the paths its summary lists under "files" (relative to ctx.out); for stages
that list none (the data side's: synth, label, pair, cuboidmap, envmap), the page finds them:
files named in the summary's values, and the pictures and tables (*.png, *.jpg, *.md, *.csv,
*.html) under the stage's folder (ctx.out/<name> or ctx.out/<name>s) or any folder the summary
names; a folder that is a raw dataset (the synth stage's) gets PNG previews of its panoramas
(ctx.out/index/<stage>/). Pictures show as thumbnails linked to the full image; tables as links.
"""
from __future__ import annotations

import errno
import html
import os
from pathlib import Path

import numpy as np

from cuboidmaps import durable

PICTURES = (".png", ".jpg", ".jpeg")
TABLES = (".md", ".csv", ".html")
#: At most this many found files per stage (a dataset's folder can hold thousands): the page is
#: for people; every file stays on disk.
MAX_FOUND = 48
INDEX = "index.html"
#: Where the index stage writes the panorama previews (ctx.out/index/<stage>/).
PREVIEWS = "index"


def _as_path(v, out: Path) -> Path | None:
    if not isinstance(v, str) or not v or len(v) > 400 or "\n" in v:
        return None
    p = Path(v)
    p = p if p.is_absolute() else out / p
    try:
        p.resolve().relative_to(out.resolve())
    except ValueError:
        return None
    return p if p.exists() else None


def _strings(v):
    if isinstance(v, str):
        yield v
    elif isinstance(v, dict):
        for x in v.values():
            yield from _strings(x)
    elif isinstance(v, (list, tuple)):
        for x in v:
            yield from _strings(x)


def panorama_previews(dataset: Path, out_dir: Path, limit: int = MAX_FOUND) -> list[Path]:
    """PNG previews (256 x 128, tone-mapped with the harness's rule: one white point per image,
    gamma 2.2) of a raw dataset's panoramas, home by home, at most `limit`; an existing preview
    is kept. The dataset stores HDR only (EXR), which a browser cannot show."""
    import cv2

    from cuboidmaps import hdrio, insertion, schema

    made = []
    for hdir in schema.home_dirs(dataset):
        pdir = hdir / schema.PANOS_DIR
        for pano in sorted(p for p in pdir.iterdir() if (p / schema.RGB_EXR).is_file()) if pdir.is_dir() else []:
            if len(made) >= limit:
                return made
            path = out_dir / f"{hdir.name}_{pano.name}.png"
            if not path.is_file():
                rgb = hdrio.read_rgb(pano / schema.RGB_EXR, allow_nonfinite=True)
                rgb = cv2.resize(np.nan_to_num(rgb, nan=0.0, posinf=0.0), (256, 128), interpolation=cv2.INTER_AREA)
                with durable.atomic_path(path, suffix=".png") as tmp:  # fsynced, renamed; removed on failure
                    if not cv2.imwrite(str(tmp), insertion.tone_png(rgb, insertion.white_point(rgb))[..., ::-1]):
                        raise OSError(errno.EIO, "cannot write the PNG (full disk?)", str(path))
            made.append(path)
    return made


def stage_files(name: str, result: dict, out: Path) -> list[str]:
    """Paths (relative to out, POSIX) of a stage's pictures and tables, listed ones first."""
    listed = [f for f in (result.get("files") or []) if isinstance(f, str) and (out / f).is_file()] \
        if isinstance(result, dict) else []
    if listed:
        return listed
    found, folders = [], []
    for s in _strings(result):
        p = _as_path(s, out)
        if p is None:
            continue
        if p.is_file() and p.suffix.lower() in PICTURES + TABLES:
            found.append(p)
        elif p.is_dir():
            folders.append(p)
    folders += [out / name, out / f"{name}s"]
    for d in dict.fromkeys(folders):
        if (d / "dataset.json").is_file():  # a raw dataset (HDR only): previews of its panoramas
            found += panorama_previews(d, out / PREVIEWS / name)
        elif d.is_dir() and d.resolve() != out.resolve():
            found += sorted(p for p in d.rglob("*") if p.is_file() and p.suffix.lower() in PICTURES + TABLES)
    rel = list(dict.fromkeys(Path(os.path.relpath(p, out)).as_posix() for p in found))
    return rel[:MAX_FOUND]


def headline(result, prefix: str = "", depth: int = 0) -> list[tuple[str, str]]:
    """(name, value) of a summary's scalar numbers and flags (two levels deep), for the page."""
    out = []
    if not isinstance(result, dict):
        return out
    for k, v in result.items():
        if k == "files":
            continue
        key = f"{prefix}{k}"
        if isinstance(v, bool) or isinstance(v, int):
            out.append((key, str(v)))
        elif isinstance(v, float):
            out.append((key, f"{v:.4g}"))
        elif isinstance(v, dict) and depth < 1:
            out += headline(v, f"{key}.", depth + 1)
    return out[:24]


def render(results: dict, out: Path, seconds: dict | None = None) -> str:
    e = lambda s: html.escape(str(s), quote=True)  # noqa: E731 - local shorthand
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8"><title>cuboidmaps demo</title>',
             "<style>body{font-family:system-ui,sans-serif;margin:1.5em;color:#222} section{border-top:1px solid #ddd;"
             "padding:.5em 0} img{height:140px;margin:.2em;border:1px solid #ccc} table{border-collapse:collapse}"
             "td{border:1px solid #ddd;padding:.15em .5em} .links li{margin:.1em 0}</style></head><body>",
             "<h1>cuboidmaps demo</h1>",
             '<p>Every stage\'s pictures and tables. The whole run: <a href="summary.json">summary.json</a>, '
             '<a href="summary.md">summary.md</a>.</p>', '<ul class="toc">']
    parts += [f'<li><a href="#stage-{e(n)}">{e(n)}</a></li>' for n in results]
    parts.append("</ul>")
    for name, res in results.items():
        files = stage_files(name, res if isinstance(res, dict) else {}, out)
        sec = f" ({seconds[name]:.1f} s)" if seconds and name in seconds else ""
        parts.append(f'<section id="stage-{e(name)}" data-stage="{e(name)}"><h2>{e(name)}{e(sec)}</h2>')
        nums = headline(res)
        if nums:
            parts.append('<table class="headline">' + "".join(f"<tr><td>{e(k)}</td><td>{e(v)}</td></tr>"
                                                              for k, v in nums) + "</table>")
        pics = [f for f in files if Path(f).suffix.lower() in PICTURES]
        tabs = [f for f in files if Path(f).suffix.lower() not in PICTURES]
        if pics:
            parts.append('<div class="pictures">' + "".join(
                f'<a href="{e(f)}"><img src="{e(f)}" alt="{e(f)}" title="{e(f)}"></a>' for f in pics) + "</div>")
        if tabs:
            parts.append('<ul class="links">' + "".join(f'<li><a href="{e(f)}">{e(f)}</a></li>' for f in tabs) + "</ul>")
        if not files:
            parts.append("<p>(no pictures or tables)</p>")
        parts.append("</section>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def demo_stage(ctx) -> dict:
    """Writes ctx.out/index.html from ctx.results (every stage that ran before this one)."""
    import json

    seconds = {}
    summary_path = ctx.out / "summary.json"
    if summary_path.is_file():
        try:
            seconds = {s["name"]: float(s["seconds"]) for s in json.loads(summary_path.read_text())["stages"]}
        except (ValueError, KeyError, TypeError):
            seconds = {}
    results = {k: v for k, v in ctx.results.items() if k != "index"}
    page = render(results, ctx.out, seconds)
    path = ctx.out / INDEX
    durable.write_text(path, page)
    n = sum(len(stage_files(k, v if isinstance(v, dict) else {}, ctx.out)) for k, v in results.items())
    return {"stages": len(results), "links": n, "files": [INDEX]}
