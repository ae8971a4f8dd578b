"""The leaderboard dict (tables.build) as Markdown: every table with its intervals and
significance marks, the paper's rows beside ours, timing, the paired tests of the headline
metrics, the order of the references."""
from __future__ import annotations

from .tables import PAPER_LABEL, format_value

MARKS = {"best": "**", "tied": "", "worse": "", "incomplete": ""}


def cell_text(c: dict) -> str:
    """'mean [lo, hi]' with the strictness and significance marks of docs/evaluation.md:
    bold = best in the column, '†' = significantly worse than the best (Holm), '(n/N)' = the
    method did not answer every query (not ranked)."""
    if c.get("value") is None:
        return "–"
    s = f"{format_value(c['value'])} [{format_value(c['lo'])}, {format_value(c['hi'])}]"
    mark = c.get("mark")
    if mark == "best":
        s = f"**{s}**"
    elif mark == "worse":
        s += " †"
    elif mark == "incomplete" or not c.get("strict"):
        s += f" ({c.get('answered', c['n'])}/{c['n_total']})"
    return s


def column_title(t: dict, c: dict) -> str:
    """'object-mse ↓ (all)'; ' median' added where the cell is a median."""
    med = " median" if t.get("statistic", {}).get(c["metric"]) == "median" else ""
    return f"{c['metric']}{med} {'↑' if t['higher_is_better'][c['metric']] else '↓'} ({c['difficulty']})"


def _row(cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def render(board: dict) -> str:
    q = board["queries"]
    lines = ["# Leaderboard", "",
             f"Dataset {(board.get('dataset') or {}).get('name', '?')} "
             f"({(board.get('dataset') or {}).get('digest', '?')}), code {board.get('code_version')}; "
             f"{q['all']} queries ({q['Easy']} Easy, {q['Hard']} Hard).", "",
             "Cells: the mean over queries (the median where a metric's protocol reports medians: marked median) "
             f"[{board['statistics']['interval']}, "
             f"{board['statistics']['resamples']} resamples, seed {board['statistics']['seed']}]. "
             "**Bold**: best in the column; †: significantly worse than the best "
             f"({board['statistics']['test']}; {board['statistics']['correction']}; alpha {board['statistics']['alpha']}); "
             "(n/N): answered n of N queries, not ranked (headline figures are strict: every query).", ""]
    for t in board["tables"]:
        lines += [f"## {t['title']}", ""]
        header = ["method"] + [column_title(t, c) for c in t["columns"]]
        lines += [_row(header), _row(["---"] * len(header))]
        for r in t["rows"]:
            lines.append(_row([r["method"]] + [cell_text(r["cells"][c["key"]]) for c in t["columns"]]))
        if t["id"].startswith("render-") and all(m in t["metrics"] for m in board["paper"]["metrics"]):
            for p in board["paper"]["rows"]:
                cells = [format_value(p[c["metric"]]) if c["difficulty"] == "all" and c["metric"] in p else ""
                         for c in t["columns"]]
                lines.append(_row([f"*{p['method']}: paper*"] + cells))
            lines += ["", f"*Paper rows: {PAPER_LABEL}.*"]
        lines.append("")
    lines += ["## Time per query", "", _row(["method", "queries", "predict s / query", "render s / query",
                                            "renders", "renders / s"]), _row(["---"] * 6)]
    for t in board["timing"]:
        lines.append(_row([t["method"], t["queries"], format_value(t["predict_s_per_query"]),
                           format_value(t["render_s_per_query"]), t["renders"], format_value(t["renders_per_s"])]))
    lines.append("")
    if board["reference_order"]:
        lines += ["## Order of the references on object MSE (all queries)", ""]
        for o in board["reference_order"]:
            vals = ", ".join(f"{m} {format_value(v)}" for m, v in o["values"].items())
            verdict = {True: "as expected", False: "NOT the expected order", None: "too few references to compare"}
            lines.append(f"- truth {o['truth']}: {' <= '.join(o['order']) or '(none)'} ({vals}); expected "
                         f"{' <= '.join(o['expected'])}: {verdict[o['expected_holds']]}")
        lines.append("")
    head = [t for t in board["tests"] if t["difficulty"] == "all" and t["metric"] in board["paper"]["metrics"]]
    if head:
        lines += ["## Paired tests (headline metrics, all queries)", "",
                  _row(["truth", "metric", "a", "b", "n", "mean a - b", "p", "p (Holm)", "significant"]),
                  _row(["---"] * 9)]
        for t in head:
            lines.append(_row([t["truth"], t["metric"], t["a"], t["b"], t["n"], format_value(t["mean_diff"]),
                               format_value(t["p"]), format_value(t["p_holm"]),
                               f"yes ({t['better']} better)" if t["significant"] else "no"]))
        lines.append("")
    return "\n".join(lines)
