"""The run report: one self-contained ``report.html`` from a run folder (the shared contract).

``write_report(run_dir) -> Path`` reads what the folder holds (see app/report/runlog.py)
and writes a page with no external reference (plots are inline SVG from
app/report/plots.py, capture images are embedded as data URIs and also linked to their
files): a header (car, seed, outcome, duration, collisions, minimum clearance,
and a loud banner when ``run.json`` says ``complete: false``), a table like the
paper's table 7 (desired vs achieved area per part, centroid error, converged,
and where that verdict came from), the part gallery with each part's mask
outlined, the flight seen from above (odometry, truth when simulated, the
mission's hull estimates when logged: the ``hull`` events of app/drivers/mission_tick.py,
first and last, beside the true car's footprint, the captures), and time plots like the paper's
figure 15 (feature error, commanded velocities, altitude and clearance, over
the mission states). Missing pieces (no captures, no summary of an aborted or
cut-short run) become notes on the page, not errors; a folder without
``run.json`` or with a malformed file is a :class:`RunFolderError` naming it.
"""

from __future__ import annotations

import base64
import json
from html import escape
from pathlib import Path

import cv2
import numpy as np

from app.report.plots import (PALETTE, Marker, Polygon, Series, state_bands, state_colour, time_plot,
                              top_view)
from app.report.report_data import (LoggedHull, RunData, RunFolderError, capture_ne, column, load_run, logged_hulls,
                                    part_rows, polygon_area_centroid, true_car_outline, truth_in_odometry_frame,
                                    truth_to_odometry)

__all__ = ["REPORT_HTML", "RunFolderError", "load_run", "render_report", "write_report"]

REPORT_HTML = "report.html"
MAX_EVENT_ROWS = 400
CONVERGED_CENTROID_FRAC = 0.10  # docs/design.md "Evaluation": within 10 % of the half-image
CONVERGED_AREA_FRAC = 0.25  # |A - A*| <= 0.25 A*


# --- small helpers ---------------------------------------------------------------------------


def _num(v, fmt: str = "{:.3g}", none: str = "—") -> str:
    if isinstance(v, bool) or v is None:
        return none if v is None else str(v)
    try:
        return fmt.format(float(v))
    except (TypeError, ValueError):
        return escape(str(v))


def _png_data_uri(img_bgr: np.ndarray, jpeg: bool = False) -> str:
    ok, buf = cv2.imencode(".jpg" if jpeg else ".png", img_bgr, [cv2.IMWRITE_JPEG_QUALITY, 90] if jpeg else [])
    if not ok:
        raise RuntimeError("cv2.imencode failed")
    mime = "image/jpeg" if jpeg else "image/png"
    return f"data:{mime};base64,{base64.b64encode(buf.tobytes()).decode('ascii')}"


