"""The evaluation's tables: the console table per car and part, and the paper's tables 6 and 7.

``table6_markdown``: the paper's table 6 (Gazebo, 12 cars x 8 parts: mean residual error and
convergence rate, without and with Bayesian fusion) beside ours, one row per variant, with the
95 % interval and the safety figures. ``table7_markdown``: the paper's table 7 layout (one row per
flight, the final true area A of each of the eight parts in percent of the image, '-' where the
part did not converge, then the mean and the desired area), with the paper's field means beside.
"""

from __future__ import annotations

import numpy as np

# The paper's table 6 (sec. 8.5.1; residual error in % of the image, convergence in %).
PAPER_TABLE6 = (("Without Bayesian fusion", 0.4250, 78.21), ("With Bayesian fusion", 0.2625, 88.54))
# The paper's table 7 column order and its "Mean area" row (16 field flights, 113 of 128 parts).
TABLE7_PARTS = (("RB-wheel", "wheel_rb"), ("RF-wheel", "wheel_rf"), ("R-mirror", "mirror_r"),
                ("R-head", "headlight_r"), ("L-head", "headlight_l"), ("L-mirror", "mirror_l"),
                ("LF-wheel", "wheel_lf"), ("LB-wheel", "wheel_lb"))
PAPER_TABLE7_MEAN = (9.2, 9.2, 1.2, 2.6, 2.5, 1.1, 8.1, 8.9)
PAPER_TABLE7_CONVERGED = (113, 128)


def runs_of(summary: dict, variant: str) -> list[dict]:
    """The runs of one variant (a run without a variant is nominal's)."""
    return [r for r in summary["runs"] if r.get("variant", "nominal") == variant]


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def format_table(summary: dict) -> str:
    """Per car and part: converged, A vs A*, centroid offset; then totals (tables 6-7) per variant."""
    runs = summary["runs"]
    w = max([12] + [len(str(r.get("car", "?"))) for r in runs])  # random-1000-03-hatchback
    lines = [f"{'car':{w}s} {'part':12s} {'conv':>4s} {'A %':>7s} {'A* %':>5s} {'|dA| %':>7s} {'offset':>7s}",
             "-" * (w + 48)]
    several = len(summary.get("variants") or {}) > 1
    for r in runs:
        car = str(r.get("car", "?"))
        if several:
            lines.append(f"[{r.get('variant', 'nominal')}]")
        for p in r.get("parts", []):
            lines.append(f"{car:{w}s} {p['name']:12s} {'yes' if p['converged'] else 'NO':>4s} "
                         f"{p['area_pct']:7.3f} {p['area_target_pct']:5.1f} "
                         f"{abs(p['area_pct'] - p['area_target_pct']):7.3f} {_fmt(p.get('centroid_offset'), '7.3f')}")
        lines.append(f"{car:{w}s} -> {r['outcome']}, {r.get('collisions', 0)} collisions, "
                     f"min clearance {_fmt(r.get('min_clearance_m'), '.2f')} m, "
                     f"{_fmt(r.get('mission_time_s'), '.0f')} s")
    lines.append("-" * (w + 48))
    groups = summary.get("variants") or {"nominal": summary}
    for name, g in groups.items():
        n_runs = len(runs_of(summary, name)) if summary.get("variants") else len(runs)
        if several:
            lines.append(f"== {name}")
        for kind, k in sorted(g["per_part_kind"].items()):
            lines.append(f"{kind:12s} {k['converged']}/{k['parts']} converged, mean |A - A*| "
                         f"{k['residual_error_pct']:.3f} % of the image")
        ci = g.get("convergence_ci95")
        ci_text = f" [95 % CI {100 * ci[0]:.1f}-{100 * ci[1]:.1f}]" if ci else ""
        lines.append(f"TOTAL: convergence {100 * g['convergence_rate']:.2f} % ({g['converged']}/"
                     f"{g['parts']}){ci_text}, residual error {_fmt(g['residual_error_pct'], '.4f')} % of the "
                     f"image, collisions {g['collisions']}, min clearance "
                     f"{_fmt(g['min_clearance_m'], '.2f')} m, completed runs {g['completed_runs']}/"
                     f"{n_runs}, median mission {_fmt(g.get('mission_time_s'), '.0f')} s")
    if summary.get("perception") == "cnn":
        c = summary.get("cnn") or {}
        lines.append(f"perception: cnn, fusion {c.get('fusion', 'as configured')}, modelled worker latency "
                     f"{1e3 * c.get('latency_s', 0):.0f} ms per frame")
        return "\n".join(lines)
    noise = {k: v for k, v in (summary.get("oracle_noise") or {}).items() if v}
    lines.append("oracle noise: " + (", ".join(f"{k} {v:g}" for k, v in noise.items()) if noise else "none"))
    return "\n".join(lines)


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.2f}"


