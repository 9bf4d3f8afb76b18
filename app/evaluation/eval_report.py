"""``DIR/report.html`` of an evaluation: table 6 per variant, convergence per variant with its interval,
per part kind, and every part that did not converge with the stage that failed and the picture.

One self-contained HTML file beside ``summary.json`` (inline SVG, no script, no network); the
pictures are linked relative to ``DIR`` (each run folder's ``captures/`` and ``last_views/``), so
the report stays valid wherever the evaluation folder is moved.
"""

from __future__ import annotations

import os
from html import escape
from pathlib import Path

from app.evaluation.eval_failures import STAGES, failures
from app.evaluation.eval_tables import PAPER_TABLE6, _fmt, runs_of
from app.report.plots import PALETTE, nice_ticks
from app.report.runlog import write_text_atomic

REPORT_HTML = "report.html"
_STYLE = ("body{font-family:sans-serif;margin:1.5em;max-width:1200px}table{border-collapse:collapse;margin:.5em 0}"
          "td,th{border:1px solid #ccc;padding:3px 7px;font-size:13px;text-align:right}th{background:#f3f3f3}"
          "td.l,th.l{text-align:left}img{height:120px;margin-right:4px;border:1px solid #ccc}"
          ".paper{color:#555;font-style:italic}")


def convergence_plot(groups: dict[str, dict], width_px: int = 760) -> str:
    """Bars of the convergence rate per variant, whiskers at the 95 % interval, the paper's 88.54 %
    (with fusion) and 78.21 % (without) as dashed lines."""
    names = list(groups)
    bar_h, top, left = 22, 30, 200
    height = top + bar_h * len(names) + 40
    x0, x1 = left, width_px - 20
    lo = min([0.5] + [g["convergence_ci95"][0] for g in groups.values() if g.get("convergence_ci95")]
             + [g["convergence_rate"] for g in groups.values()])
    lo = max(0.0, min(0.75, lo - 0.05))

    def px(v):
        return x0 + (x1 - x0) * (v - lo) / (1.0 - lo)

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width_px}" height="{height}" font-family="sans-serif" '
           f'font-size="11" role="img"><title>convergence per variant</title>',
           f'<text x="{width_px / 2}" y="15" text-anchor="middle" font-size="13" font-weight="bold">'
           f'Parts converged per variant (95 % interval: bootstrap over runs)</text>']
    for t in nice_ticks(lo, 1.0, 6):
        if lo <= t <= 1.0:
            out.append(f'<line x1="{px(t):.1f}" y1="{top}" x2="{px(t):.1f}" y2="{height - 30}" stroke="#000" '
                       f'stroke-opacity="0.1"/><text x="{px(t):.1f}" y="{height - 16}" text-anchor="middle">'
                       f'{100 * t:.0f} %</text>')
    for i, name in enumerate(names):
        g, y = groups[name], top + i * bar_h
        colour = PALETTE[i % len(PALETTE)]
        out.append(f'<text x="{x0 - 6}" y="{y + 15}" text-anchor="end">{escape(name)}</text>'
                   f'<rect x="{x0}" y="{y + 4}" width="{max(px(g["convergence_rate"]) - x0, 0):.1f}" height="{bar_h - 8}" '
                   f'fill="{colour}" fill-opacity="0.7"><title>{escape(name)}: {100 * g["convergence_rate"]:.1f} %'
                   f'</title></rect>')
        ci = g.get("convergence_ci95")
        if ci:
            out.append(f'<line x1="{px(ci[0]):.1f}" y1="{y + bar_h / 2}" x2="{px(ci[1]):.1f}" y2="{y + bar_h / 2}" '
                       f'stroke="#000" stroke-width="1.5"/>')
    for label, _, conv in PAPER_TABLE6:
        x = px(conv / 100)
        if lo <= conv / 100 <= 1.0:
            out.append(f'<line x1="{x:.1f}" y1="{top}" x2="{x:.1f}" y2="{height - 30}" stroke="#d62728" '
                       f'stroke-dasharray="4 3"><title>paper: {escape(label)} {conv} %</title></line>')
    out.append("</svg>")
    return "".join(out)


def _table6(summary: dict) -> str:
    rows = ["<table><tr><th class=l>Method</th><th>Mean residual error (% of image)</th><th>Converged</th>"
            "<th>95 % CI</th><th>Collisions</th><th>Closest approach (m)</th><th>Median mission (s)</th></tr>"]
    for method, err, conv in PAPER_TABLE6:
        rows.append(f"<tr class=paper><td class=l>Paper (Gazebo, 12 CAD cars): {escape(method)}</td><td>{err:.4f}</td>"
                    f"<td>{conv:.2f} %</td><td>-</td><td>-</td><td>-</td><td>-</td></tr>")
    for name, g in summary["variants"].items():
        ci = g.get("convergence_ci95")
        rows.append(f"<tr><td class=l>Ours: {escape(name)}</td><td>{_fmt(g['residual_error_pct'], '.4f')}</td>"
                    f"<td>{100 * g['convergence_rate']:.2f} % ({g['converged']}/{g['parts']})</td>"
                    f"<td>{f'{100 * ci[0]:.1f}-{100 * ci[1]:.1f}' if ci else '-'}</td><td>{g['collisions']}</td>"
                    f"<td>{_fmt(g['min_clearance_m'], '.2f')}</td><td>{_fmt(g.get('mission_time_s'), '.0f')}</td></tr>")
    return "".join(rows) + "</table>"


