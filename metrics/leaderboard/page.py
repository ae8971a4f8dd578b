"""The leaderboard dict (tables.build) as one static HTML page: no server, no CDN (CSS and the
sorting script inline; images are the evaluation's own PNGs, linked by relative path).

Every number cell carries its full-precision value in `data-value` (the text shows 4 significant
digits), which the sort uses and which tests compare with leaderboard.json. Clicking a header
sorts its table's body (ascending, then descending); paper rows sit in their own <tbody
class="paper"> and never mix with ours. The gallery shows each query's renders side by side,
truths first.
"""
from __future__ import annotations

import html
import os
from pathlib import Path

from .markdown import column_title
from .tables import format_value

CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f3f3f3;cursor:pointer;user-select:none} td:first-child,th:first-child{text-align:left}
th.sorted-asc::after{content:" ▲"} th.sorted-desc::after{content:" ▼"}
td.best{font-weight:bold;background:#e8f5e9} td.worse::after{content:" †";color:#b71c1c}
td.incomplete{color:#888} tbody.paper td{font-style:italic;color:#555;background:#fafafa}
.ci{color:#666;font-size:.85em} .gallery figure{display:inline-block;margin:.3em;text-align:center}
.gallery img{width:220px;display:block;image-rendering:auto} .gallery .truth figcaption{font-weight:bold}
.query{border-top:1px solid #ddd;padding:.5em 0}
"""

SORT_JS = """
document.querySelectorAll('table.sortable').forEach(function (table) {
  table.querySelectorAll('thead th').forEach(function (th, col) {
    th.addEventListener('click', function () {
      var body = table.tBodies[0];
      var asc = !th.classList.contains('sorted-asc');
      table.querySelectorAll('thead th').forEach(function (h) { h.classList.remove('sorted-asc', 'sorted-desc'); });
      th.classList.add(asc ? 'sorted-asc' : 'sorted-desc');
      var rows = Array.from(body.rows);
      function key(r) {
        var c = r.cells[col];
        var v = c.getAttribute('data-value');
        return v === null ? c.textContent.trim() : (v === '' ? NaN : parseFloat(v));
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (typeof x === 'number' && typeof y === 'number') {
          if (isNaN(x)) return 1; if (isNaN(y)) return -1;  // missing values last either way
          return asc ? x - y : y - x;
        }
        return asc ? String(x).localeCompare(String(y)) : String(y).localeCompare(String(x));
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def _e(s) -> str:
    return html.escape(str(s), quote=True)


def _num_td(v, text=None, cls="") -> str:
    dv = "" if v is None else repr(float(v))
    c = f' class="{cls}"' if cls else ""
    return f'<td data-value="{dv}"{c}>{_e(format_value(v) if text is None else text)}</td>'


def _cell_td(c: dict) -> str:
    if c.get("value") is None:
        return '<td data-value="" class="incomplete">–</td>'
    mark = c.get("mark") or ("incomplete" if not c.get("strict") else "")
    extra = f" ({c.get('answered', c['n'])}/{c['n_total']})" if mark == "incomplete" else ""
    title = (f"{c['statistic']} {c['value']!r}, 95% CI [{c['lo']!r}, {c['hi']!r}], mean {c['mean']!r}, "
             f"median {c['median']!r}, n {c['n']}/{c['n_total']}")
    return (f'<td data-value="{c["value"]!r}" class="{mark}" title="{_e(title)}">{_e(format_value(c["value"]))}'
            f' <span class="ci">[{_e(format_value(c["lo"]))}, {_e(format_value(c["hi"]))}]{_e(extra)}</span></td>')


def _table_html(t: dict, board: dict) -> list[str]:
    out = [f"<h2>{_e(t['title'])}</h2>", f'<table class="sortable" id="{_e(t["id"])}"><thead><tr><th>method</th>']
    out += [f"<th>{_e(column_title(t, c))}</th>" for c in t["columns"]]
    out.append("</tr></thead><tbody>")
    for r in t["rows"]:
        out.append(f'<tr data-method="{_e(r["method"])}"><td>{_e(r["method"])}</td>'
                   + "".join(_cell_td(r["cells"][c["key"]]) for c in t["columns"]) + "</tr>")
    out.append("</tbody>")
    if t["id"].startswith("render-") and all(m in t["metrics"] for m in board["paper"]["metrics"]):
        out.append('<tbody class="paper">')
        for p in board["paper"]["rows"]:
            tds = [_num_td(p[c["metric"]]) if c["difficulty"] == "all" and c["metric"] in p else '<td></td>'
                   for c in t["columns"]]
            out.append(f'<tr data-paper="{_e(p["method"])}"><td>{_e(p["method"])}: paper</td>{"".join(tds)}</tr>')
        out.append("</tbody>")
    out.append("</table>")
    if t["id"].startswith("render-"):
        out.append(f"<p><em>Paper rows: {_e(board['paper']['label'])}.</em></p>")
    return out


def render(board: dict, out_dir: Path, results_dir: Path) -> str:
    """The page's HTML; image paths are made relative from out_dir to results_dir's PNGs."""
    s = board["statistics"]
    q = board["queries"]
    ds = board.get("dataset") or {}
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">', "<title>cuboidmaps leaderboard</title>",
           f"<style>{CSS}</style></head><body>", "<h1>Leaderboard</h1>",
           f"<p>Dataset {_e(ds.get('name', '?'))} ({_e(ds.get('digest', '?'))}), code {_e(board.get('code_version'))}; "
           f"<span id=\"n-queries\">{q['all']}</span> queries ({q['Easy']} Easy, {q['Hard']} Hard).</p>",
           f"<p>Cells: the mean over queries (the median where a metric's protocol reports medians: marked "
           f"median) with its {_e(s['interval'])} ({s['resamples']} resamples, seed {s['seed']}). "
           f"Bold: best in the column; †: significantly worse than the best ({_e(s['test'])}; {_e(s['correction'])}; "
           f"alpha {s['alpha']}); grey (n/N): answered n of N queries, not ranked. Click a header to sort.</p>"]
    for t in board["tables"]:
        out += _table_html(t, board)
    out += ["<h2>Time per query</h2>", '<table class="sortable" id="timing"><thead><tr><th>method</th><th>queries</th>'
            "<th>predict s / query</th><th>render s / query</th><th>renders</th><th>renders / s</th></tr></thead><tbody>"]
    for t in board["timing"]:
        out.append(f'<tr data-method="{_e(t["method"])}"><td>{_e(t["method"])}</td>{_num_td(t["queries"], t["queries"])}'
                   f'{_num_td(t["predict_s_per_query"])}{_num_td(t["render_s_per_query"])}'
                   f'{_num_td(t["renders"], t["renders"])}{_num_td(t["renders_per_s"])}</tr>')
    out.append("</tbody></table>")
    if board["reference_order"]:
        out.append("<h2>Order of the references on object MSE</h2><ul>")
        verdict = {True: "as expected", False: "NOT the expected order", None: "too few references to compare"}
        for o in board["reference_order"]:
            out.append(f"<li>truth {_e(o['truth'])}: {_e(' <= '.join(o['order']) or '(none)')}; expected "
                       f"{_e(' <= '.join(o['expected']))}: {verdict[o['expected_holds']]}</li>")
        out.append("</ul>")
    out += ['<h2>Paired tests</h2>', '<table class="sortable" id="tests"><thead><tr><th>table</th><th>metric</th>'
            "<th>difficulty</th><th>a</th><th>b</th><th>n</th><th>mean a - b</th><th>p</th><th>p (Holm)</th>"
            "<th>significant</th></tr></thead><tbody>"]
    for t in board["tests"]:
        out.append(f"<tr><td>{_e(t['table'])}</td><td>{_e(t['metric'])}</td><td>{_e(t['difficulty'])}</td>"
                   f"<td>{_e(t['a'])}</td><td>{_e(t['b'])}</td>{_num_td(t['n'], t['n'])}{_num_td(t['mean_diff'])}"
                   f"{_num_td(t['p'])}{_num_td(t['p_holm'])}"
                   f"<td>{_e(('yes: ' + t['better'] + ' better') if t['significant'] else 'no')}</td></tr>")
    out.append("</tbody></table>")
    if board["gallery"]:
        out.append('<h2>Renders, query by query (truths first)</h2><div class="gallery">')
        for g in board["gallery"]:
            out.append(f'<div class="query" id="q-{_e(g["query_id"])}-{_e(g["object"])}"><h3>{_e(g["query_id"])} '
                       f'({_e(g["difficulty"])}, {_e(g["home"])}), {_e(g["object"])}</h3>')
            for r in g["renders"]:
                src = os.path.relpath(Path(results_dir) / r["png"], Path(out_dir))
                cls = ' class="truth"' if r["truth"] else ""
                label = {"physical": "truth: physical", "ground-truth": "truth: envmap (ground-truth)"}.get(
                    r["method"], r["method"])
                out.append(f'<figure{cls}><img src="{_e(Path(src).as_posix())}" alt="{_e(r["method"])}">'
                           f"<figcaption>{_e(label)}</figcaption></figure>")
            out.append("</div>")
        out.append("</div>")
    out += [f"<script>{SORT_JS}</script>", "</body></html>"]
    return "\n".join(out) + "\n"