def table6_markdown(summary: dict, command: str) -> str:
    """The paper's table 6 with our variants beside it."""
    lines = ["# Table 6: convergence and residual error (the paper's, and ours)", "",
             f"Ours: `{command}` ({summary.get('perception')} perception, {len(summary.get('cars') or [])} cars, "
             f"seeds {' '.join(str(s) for s in summary.get('seeds') or [])}; finished {summary.get('finished_utc')}).",
             "Residual error: mean |A - A*| over the parts asked, in % of the image, a part never captured "
             "counting A = 0 (ours: the true area in the captured frame; the paper's: as its table 6).", "",
             "| Method | Mean residual error (% of image) | Convergence rate (%) | 95 % CI (bootstrap over runs) "
             "| Parts | Collisions | Closest approach (m) |",
             "|---|---|---|---|---|---|---|"]
    for method, err, conv in PAPER_TABLE6:
        lines.append(f"| Paper (Gazebo, 12 CAD cars): {method} | {err:.4f} | {conv:.2f} | - | 96 | - | - |")
    for name, g in (summary.get("variants") or {}).items():
        ci = g.get("convergence_ci95")
        ci_text = f"{100 * ci[0]:.1f}-{100 * ci[1]:.1f}" if ci else "-"
        lines.append(f"| Ours: {name} | {_fmt(g['residual_error_pct'], '.4f')} | {_pct(g['convergence_rate'])} "
                     f"| {ci_text} | {g['converged']}/{g['parts']} | {g['collisions']} "
                     f"| {_fmt(g['min_clearance_m'], '.2f')} |")
    lines += ["", "Per part kind (ours):", "",
              "| Variant | " + " | ".join(k for k in ("wheel", "headlight", "mirror", "taillight")) + " |",
              "|---|---|---|---|---|"]
    for name, g in (summary.get("variants") or {}).items():
        cells = []
        for kind in ("wheel", "headlight", "mirror", "taillight"):
            k = g["per_part_kind"].get(kind)
            cells.append("-" if k is None else f"{k['converged']}/{k['parts']}, {k['residual_error_pct']:.3f} %")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def table7_markdown(summary: dict, command: str) -> str:
    """The paper's table 7 layout: the final true area of each part per flight, per variant."""
    heads = [h for h, _ in TABLE7_PARTS]
    out = ["# Table 7: final area A of each part (% of the image), per flight", "",
           f"Ours: `{command}`. '-': the part did not converge (as the paper's table). The areas are the true "
           "areas of the parts in the captured frame (ground-truth labels, as the paper's table 7).", ""]
    for name, g in (summary.get("variants") or {}).items():
        out += [f"## {name}", "", "| Flight | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|"]
        sums: list[list[float]] = [[] for _ in TABLE7_PARTS]
        desired: list[float | None] = [None] * len(TABLE7_PARTS)
        for r in runs_of(summary, name):
            by_name = {p["name"]: p for p in r.get("parts", [])}
            cells = []
            for i, (_, part) in enumerate(TABLE7_PARTS):
                p = by_name.get(part)
                if p is None:
                    cells.append("n/a")
                    continue
                desired[i] = p["area_target_pct"]
                if p["converged"]:
                    sums[i].append(p["area_pct"])
                    cells.append(f"{p['area_pct']:.1f}")
                else:
                    cells.append("-")
            out.append(f"| {r.get('car')} s{r.get('seed', '')} | " + " | ".join(cells) + " |")
        out.append("| Mean area | " + " | ".join(f"{np.mean(s):.1f}" if s else "-" for s in sums) + " |")
        out.append("| Desired area (A*) | " + " | ".join(_fmt(d, "g") for d in desired) + " |")
        conv = sum(len(s) for s in sums)
        asked = sum(1 for r in runs_of(summary, name) for p in r.get("parts", []) if p["name"] in {q for _, q in TABLE7_PARTS})
        out += ["", f"Converged: {conv}/{asked} of these parts.", ""]
    out += ["## The paper's field flights (table 7)", "",
            "| | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|",
            "| Mean area | " + " | ".join(f"{v:.1f}" for v in PAPER_TABLE7_MEAN) + " |",
            "| Desired area (A*) | 10 | 10 | 1 | 2 | 2 | 1 | 10 | 10 |", "",
            f"Converged: {PAPER_TABLE7_CONVERGED[0]}/{PAPER_TABLE7_CONVERGED[1]} parts (16 flights on 7 real cars, "
            "Parrot Bebop 2). The paper's table 7 note swaps the lights' and mirrors' A*; its text gives mirrors 1 % "
            "and headlights 2 %, as here."]
    return "\n".join(out) + "\n"
