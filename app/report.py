"""The run report: one self-contained ``report.html`` from a run folder (the shared contract).

``write_report(run_dir) -> Path`` reads what the folder holds (see app/runlog.py)
and writes a page with no external reference (plots are inline SVG from
app/plots.py, capture images are embedded as data URIs and also linked to their
files): a header (car, seed, outcome, duration, collisions, minimum clearance,
and a loud banner when ``run.json`` says ``complete: false``), a table like the
paper's table 7 (desired vs achieved area per part, centroid error, converged,
and where that verdict came from), the part gallery with each part's mask
outlined, the flight seen from above (odometry, truth when simulated, the
induced hull when logged, the captures), and time plots like the paper's
figure 15 (feature error, commanded velocities, altitude and clearance, over
the mission states). Missing pieces (no captures, no summary of an aborted or
cut-short run) become notes on the page, not errors; a folder without
``run.json`` or with a malformed file is a :class:`RunFolderError` naming it.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from html import escape
from pathlib import Path

import cv2
import numpy as np
import yaml

from .plots import (PALETTE, Marker, Polygon, Series, state_bands, state_colour, time_plot,
                    top_view)

REPORT_HTML = "report.html"
MAX_EVENT_ROWS = 400
CONVERGED_CENTROID_FRAC = 0.10  # DESIGN "Evaluation": within 10 % of the half-image
CONVERGED_AREA_FRAC = 0.25  # |A - A*| <= 0.25 A*


class RunFolderError(ValueError):
    """A run folder (or one of its files) is missing or malformed; the message names it."""

    def __init__(self, path: str | Path, message: str):
        self.path = Path(path)
        super().__init__(f"{self.path}: {message}")


@dataclass(frozen=True, eq=False)
class RunData:
    """What a run folder holds, read once; ``notes`` says what was missing or torn."""

    path: Path
    run: dict
    summary: dict | None
    events: list[dict]
    ticks: list[dict]
    captures: list[dict]
    notes: list[str] = field(default_factory=list)

    @property
    def cut_short(self) -> bool:
        return not self.run.get("complete", False)


def read_json_file(path: Path, required: bool = True) -> dict | None:
    if not path.is_file():
        if required:
            raise RunFolderError(path, "not found" + (" (is this a run folder?)" if path.name == "run.json"
                                                      else ""))
        return None
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RunFolderError(path, f"malformed JSON: {exc}") from None
    if not isinstance(data, dict):
        raise RunFolderError(path, f"expected a JSON object, got {type(data).__name__}")
    return data


def read_jsonl_file(path: Path, notes: list[str]) -> list[dict]:
    """Records of a JSONL file; a torn LAST line (a killed run) is noted, a bad line before it is an error."""
    if not path.is_file():
        notes.append(f"{path.name} is missing")
        return []
    lines = path.read_text().splitlines()
    out = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            if n == len(lines):
                notes.append(f"{path.name}: torn last line {n} ignored (the run was cut short)")
                break
            raise RunFolderError(path, f"line {n}: malformed JSON: {exc}") from None
        if not isinstance(rec, dict) or "t_s" not in rec:
            raise RunFolderError(path, f"line {n}: expected an object with 't_s', got {line[:80]!r}")
        out.append(rec)
    return out


def load_run(run_dir: str | Path) -> RunData:
    """Read a run folder; raises :class:`RunFolderError` naming the folder or file that is wrong."""
    path = Path(run_dir)
    if not path.is_dir():
        raise RunFolderError(path, "no such run folder")
    notes: list[str] = []
    run = read_json_file(path / "run.json")
    summary = read_json_file(path / "summary.json", required=False)
    if summary is None:
        notes.append("summary.json is missing (the run ended before writing it)")
    events = read_jsonl_file(path / "events.jsonl", notes)
    ticks = read_jsonl_file(path / "ticks.jsonl", notes)
    captures = [read_json_file(p) for p in sorted((path / "captures").glob("*.json"))]
    return RunData(path, run, summary, events, ticks, captures, notes)


# --- small helpers ---------------------------------------------------------------------------


def _num(v, fmt: str = "{:.3g}", none: str = "—") -> str:
    if isinstance(v, bool) or v is None:
        return none if v is None else str(v)
    try:
        return fmt.format(float(v))
    except (TypeError, ValueError):
        return escape(str(v))


def _column(ticks: list[dict], key: str, index: int | None = None) -> list[float]:
    out = []
    for t in ticks:
        v = t.get(key)
        if index is not None:
            v = v[index] if isinstance(v, (list, tuple)) and len(v) > index else None
        out.append(float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else float("nan"))
    return out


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


def convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """Andrew's monotone chain: the convex hull of 2-D points, counter-clockwise."""
    pts = sorted(set(map(tuple, np.round(np.asarray(points, float), 6))))
    if len(pts) <= 2:
        return np.asarray(pts)

    def half(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out
    lower, upper = half(pts), half(reversed(pts))
    return np.asarray(lower[:-1] + upper[:-1])


def _logged_hull(events: list[dict]) -> np.ndarray | None:
    """The last hull estimate logged by the runner (``hull_world_m``, (M, 3) NED), if any."""
    for e in reversed(events):
        h = e.get("hull_world_m")
        if isinstance(h, list) and len(h) >= 3:
            try:
                return np.asarray(h, float)[:, :3]
            except (ValueError, IndexError):
                continue
    return None


def truth_to_odometry(ticks: list[dict]):
    """``(N, 2) truth (n, e) -> (N, 2) in the odometry's frame``, the two frames aligned at the first
    tick where both are finite (the simulator's truth is in its own world, odometry starts at its own
    origin), so the gap between the curves is the odometry's drift. None without truth."""
    odo = np.c_[_column(ticks, "pose_ned", 0), _column(ticks, "pose_ned", 1), _column(ticks, "pose_ned", 3)]
    tru = np.c_[_column(ticks, "truth_ned", 0), _column(ticks, "truth_ned", 1), _column(ticks, "truth_ned", 3)]
    both = np.flatnonzero(np.all(np.isfinite(odo), axis=1) & np.all(np.isfinite(tru), axis=1))
    if both.size == 0:
        return None
    k = both[0]
    dyaw = odo[k, 2] - tru[k, 2]
    R = np.array([[np.cos(dyaw), -np.sin(dyaw)], [np.sin(dyaw), np.cos(dyaw)]])
    return lambda ne: (np.asarray(ne, float) - tru[k, :2]) @ R.T + odo[k, :2]


def truth_in_odometry_frame(ticks: list[dict]) -> np.ndarray | None:
    """True (n, e) of every tick in the odometry's frame (see :func:`truth_to_odometry`)."""
    f = truth_to_odometry(ticks)
    return None if f is None else f(np.c_[_column(ticks, "truth_ned", 0), _column(ticks, "truth_ned", 1)])


def true_car_outline(run: RunData, to_odometry) -> np.ndarray | None:
    """The simulated car's footprint (n, e) in the odometry's frame, from its shipped model; None for a
    car the simulator does not know (or a real flight)."""
    try:
        from sitl.car import build_car, load_car  # only for simulated runs
        hull = build_car(load_car(str(run.run.get("car")))).hull_points_car_m
    except (ImportError, OSError, ValueError, KeyError):
        return None
    n, e, yaw = (list(run.run.get("car_pose") or []) + [0.0, 0.0, 0.0])[:3]
    c, s = np.cos(yaw), np.sin(yaw)
    ne = hull[:, :2] @ np.array([[c, -s], [s, c]]).T + [n, e]
    return to_odometry(convex_hull_2d(ne))


def _capture_ne(cap: dict, ticks: list[dict]) -> tuple[float, float] | None:
    pose = cap.get("pose") or cap.get("pose_ned")
    if isinstance(pose, dict) and "north_m" in pose and "east_m" in pose:
        return float(pose["north_m"]), float(pose["east_m"])
    if isinstance(pose, list) and len(pose) >= 2 and all(isinstance(v, (int, float)) for v in pose[:2]):
        return float(pose[0]), float(pose[1])
    t = cap.get("t_s")
    if isinstance(t, (int, float)) and ticks:
        near = min(ticks, key=lambda k: abs(float(k["t_s"]) - t))
        p = near.get("pose_ned")
        if isinstance(p, list) and len(p) >= 2:
            return float(p[0]), float(p[1])
    return None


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


def part_rows(run: RunData) -> list[dict]:
    """One row per planned part (summary.json), else per capture (a run without a summary)."""
    if run.summary and isinstance(run.summary.get("parts"), list):
        return [dict(p) for p in run.summary["parts"] if isinstance(p, dict)]
    rows = []
    for c in run.captures:
        off = c.get("centroid_offset")
        rows.append({"name": c.get("part"), "area_pct": c.get("area_pct"),
                     "area_target_pct": c.get("area_target_pct"), "centroid_offset": off,
                     "converged": None, "converged_source": "no summary.json", "image": c.get("image")})
    seen = {r["name"] for r in rows}
    for name, area_pct in planned_parts(run.path):
        if name not in seen:
            rows.append({"name": name, "area_target_pct": area_pct, "converged": None,
                         "converged_source": "not captured (no summary.json)"})
    return rows


def planned_parts(run_dir: Path) -> list[tuple[str, float | None]]:
    """(part, A*) of the mission plan logged in config.yaml (``mission.plan.sides``), if it is there."""
    try:
        cfg = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
        sides = cfg["mission"]["plan"]["sides"]
        return [(str(p["name"]), p.get("area_pct")) for s in sides for p in (s.get("parts") or [])]
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return []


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
               f"of the half-image and |A - A*| &le; {CONVERGED_AREA_FRAC} A* (DESIGN, Evaluation).</p>")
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