def _kinds(summary: dict) -> str:
    kinds = sorted({k for g in summary["variants"].values() for k in g["per_part_kind"]})
    rows = ["<table><tr><th class=l>Variant</th>" + "".join(f"<th>{escape(k)}</th>" for k in kinds) + "</tr>"]
    for name, g in summary["variants"].items():
        cells = []
        for k in kinds:
            v = g["per_part_kind"].get(k)
            cells.append("<td>-</td>" if v is None else
                         f"<td>{v['converged']}/{v['parts']}, |dA| {v['residual_error_pct']:.3f} %</td>")
        rows.append(f"<tr><td class=l>{escape(name)}</td>{''.join(cells)}</tr>")
    return "".join(rows) + "</table>"


def _rel(path: str | None, base: Path) -> str | None:
    return None if path is None else os.path.relpath(path, base)


def _failures(summary: dict, base: Path) -> tuple[str, dict]:
    rows, counts = [], {}
    for name in summary["variants"]:
        for run in runs_of(summary, name):
            for f in failures(run):
                counts.setdefault(name, dict.fromkeys(STAGES, 0))[f["stage"]] += 1
                pics = "".join(f'<img src="{escape(p)}" alt="{escape(f["part"])}">'
                               for p in (_rel(f["image"], base), _rel(f["mask"], base)) if p)
                rows.append(f"<tr><td class=l>{escape(name)}</td><td class=l>{escape(str(run.get('car')))} "
                            f"s{run.get('seed')}</td><td class=l>{escape(f['part'])}</td><td class=l><b>"
                            f"{escape(f['stage'])}</b><br>{escape(f['detail'])}</td><td class=l>{pics or '-'}</td></tr>")
    if not rows:
        return "<p>Every part converged.</p>", counts
    head = ("<table><tr><th class=l>Variant</th><th class=l>Run</th><th class=l>Part</th><th class=l>Stage that failed"
            "</th><th class=l>Last frame and mask</th></tr>")
    return head + "".join(rows) + "</table>", counts


def _stage_counts(counts: dict) -> str:
    if not counts:
        return ""
    rows = ["<table><tr><th class=l>Variant</th>" + "".join(f"<th>{escape(s)}</th>" for s in STAGES) + "</tr>"]
    for name, c in counts.items():
        rows.append(f"<tr><td class=l>{escape(name)}</td>" + "".join(f"<td>{c[s]}</td>" for s in STAGES) + "</tr>")
    return "".join(rows) + "</table>"


def render_eval_report(summary: dict, out_dir: Path) -> str:
    fails, counts = _failures(summary, out_dir)
    crashed = [r for r in summary["runs"] if r.get("error")]
    return "".join([
        f"<!doctype html><html><head><meta charset='utf-8'><title>mavinspect eval</title><style>{_STYLE}</style>"
        f"</head><body><h1>mavinspect eval</h1><p><code>{escape(summary.get('command', ''))}</code><br>",
        f"{escape(str(summary.get('perception')))} perception, {len(summary.get('cars') or [])} cars, seeds "
        f"{escape(' '.join(str(s) for s in summary.get('seeds') or []))}, {len(summary['runs'])} runs "
        f"({summary.get('completed_runs')} completed, {summary.get('crashed_runs', 0)} crashed), "
        f"{_fmt((summary.get('wall_time_s') or 0) / 60, '.1f')} min, finished {escape(str(summary.get('finished_utc')))}"
        "</p>",
        "".join(f"<p><b>note</b>: --ablation {escape(a)}: {escape(w)}</p>"
                for a, w in (summary.get("inert_ablations") or {}).items()),
        "<h2>Table 6: convergence and residual error</h2>", _table6(summary), convergence_plot(summary["variants"]),
        "<h2>Per part kind</h2>", _kinds(summary),
        "<h2>Parts that did not converge</h2>", _stage_counts(counts), fails,
        "" if not crashed else "<h2>Crashed runs</h2>" + "".join(
            f"<p>{escape(str(r.get('car')))} s{r.get('seed')} ({escape(r.get('variant', ''))}): "
            f"<pre>{escape(r['error'])}</pre></p>" for r in crashed),
        "<p>Table 7 (final area per part per flight): <a href='table7.md'>table7.md</a>; every figure: "
        "<a href='summary.json'>summary.json</a>; how: docs/evaluation.md.</p></body></html>\n"])


def write_eval_report(summary: dict, out_dir: str | Path) -> Path:
    out = Path(out_dir)
    write_text_atomic(out / REPORT_HTML, render_eval_report(summary, out))
    return out / REPORT_HTML