def outlined_capture(run: RunData, cap: dict) -> str | None:
    """The capture image with its part mask outlined (data URI), or None when the image is missing."""
    img_rel = cap.get("image")
    img = None if not img_rel else cv2.imread(str(run.path / img_rel), cv2.IMREAD_COLOR)
    if img is None:
        return None
    mask_rel = cap.get("mask")
    mask = None if not mask_rel else cv2.imread(str(run.path / mask_rel), cv2.IMREAD_GRAYSCALE)
    if mask is not None and mask.shape == img.shape[:2]:
        contours, _ = cv2.findContours((mask > 127).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        thickness = max(1, img.shape[1] // 320)
        cv2.drawContours(img, contours, -1, (0, 0, 0), thickness + 2)
        cv2.drawContours(img, contours, -1, (0, 255, 255), thickness)
    h, w = img.shape[:2]
    cv2.drawMarker(img, (w // 2, h // 2), (255, 255, 255), cv2.MARKER_CROSS, max(8, w // 30), 1)
    return _png_data_uri(img, jpeg=True)


# --- sections --------------------------------------------------------------------------------


def _header(run: RunData) -> str:
    r, s = run.run, run.summary or {}
    outcome = s.get("outcome") or r.get("outcome") or ("cut short" if run.cut_short else "unknown")
    rows = [("car", r.get("car")), ("seed", r.get("seed")), ("mode", r.get("mode")),
            ("perception", r.get("perception")), ("outcome", outcome),
            ("duration [s]", _num(s.get("duration_s"), "{:.1f}") if "duration_s" in s else
             (f"at least {run.ticks[-1]['t_s']:.1f} (last tick)" if run.ticks else "—")),
            ("mission time [s]", _num(s.get("mission_time_s"), "{:.1f}")),
            ("collisions", s.get("collisions", "—")),
            ("min clearance [m]", _num(s.get("min_clearance_m"), "{:.2f}")),
            ("setpoint gap p99 [ms]", _num(s.get("setpoint_gap_p99_ms"), "{:.1f}")),
            ("started (UTC)", r.get("started_utc")), ("finished (UTC)", r.get("finished_utc", "—"))]
    out = [f"<h1>mavinspect run: {escape(str(r.get('car', '?')))} seed {escape(str(r.get('seed', '?')))}</h1>"]
    if run.cut_short:
        out.append('<div class="banner cut" id="incomplete">INCOMPLETE RUN: run.json says '
                   '<code>complete: false</code>. The flight was cut short (crash, kill or power loss); '
                   'this report shows only what was written before that.</div>')
    elif str(outcome).startswith("aborted"):
        out.append(f'<div class="banner aborted">{escape(str(outcome))}</div>')
    if isinstance(s.get("collisions"), (int, float)) and s["collisions"] > 0:
        out.append(f'<div class="banner cut">{int(s["collisions"])} COLLISION(S) with the car</div>')
    out.append('<table class="kv" id="header">' + "".join(
        f"<tr><th>{escape(k)}</th><td>{escape(str(v if v is not None else '—'))}</td></tr>" for k, v in rows)
        + "</table>")
    if run.notes:
        out.append('<ul class="notes">' + "".join(f"<li>{escape(n)}</li>" for n in run.notes) + "</ul>")
    cmd = r.get("command_line")
    if cmd:
        out.append(f"<p class='cmd'><code>{escape(' '.join(map(str, cmd)))}</code></p>")
    return "\n".join(out)


def _parts_table(run: RunData) -> str:
    rows = part_rows(run)
    out = ['<h2 id="parts">Parts: desired vs achieved (as the paper\'s table 7)</h2>']
    if not rows:
        return out[0] + "<p class='empty'>No part was planned or captured.</p>"
    out.append('<table class="grid" id="parts-table"><tr><th>part</th><th>A* [%]</th><th>A [%]</th>'
               '<th>|A - A*| [%]</th><th>centroid offset [% half-image]</th><th>converged</th>'
               '<th>source</th></tr>')
    errors, conv, known = [], 0, 0
    for p in rows:
        a, a_star = p.get("area_pct"), p.get("area_target_pct")
        err = abs(a - a_star) if isinstance(a, (int, float)) and isinstance(a_star, (int, float)) else None
        if err is not None:
            errors.append(err)
        off = p.get("centroid_offset")
        c = p.get("converged")
        conv += bool(c)
        known += c is not None
        cls = "ok" if c else ("bad" if c is False else "")
        verdict = "yes" if c else ("no" if c is False else "—")
        out.append(f"<tr class='{cls}'><td>{escape(str(p.get('name')))}</td><td>{_num(a_star)}</td>"
                   f"<td>{_num(a)}</td><td>{_num(err)}</td>"
                   f"<td>{_num(None if off is None else 100.0 * off, '{:.1f}')}</td>"
                   f"<td>{verdict}</td><td>{escape(str(p.get('converged_source') or '—'))}</td></tr>")
    mean_err = _num(float(np.mean(errors)) if errors else None, "{:.4f}")
    out.append(f"<tr class='total'><th>total</th><td></td><td></td><td>mean {mean_err}</td><td></td>"
               f"<td>{f'{conv} / {len(rows)}' if known else 'unknown'}</td><td></td></tr></table>")
    out.append(f"<p class='crit'>Converged: right part, centroid within {100 * CONVERGED_CENTROID_FRAC:.0f} % "
               f"of the half-image and |A - A*| &le; {CONVERGED_AREA_FRAC} A* (docs/design.md, Evaluation).</p>")
    return "\n".join(out)


def _gallery(run: RunData) -> str:
    out = ['<h2 id="gallery">Captured parts</h2>']
    if not run.captures:
        return out[0] + "<p class='empty'>No capture in this run.</p>"
    out.append('<div class="gallery">')
    verdicts = {p.get("name"): p.get("converged") for p in part_rows(run)}
    for cap in run.captures:
        uri = outlined_capture(run, cap)
        part = str(cap.get("part"))
        off = cap.get("centroid_offset")
        caption = (f"{escape(part)} — A {_num(cap.get('area_pct'))} % (A* {_num(cap.get('area_target_pct'))} %), "
                   f"offset {_num(None if off is None else 100 * off, '{:.1f}')} %, t {_num(cap.get('t_s'), '{:.1f}')} s")
        v = verdicts.get(part)
        cls = "ok" if v else ("bad" if v is False else "")
        img = (f'<a href="{escape(str(cap.get("image")))}"><img src="{uri}" alt="{escape(part)}"/></a>'
               if uri else f"<div class='missing'>image {escape(str(cap.get('image')))} missing</div>")
        out.append(f"<figure class='{cls}'>{img}<figcaption>{caption}</figcaption></figure>")
    out.append("</div>")
    return "\n".join(out)


def _hull_polygons(hulls: list[LoggedHull], outline) -> tuple[list[Polygon], str]:
    """The first and last logged hull estimates (x = east, y = north) and a line comparing the last
    with the true car's footprint (when the run was simulated)."""
    if not hulls:
        return [], "<p class='empty'>No hull estimate was logged.</p>"
    last = hulls[-1]
    polygons = [Polygon(tuple(map(tuple, last.outline_ne_m[:, [1, 0]])),
                        f"hull estimate ({last.cause}, t {last.t_s:.1f} s)", "#555555")]
    if len(hulls) > 1:
        first = hulls[0]
        polygons.append(Polygon(tuple(map(tuple, first.outline_ne_m[:, [1, 0]])),
                                f"first hull estimate ({first.cause}, t {first.t_s:.1f} s)", "#555555", "4 3", 0.0))
    area, centre = polygon_area_centroid(last.outline_ne_m)
    text = f"{len(hulls)} hull estimate(s) logged; the last covers {area:.2f} m&sup2;"
    if outline is not None:
        true_area, true_centre = polygon_area_centroid(outline)
        text += (f", the true car {true_area:.2f} m&sup2;; centres {np.linalg.norm(centre - true_centre):.2f} m "
                 "apart (top view, odometry frame)")
    return polygons, f"<p class='hull' id='hull-summary'>{text}.</p>"


def _trajectory(run: RunData) -> str:
    ticks = run.ticks
    paths = [Series(tuple(column(ticks, "pose_ned", 1)), tuple(column(ticks, "pose_ned", 0)),
                    "odometry", PALETTE[0], 1.8)]
    truth, to_odometry = truth_in_odometry_frame(ticks), truth_to_odometry(ticks)
    if truth is not None:
        paths.append(Series(tuple(truth[:, 1]), tuple(truth[:, 0]), "truth (aligned at the first tick)",
                            PALETTE[2], 1.4, "5 3"))
    outline = None if to_odometry is None else true_car_outline(run, to_odometry)
    polygons, note = _hull_polygons(logged_hulls(run.events), outline)
    if outline is not None:
        polygons.append(Polygon(tuple(map(tuple, outline[:, [1, 0]])), "car (truth, aligned)", PALETTE[2]))
    markers = []
    for i, cap in enumerate(run.captures):
        ne = capture_ne(cap, ticks)
        if ne is not None:
            markers.append(Marker(ne[1], ne[0], f"{i + 1} {cap.get('part')}", PALETTE[1]))
    svg = top_view(paths, polygons, markers, title="flight seen from above (north up)")
    return f'<h2 id="trajectory">Trajectory</h2><div class="plot">{svg}</div>{note}'


def _time_plots(run: RunData) -> str:
    ticks = run.ticks
    out = ['<h2 id="plots">Errors and commands over the mission (as the paper\'s figure 15)</h2>']
    if not ticks:
        return out[0] + "<p class='empty'>No tick was recorded.</p>"
    t = tuple(column(ticks, "t_s"))
    bands = state_bands(t, [str(k.get("state")) for k in ticks], [k.get("part") for k in ticks])
    plots = [
        time_plot([Series(t, tuple(column(ticks, "feature_error")), "feature error", PALETTE[3])],
                  "feature error (m for PBVS states, image features for IBVS states)", "error", bands),
        time_plot([Series(t, tuple(column(ticks, "cmd", i)), name, PALETTE[i])
                   for i, name in enumerate(("forward", "right", "down"))],
                  "commanded body velocity (after the safety filter)", "m/s", bands),
        time_plot([Series(t, tuple(np.degrees(column(ticks, "cmd", 3))), "yaw rate", PALETTE[4]),
                   Series(t, tuple(np.degrees(column(ticks, "cmd_raw", 3))), "yaw rate (mission)",
                          PALETTE[8], 1.0, "3 2")], "commanded yaw rate", "deg/s", bands),
        time_plot([Series(t, tuple(-np.asarray(column(ticks, "pose_ned", 2))), "altitude (odometry)",
                          PALETTE[0]),
                   Series(t, tuple(column(ticks, "clearance_m")), "true clearance to the car", PALETTE[1])],
                  "altitude and clearance", "m", bands),
    ]
    legend = sorted({(b.label, b.colour) for b in bands}, key=lambda x: x[0])
    out.append("<p class='states'>" + " ".join(
        f"<span style='background:{c}'>{escape(s)}</span>" for s, c in legend) + "</p>")
    out += [f'<div class="plot">{p}</div>' for p in plots]
    return "\n".join(out)


def _state_times(run: RunData) -> str:
    times = (run.summary or {}).get("time_per_state_s")
    if not isinstance(times, dict) or not times:
        return ""
    rows = "".join(f"<tr><td><span style='background:{state_colour(k)}'>{escape(k)}</span></td>"
                   f"<td>{_num(v, '{:.1f}')}</td></tr>" for k, v in times.items())
    return f'<h2 id="state-times">Time per state</h2><table class="grid"><tr><th>state</th><th>s</th></tr>{rows}</table>'


def _events(run: RunData) -> str:
    out = ['<h2 id="events">Events</h2>']
    if not run.events:
        return out[0] + "<p class='empty'>No event was recorded.</p>"
    shown = run.events[:MAX_EVENT_ROWS]
    out.append('<table class="grid events" id="events-table"><tr><th>t [s]</th><th>kind</th><th>state</th>'
               '<th>part</th><th>details</th></tr>')
    for e in shown:
        rest = {k: v for k, v in e.items() if k not in ("t_s", "time_s", "kind", "state", "part", "hull_world_m")}
        detail = json.dumps(rest, separators=(", ", ": "))
        detail = detail if len(detail) <= 240 else detail[:237] + "..."
        cls = "bad" if e.get("kind") in ("abort", "collision", "timeout", "runner_exception", "watchdog") else ""
        out.append(f"<tr class='{cls}'><td>{_num(e.get('t_s'), '{:.2f}')}</td><td>{escape(str(e.get('kind')))}</td>"
                   f"<td>{escape(str(e.get('state') or ''))}</td><td>{escape(str(e.get('part') or ''))}</td>"
                   f"<td><code>{escape(detail)}</code></td></tr>")
    out.append("</table>")
    if len(run.events) > len(shown):
        out.append(f"<p class='empty'>{len(run.events) - len(shown)} more events in events.jsonl.</p>")
    return "\n".join(out)


CSS = """
body{font-family:sans-serif;margin:1.5em auto;max-width:1100px;color:#222}
h1{font-size:1.5em} h2{font-size:1.2em;border-bottom:1px solid #ccc;margin-top:1.6em}
.banner{padding:.8em 1em;font-weight:bold;font-size:1.15em;margin:.6em 0;border-radius:4px}
.banner.cut{background:#c0392b;color:#fff} .banner.aborted{background:#f39c12;color:#000}
table{border-collapse:collapse;font-size:.9em} td,th{padding:.25em .6em;text-align:left}
table.grid td,table.grid th{border:1px solid #ccc} table.kv th{color:#555;font-weight:normal}
tr.ok td{background:#e8f6e8} tr.bad td{background:#fbe3e3} tr.total th,tr.total td{border-top:2px solid #888}
.gallery{display:flex;flex-wrap:wrap;gap:10px}
figure{margin:0;width:320px;border:3px solid #ccc;border-radius:3px}
figure.ok{border-color:#3a3} figure.bad{border-color:#c33}
figure img{width:100%;display:block} figcaption{font-size:.8em;padding:.3em}
.empty,.notes{color:#777} .states span{padding:.1em .4em;margin-right:.2em;font-size:.8em}
.events code{font-size:.8em} .plot{margin:.5em 0} .cmd code{font-size:.8em;color:#555}
"""


def render_report(run: RunData) -> str:
    """The report's HTML text."""
    title = f"mavinspect run {run.run.get('car', '?')} s{run.run.get('seed', '?')}"
    sections = [_header(run), _parts_table(run), _gallery(run), _trajectory(run), _time_plots(run),
                _state_times(run), _events(run)]
    return (f"<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'><title>{escape(title)}</title>"
            f"<style>{CSS}</style></head><body>\n" + "\n".join(s for s in sections if s)
            + "\n</body></html>\n")


def write_report(run_dir: str | Path) -> Path:
    """Write ``run_dir/report.html`` (atomically) and return its path."""
    run = load_run(run_dir)
    out = run.path / REPORT_HTML
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(render_report(run), encoding="utf-8")
    tmp.replace(out)
    return out