def _trajectory(run: RunData) -> str:
    ticks = run.ticks
    paths = [Series(tuple(_column(ticks, "pose_ned", 1)), tuple(_column(ticks, "pose_ned", 0)),
                    "odometry", PALETTE[0], 1.8)]
    truth, to_odometry = truth_in_odometry_frame(ticks), truth_to_odometry(ticks)
    if truth is not None:
        paths.append(Series(tuple(truth[:, 1]), tuple(truth[:, 0]), "truth (aligned at the first tick)",
                            PALETTE[2], 1.4, "5 3"))
    polygons = []
    hull = _logged_hull(run.events)
    if hull is not None:
        ring = convex_hull_2d(hull[:, [1, 0]])
        polygons.append(Polygon(tuple(map(tuple, ring)), "induced hull", "#555555"))
    outline = None if to_odometry is None else true_car_outline(run, to_odometry)
    if outline is not None:
        polygons.append(Polygon(tuple(map(tuple, outline[:, [1, 0]])), "car (truth, aligned)", PALETTE[2]))
    markers = []
    for i, cap in enumerate(run.captures):
        ne = _capture_ne(cap, ticks)
        if ne is not None:
            markers.append(Marker(ne[1], ne[0], f"{i + 1} {cap.get('part')}", PALETTE[1]))
    svg = top_view(paths, polygons, markers, title="flight seen from above (north up)")
    note = "" if hull is not None else "<p class='empty'>No hull estimate was logged.</p>"
    return f'<h2 id="trajectory">Trajectory</h2><div class="plot">{svg}</div>{note}'


