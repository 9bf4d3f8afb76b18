"""Small inline-SVG plots for the run report (no plotting dependency, no network).

Two kinds, enough for the paper's figure 15 and a top view of the flight:

- :func:`time_plot`: lines against time over coloured background bands (one
  band per contiguous state, so a reader sees which state produced which
  stretch of a curve);
- :func:`top_view`: paths, polygons and markers in a plane at equal scale
  (east to the right, north up, as a map).

Data may hold NaN (a gap in a line). Every text is XML-escaped, so the output
parses as XML (tests check it with ``xml.etree``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from html import escape

import numpy as np

PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b",
           "#e377c2", "#7f7f7f", "#bcbd22")
STATE_COLOURS = {
    "TAKEOFF": "#d9d9d9", "OFFBOARD_START": "#c7c7c7", "STEREO_INIT": "#aec7e8",
    "POSE_INDUCTION": "#9edae5", "SIDE_PBVS": "#98df8a", "SIDE_IBVS": "#dbdb8d",
    "PART_IBVS": "#ffbb78", "CAPTURE": "#ff9896", "REVERSE_PBVS": "#c5b0d5",
    "PERCEPTION_LOST": "#f7b6d2", "TIMEOUT": "#e7969c", "DONE": "#c49c94",
    "ABORT": "#ff5c5c", "LAND": "#bdbdbd", "RETURN": "#bdbdbd",
}
_MARGIN = {"left": 58, "right": 12, "top": 26, "bottom": 34}


def state_colour(state: str) -> str:
    """Background colour of a state's band (known states fixed; others from the palette)."""
    if state in STATE_COLOURS:
        return STATE_COLOURS[state]
    return PALETTE[sum(map(ord, state)) % len(PALETTE)]


@dataclass(frozen=True)
class Series:
    x: tuple[float, ...]
    y: tuple[float, ...]
    label: str
    colour: str = PALETTE[0]
    width_px: float = 1.5
    dash: str | None = None  # SVG stroke-dasharray, e.g. "4 3"


@dataclass(frozen=True)
class Band:
    """A vertical stretch of the time axis, coloured (e.g. one mission state)."""

    x0: float
    x1: float
    label: str
    colour: str
    note: str = ""  # shown as a tooltip (e.g. the part)


@dataclass(frozen=True)
class Marker:
    x: float
    y: float
    label: str
    colour: str = "#000000"