def _time_plots(run: RunData) -> str:
    ticks = run.ticks
    out = ['<h2 id="plots">Errors and commands over the mission (as the paper\'s figure 15)</h2>']
    if not ticks:
        return out[0] + "<p class='empty'>No tick was recorded.</p>"
    t = tuple(_column(ticks, "t_s"))
    bands = state_bands(t, [str(k.get("state")) for k in ticks], [k.get("part") for k in ticks])
    plots = [
        time_plot([Series(t, tuple(_column(ticks, "feature_error")), "feature error", PALETTE[3])],
                  "feature error (m for PBVS states, image features for IBVS states)", "error", bands),
        time_plot([Series(t, tuple(_column(ticks, "cmd", i)), name, PALETTE[i])
                   for i, name in enumerate(("forward", "right", "down"))],
                  "commanded body velocity (after the safety filter)", "m/s", bands),
        time_plot([Series(t, tuple(np.degrees(_column(ticks, "cmd", 3))), "yaw rate", PALETTE[4]),
                   Series(t, tuple(np.degrees(_column(ticks, "cmd_raw", 3))), "yaw rate (mission)",
                          PALETTE[8], 1.0, "3 2")], "commanded yaw rate", "deg/s", bands),
        time_plot([Series(t, tuple(-np.asarray(_column(ticks, "pose_ned", 2))), "altitude (odometry)",
                          PALETTE[0]),
                   Series(t, tuple(_column(ticks, "clearance_m")), "true clearance to the car", PALETTE[1])],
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