@dataclass(frozen=True)
class Polygon:
    points: tuple[tuple[float, float], ...]
    label: str
    colour: str = "#555555"
    dash: str | None = None  # SVG stroke-dasharray of the outline
    fill_opacity: float = 0.25


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """Round tick values covering [lo, hi] (steps of 1, 2 or 5 times a power of ten)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    if hi <= lo:
        return [lo]
    raw = (hi - lo) / max(count, 1)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 5, 10) if m * power >= raw)
    first = math.ceil(lo / step - 1e-9) * step
    ticks, t = [], first
    while t <= hi + 1e-9 * step:
        ticks.append(0.0 if abs(t) < 1e-12 * step else round(t, 12))
        t += step
    return ticks


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def _finite_range(values, pad_frac: float = 0.05) -> tuple[float, float] | None:
    a = np.asarray([v for v in values if v is not None], dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return None
    lo, hi = float(a.min()), float(a.max())
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    pad = pad_frac * (hi - lo)
    return lo - pad, hi + pad


class _Frame:
    """Maps data coordinates to pixels inside the plot area."""

    def __init__(self, width_px, height_px, x_range, y_range):
        self.w, self.h = width_px, height_px
        self.x0, self.x1 = _MARGIN["left"], width_px - _MARGIN["right"]
        self.y0, self.y1 = _MARGIN["top"], height_px - _MARGIN["bottom"]
        self.xr, self.yr = x_range, y_range

    def px(self, x: float) -> float:
        return self.x0 + (x - self.xr[0]) / (self.xr[1] - self.xr[0]) * (self.x1 - self.x0)

    def py(self, y: float) -> float:
        return self.y1 - (y - self.yr[0]) / (self.yr[1] - self.yr[0]) * (self.y1 - self.y0)


def _open(width_px: int, height_px: int, title: str) -> list[str]:
    return [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width_px}" height="{height_px}" '
            f'viewBox="0 0 {width_px} {height_px}" font-family="sans-serif" font-size="11" '
            f'role="img"><title>{escape(title)}</title>',
            f'<rect x="0" y="0" width="{width_px}" height="{height_px}" fill="#ffffff"/>',
            f'<text x="{width_px / 2:.1f}" y="15" text-anchor="middle" font-size="13" '
            f'font-weight="bold">{escape(title)}</text>']


def empty_plot(title: str, message: str, width_px: int = 760, height_px: int = 80) -> str:
    """A placeholder SVG saying why there is nothing to plot."""
    out = _open(width_px, height_px, title)
    out.append(f'<text x="{width_px / 2:.1f}" y="{height_px / 2 + 10:.1f}" text-anchor="middle" '
               f'fill="#888888">{escape(message)}</text></svg>')
    return "".join(out)


def _axes(f: _Frame, x_label: str, y_label: str, equal: bool = False) -> list[str]:
    out = [f'<rect x="{f.x0}" y="{f.y0}" width="{f.x1 - f.x0}" height="{f.y1 - f.y0}" '
           f'fill="none" stroke="#333333" stroke-width="1"/>']
    for t in nice_ticks(*f.xr, count=8 if not equal else 6):
        x = f.px(t)
        out.append(f'<line x1="{x:.1f}" y1="{f.y0}" x2="{x:.1f}" y2="{f.y1}" stroke="#000000" '
                   f'stroke-opacity="0.08"/><text x="{x:.1f}" y="{f.y1 + 13}" text-anchor="middle">'
                   f'{_fmt(t)}</text>')
    for t in nice_ticks(*f.yr, count=5):
        y = f.py(t)
        out.append(f'<line x1="{f.x0}" y1="{y:.1f}" x2="{f.x1}" y2="{y:.1f}" stroke="#000000" '
                   f'stroke-opacity="0.08"/><text x="{f.x0 - 4}" y="{y + 4:.1f}" text-anchor="end">'
                   f'{_fmt(t)}</text>')
    out.append(f'<text x="{(f.x0 + f.x1) / 2:.1f}" y="{f.h - 6}" text-anchor="middle">'
               f'{escape(x_label)}</text>')
    cy = (f.y0 + f.y1) / 2
    out.append(f'<text x="12" y="{cy:.1f}" text-anchor="middle" transform="rotate(-90 12 {cy:.1f})">'
               f'{escape(y_label)}</text>')
    return out


def _polyline(f: _Frame, xs, ys, colour: str, width: float, dash: str | None, label: str) -> list[str]:
    """One <polyline> per finite run of points (NaN or None breaks the line)."""
    out, run = [], []
    dash_attr = f' stroke-dasharray="{dash}"' if dash else ""

    def flush():
        if len(run) == 1:
            x, y = run[0]
            out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{width:.1f}" fill="{colour}"/>')
        elif run:
            pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in run)
            out.append(f'<polyline points="{pts}" fill="none" stroke="{colour}" '
                       f'stroke-width="{width}"{dash_attr}><title>{escape(label)}</title></polyline>')
        run.clear()

    for x, y in zip(xs, ys):
        if x is None or y is None or not (math.isfinite(x) and math.isfinite(y)):
            flush()
        else:
            run.append((f.px(x), f.py(y)))
    flush()
    return out


def _legend(f: _Frame, entries: list[tuple[str, str, str]]) -> list[str]:
    """Entries (label, colour, kind: "line" | "box") in a row above the plot area."""
    out, x = [], f.x0
    for label, colour, kind in entries:
        if kind == "box":
            out.append(f'<rect x="{x}" y="{f.y0 - 9}" width="10" height="8" fill="{colour}"/>')
        else:
            out.append(f'<line x1="{x}" y1="{f.y0 - 5}" x2="{x + 10}" y2="{f.y0 - 5}" '
                       f'stroke="{colour}" stroke-width="2"/>')
        out.append(f'<text x="{x + 13}" y="{f.y0 - 2}" font-size="9">{escape(label)}</text>')
        x += 18 + 5.6 * len(label)
    return out


def time_plot(series: list[Series], title: str, y_label: str, bands: list[Band] = (),
              x_label: str = "time [s]", width_px: int = 1000, height_px: int = 230,
              y_range: tuple[float, float] | None = None) -> str:
    """Lines against time over state bands; an explanatory placeholder when nothing is finite."""
    xr = _finite_range([v for s in series for v in s.x] + [b.x0 for b in bands] + [b.x1 for b in bands],
                       pad_frac=0.0)
    yr = y_range or _finite_range([v for s in series for v in s.y])
    if xr is None or yr is None:
        return empty_plot(title, "no data recorded", width_px)
    f = _Frame(width_px, height_px + 14, xr, yr)
    f.y0 += 14  # room for the legend row
    out = _open(width_px, height_px + 14, title)
    labelled = ""
    for b in bands:
        x0, x1 = f.px(max(b.x0, xr[0])), f.px(min(b.x1, xr[1]))
        tip = b.label + (f" ({b.note})" if b.note else "")
        out.append(f'<rect x="{x0:.1f}" y="{f.y0}" width="{max(x1 - x0, 0.5):.1f}" '
                   f'height="{f.y1 - f.y0}" fill="{b.colour}" fill-opacity="0.55">'
                   f'<title>{escape(tip)}</title></rect>')
        if b.note and b.note != labelled and x1 - x0 >= 4.5 * len(b.note):  # name each part once
            labelled = b.note
            out.append(f'<text x="{x0 + 2:.1f}" y="{f.y0 + 9}" font-size="8" fill="#444444">'
                       f'{escape(b.note)}</text>')
    out += _axes(f, x_label, y_label)
    if yr[0] < 0.0 < yr[1]:
        out.append(f'<line x1="{f.x0}" y1="{f.py(0.0):.1f}" x2="{f.x1}" y2="{f.py(0.0):.1f}" '
                   f'stroke="#333333" stroke-width="0.6"/>')
    for s in series:
        out += _polyline(f, s.x, s.y, s.colour, s.width_px, s.dash, s.label)
    out += _legend(f, [(s.label, s.colour, "line") for s in series])
    out.append("</svg>")
    return "".join(out)


def top_view(paths: list[Series], polygons: list[Polygon] = (), markers: list[Marker] = (),
             title: str = "top view", x_label: str = "east [m]", y_label: str = "north [m]",
             width_px: int = 560, height_px: int = 560) -> str:
    """Paths (x=east, y=north), polygons and labelled markers at equal scale on both axes."""
    xs = [v for s in paths for v in s.x] + [p[0] for g in polygons for p in g.points] + [m.x for m in markers]
    ys = [v for s in paths for v in s.y] + [p[1] for g in polygons for p in g.points] + [m.y for m in markers]
    xr, yr = _finite_range(xs, 0.08), _finite_range(ys, 0.08)
    if xr is None or yr is None:
        return empty_plot(title, "no positions recorded", width_px)
    inner_w = width_px - _MARGIN["left"] - _MARGIN["right"]
    inner_h = height_px - _MARGIN["top"] - _MARGIN["bottom"] - 14
    scale = min(inner_w / (xr[1] - xr[0]), inner_h / (yr[1] - yr[0]))  # px per metre, both axes
    cx, cy = sum(xr) / 2, sum(yr) / 2
    xr = (cx - inner_w / scale / 2, cx + inner_w / scale / 2)
    yr = (cy - inner_h / scale / 2, cy + inner_h / scale / 2)
    f = _Frame(width_px, height_px, xr, yr)
    f.y0 += 14
    out = _open(width_px, height_px, title) + _axes(f, x_label, y_label, equal=True)
    for g in polygons:
        pts = " ".join(f"{f.px(x):.1f},{f.py(y):.1f}" for x, y in g.points)
        dash = f' stroke-dasharray="{g.dash}"' if g.dash else ""
        out.append(f'<polygon points="{pts}" fill="{g.colour}" fill-opacity="{g.fill_opacity:g}" stroke="{g.colour}" '
                   f'stroke-width="1.5"{dash}><title>{escape(g.label)}</title></polygon>')
    for s in paths:
        out += _polyline(f, s.x, s.y, s.colour, s.width_px, s.dash, s.label)
    for i, m in enumerate(markers):
        x, y = f.px(m.x), f.py(m.y)
        left = i % 2 == 0  # alternate sides, so neighbouring captures' labels do not overlap
        out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="4" fill="none" stroke="{m.colour}" '
                   f'stroke-width="2"><title>{escape(m.label)}</title></circle>'
                   f'<text x="{x - 6 if left else x + 6:.1f}" y="{y - 5:.1f}" font-size="9" fill="{m.colour}" '
                   f'text-anchor="{"end" if left else "start"}">{escape(m.label)}</text>')
    entries = [(s.label, s.colour, "line") for s in paths] + [(g.label, g.colour, "box") for g in polygons]
    if markers:
        entries.append(("captures", markers[0].colour, "line"))
    out += _legend(f, entries)
    out.append("</svg>")
    return "".join(out)


def state_bands(times_s, states, parts=None) -> list[Band]:
    """Contiguous runs of the same (state, part) as bands; each ends where the next begins."""
    bands: list[Band] = []
    parts = parts if parts is not None else [None] * len(states)
    start = 0
    for i in range(1, len(states) + 1):
        if i == len(states) or (states[i], parts[i]) != (states[start], parts[start]):
            end_s = times_s[i] if i < len(states) else times_s[-1]
            bands.append(Band(float(times_s[start]), float(end_s), str(states[start]),
                              state_colour(str(states[start])), parts[start] or ""))
            start = i
    return bands
