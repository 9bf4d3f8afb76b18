"""The run report (app/report/report.py, app/report/plots.py) and `mavinspect report`, checked structurally.

The run folders are real recordings (tests/recordings.py record_flight: the
mission flown on the simulator, suv_a's front, oracle perception), one flown
to the landing and one cut short as a killed process leaves it; plus
hand-made folders for the degenerate cases (nothing but run.json, an aborted
run with no capture, malformed files). The HTML is parsed with html.parser,
the SVGs with xml.etree; no browser is needed.
"""

from __future__ import annotations

import base64
import json
import re
import shutil
import xml.etree.ElementTree as ET
from html.parser import HTMLParser

import cv2
import numpy as np
import pytest

from app.cli.cli import main
from app.report.plots import Series, nice_ticks, state_bands, time_plot, top_view
from app.report.report import write_report
from app.report.report_data import (RunFolderError, convex_hull_2d, load_run, logged_hulls, polygon_area_centroid,
                                    true_car_outline, truth_in_odometry_frame, truth_to_odometry)
from app.report.runlog import RunFolder
from control.template_library import load_template
from mission.plan import load_mission
from recordings import record_flight, recorded_copy

pytestmark = pytest.mark.slow

SVG_NS = "{http://www.w3.org/2000/svg}"


class Page(HTMLParser):
    """Ids, table rows per table id, links and images of a page."""

    def __init__(self, text: str):
        super().__init__()
        self.ids, self.hrefs, self.imgs, self.rows = set(), [], [], {}
        self._table: list[str | None] = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        if tag == "table":
            self._table.append(a.get("id"))
        elif tag == "tr" and self._table and self._table[-1]:
            self.rows[self._table[-1]] = self.rows.get(self._table[-1], 0) + 1
        elif tag == "a":
            self.hrefs.append(a.get("href"))
        elif tag == "img":
            self.imgs.append(a.get("src"))

    def handle_endtag(self, tag):
        if tag == "table" and self._table:
            self._table.pop()


def svgs(html: str) -> list[ET.Element]:
    return [ET.fromstring(m) for m in re.findall(r"<svg.*?</svg>", html, flags=re.S)]


def decode(uri: str) -> np.ndarray:
    head, data = uri.split(",", 1)
    assert head in ("data:image/jpeg;base64", "data:image/png;base64")
    return cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR)


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    root = tmp_path_factory.mktemp("report_runs")
    return {"full": recorded_copy(root / "full"), "cut": record_flight(root / "cut", cut_at_s=25.0)}


def test_report_of_a_completed_flight_has_every_section(flights):
    run = flights["full"]
    html = write_report(run).read_text()
    page = Page(html)
    assert {"header", "parts", "parts-table", "gallery", "trajectory", "plots", "events"} <= page.ids
    assert "incomplete" not in page.ids
    summary = json.loads((run / "summary.json").read_text())
    assert page.rows["parts-table"] == len(summary["parts"]) + 2  # header + parts + total
    assert re.search(r"<td>2 / 2</td>", html)
    assert "http://" not in html.replace('xmlns="http://www.w3.org/2000/svg"', "")
    assert "https://" not in html
    for href in page.hrefs:  # links point into the folder, and the files exist
        assert (run / href).is_file(), href
    assert len(page.imgs) == 2 and all(src.startswith("data:image/") for src in page.imgs)


def test_svgs_are_well_formed_and_plot_the_recorded_ticks(flights):
    run = flights["full"]
    html = write_report(run).read_text()
    plots = svgs(html)
    assert len(plots) == 5  # top view + 4 time plots
    n_ticks = len((run / "ticks.jsonl").read_text().splitlines())
    top = plots[0]
    odometry = [p for p in top.iter(SVG_NS + "polyline") if p.findtext(SVG_NS + "title") == "odometry"]
    assert sum(len(p.get("points").split()) for p in odometry) == n_ticks
    assert top.find(SVG_NS + "polygon") is not None  # the induced hull
    captures = [c for c in top.iter(SVG_NS + "circle") if c.findtext(SVG_NS + "title", "").startswith(("1 ", "2 "))]
    assert len(captures) == 2
    bands = [r for r in plots[1].iter(SVG_NS + "rect") if r.find(SVG_NS + "title") is not None]
    states = [json.loads(line)["state"] for line in (run / "ticks.jsonl").read_text().splitlines()]
    assert {b.findtext(SVG_NS + "title").split(" (")[0] for b in bands} == set(states)


def test_gallery_outlines_the_part_mask(flights):
    run = flights["full"]
    page = Page(write_report(run).read_text())
    cap = json.loads(sorted((run / "captures").glob("*.json"))[0].read_text())
    raw = cv2.imread(str(run / cap["image"]))
    mask = cv2.imread(str(run / cap["mask"]), cv2.IMREAD_GRAYSCALE) > 127
    shown = decode(page.imgs[0])
    assert shown.shape == raw.shape
    edge = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~cv2.erode(
        mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    diff = np.abs(shown.astype(int) - raw.astype(int)).sum(axis=2)
    far = ~cv2.dilate(mask.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    h, w = mask.shape
    far[h // 2 - 12:h // 2 + 13, w // 2 - 12:w // 2 + 13] = False  # the centre cross
    assert diff[edge].mean() > 60.0 > 5.0 * diff[far].mean()


def test_a_cut_short_run_gets_a_loud_banner_and_its_planned_parts(flights):
    run = flights["cut"]
    assert json.loads((run / "run.json").read_text())["complete"] is False
    html = write_report(run).read_text()
    page = Page(html)
    assert "incomplete" in page.ids and "complete: false" in html
    assert "summary.json is missing" in html
    assert page.rows["parts-table"] == 2 + 2  # headlight_l captured, headlight_r planned
    assert "not captured (no summary.json)" in html and "unknown" in html
    for el in svgs(html):
        assert el.tag == SVG_NS + "svg"


def test_truth_is_aligned_to_odometry_at_the_first_tick(flights):
    ticks = load_run(flights["full"]).ticks
    aligned = truth_in_odometry_frame(ticks)
    odo = np.array([t["pose_ned"][:2] for t in ticks])
    assert np.allclose(aligned[0], odo[0])
    drift = np.linalg.norm(aligned - odo, axis=1)
    assert drift.max() < 1.0  # default odometry drift over 40 s, not the 7 m between the frames


def _polygons(top: ET.Element) -> dict[str, np.ndarray]:
    """The top view's polygons by title: their SVG points (K, 2) in pixels."""
    return {g.findtext(SVG_NS + "title"): np.array([list(map(float, pt.split(","))) for pt in g.get("points").split()])
            for g in top.iter(SVG_NS + "polygon")}


def test_the_hull_estimate_is_logged_at_each_induction_and_drawn_beside_the_true_car(flights):
    run = load_run(flights["full"])
    inductions = {(e["t_s"], e["kind"]) for e in run.events if e["kind"] in ("induced", "reinduced")}
    hulls = logged_hulls(run.events)  # logged when a (re)induction changed the hull estimate
    assert hulls[0].cause == "induced" and len(hulls) >= 2 and all((h.t_s, h.cause) in inductions for h in hulls)
    # the placed template's hull points, in world NED (the library's members have 36-42)
    sizes = {len(load_template(n).hull_points_m) for n in load_mission()[1].induction.templates}
    assert all(h.points_ned_m.shape[1] == 3 and len(h.points_ned_m) in sizes for h in hulls)
    truth = true_car_outline(run, truth_to_odometry(run.ticks))
    true_area, true_centre = polygon_area_centroid(truth)
    area, centre = polygon_area_centroid(hulls[-1].outline_ne_m)
    assert abs(area - true_area) < 0.2 * true_area and np.linalg.norm(centre - true_centre) < 0.4
    html = write_report(run.path).read_text()
    polygons = _polygons(svgs(html)[0])
    last = next(v for k, v in polygons.items() if k.startswith("hull estimate (reinduced"))
    first = next(v for k, v in polygons.items() if k.startswith("first hull estimate (induced"))
    car = polygons["car (truth, aligned)"]
    assert len(last) == len(hulls[-1].outline_ne_m) and len(first) == len(hulls[0].outline_ne_m)
    # drawn at one scale on both axes: the areas on the page keep their ratio, the centres their distance
    px_area, px_centre = polygon_area_centroid(last)
    car_px_area, car_px_centre = polygon_area_centroid(car)
    assert px_area / car_px_area == pytest.approx(area / true_area, rel=0.02)
    px_per_m = np.sqrt(car_px_area / true_area)
    assert np.linalg.norm(px_centre - car_px_centre) / px_per_m == pytest.approx(
        np.linalg.norm(centre - true_centre), abs=0.02)
    assert 'id="hull-summary"' in html.replace("id='hull-summary'", 'id="hull-summary"')
    assert "[[" not in html  # the events table leaves the points out


def test_hull_events_of_a_hand_made_run(tmp_path):
    square = [[-2.0, -1.0, 0.0], [2.0, -1.0, 0.0], [2.0, 1.0, -1.5], [-2.0, 1.0, -1.5], [0.0, 0.0, -0.5]]
    with RunFolder(tmp_path / "h", mode="realtime", car="unknown", seed=0, perception="cnn") as run:
        run.event({"t_s": 1.0, "kind": "hull", "cause": "induced", "hull_world_m": square})
        run.event({"t_s": 1.5, "kind": "hull", "cause": "reinduced", "hull_world_m": [[0, 0, 0], [1, float("nan"), 0],
                                                                                     [1, 1, 0]]})
        run.event({"t_s": 2.0, "kind": "hull", "cause": "reinduced", "hull_world_m": [[0, 0, 0], [1, 0, 0]]})
        run.event({"t_s": 3.0, "kind": "hull", "cause": "reinduced",
                   "hull_world_m": [[n + 1.0, e, d] for n, e, d in square]})
        for i in range(3):
            run.tick({"t_s": float(i), "state": "SIDE_PBVS", "part": None, "pose_ned": [-5.0 + i, 0, -1, 0]})
    hulls = logged_hulls(load_run(tmp_path / "h").events)
    assert [h.t_s for h in hulls] == [1.0, 3.0]  # the NaN one and the two-point one are skipped
    assert polygon_area_centroid(hulls[0].outline_ne_m)[0] == pytest.approx(8.0)  # 4 m x 2 m seen from above
    html = write_report(tmp_path / "h").read_text()
    top = svgs(html)[0]
    styles = {g.findtext(SVG_NS + "title"): (g.get("stroke-dasharray"), g.get("fill-opacity"))
              for g in top.iter(SVG_NS + "polygon")}
    assert styles == {"hull estimate (reinduced, t 3.0 s)": (None, "0.25"),
                      "first hull estimate (induced, t 1.0 s)": ("4 3", "0")}  # no truth: a real flight
    assert "2 hull estimate(s) logged; the last covers 8.00 m&sup2;." in html


def test_a_folder_with_only_run_json_still_reports(tmp_path):
    RunFolder(tmp_path / "bare", mode="realtime", car="sedan", seed=3, perception="cnn", argv=["x"])
    for name in ("events.jsonl", "ticks.jsonl", "config.yaml"):
        (tmp_path / "bare" / name).unlink()
    html = write_report(tmp_path / "bare").read_text()
    page = Page(html)
    assert "incomplete" in page.ids
    assert "No tick was recorded" in html and "No capture in this run" in html
    assert "events.jsonl is missing" in html


def test_an_aborted_run_without_captures(tmp_path):
    with pytest.raises(RuntimeError):
        with RunFolder(tmp_path / "ab", mode="lockstep", car="van_a", seed=0, perception="oracle") as run:
            run.tick({"t_s": 0.0, "state": "TAKEOFF", "part": None, "pose_ned": [0, 0, 0, 0], "truth_ned": None,
                      "cmd": None, "cmd_raw": None, "feature_error": None, "clearance_m": None, "safety": []})
            run.tick({"t_s": 0.05, "state": "ABORT", "part": None, "pose_ned": [0, 0, -0.1, 0], "truth_ned": None,
                      "cmd": None, "cmd_raw": None, "feature_error": None, "clearance_m": None, "safety": []})
            raise RuntimeError("link lost")
    html = write_report(tmp_path / "ab").read_text()
    assert "aborted: RuntimeError: link lost" in html and 'class="banner aborted"' in html
    assert "runner_exception" in html


def test_malformed_files_are_named(tmp_path, flights):
    run = tmp_path / "bad"
    shutil.copytree(flights["full"], run)
    lines = (run / "events.jsonl").read_text().splitlines()
    lines[3] = lines[3][:10]
    (run / "events.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(RunFolderError, match=r"events.jsonl: line 4"):
        write_report(run)
    (run / "events.jsonl").write_text("\n".join(lines[:3] + lines[4:]) + "\n" + '{"t_s": 1.0, "ki')
    assert "torn last line" in write_report(run).read_text()
    (run / "run.json").write_text("{")
    with pytest.raises(RunFolderError, match="run.json: malformed JSON"):
        write_report(run)


def test_cli_report(flights, tmp_path, capsys):
    run = tmp_path / "copy"
    shutil.copytree(flights["full"], run)
    (run / "report.html").unlink(missing_ok=True)
    assert main(["report", str(run)]) == 0
    assert (run / "report.html").is_file() and "report.html" in capsys.readouterr().out
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "missing: no such run folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 2
    assert "run.json: not found" in capsys.readouterr().err


# --- plots -----------------------------------------------------------------------------------


@pytest.mark.parametrize("lo,hi", [(0.0, 1.0), (-3.2, 41.7), (0.001, 0.0042), (-1e4, 5e4), (7.0, 7.5)])
def test_nice_ticks_cover_the_range_with_round_steps(lo, hi):
    t = nice_ticks(lo, hi)
    steps = np.diff(t)
    assert 3 <= len(t) <= 11 and np.allclose(steps, steps[0])
    mant = steps[0] / 10 ** np.floor(np.log10(steps[0]))
    assert any(np.isclose(mant, m) for m in (1, 2, 5, 10))
    assert lo <= t[0] < lo + steps[0] and hi - steps[0] < t[-1] <= hi + 1e-9


def test_state_bands_are_contiguous_runs():
    b = state_bands([0, 1, 2, 3, 4], ["A", "A", "B", "B", "A"], [None, None, "p", "q", None])
    assert [(x.label, x.note, x.x0, x.x1) for x in b] == [("A", "", 0, 2), ("B", "p", 2, 3), ("B", "q", 3, 4),
                                                          ("A", "", 4, 4)]


def test_nan_breaks_a_line_and_text_is_escaped():
    svg = time_plot([Series((0, 1, 2, 3, 4), (0, 1, float("nan"), 2, 3), "a<b & c")], "t <&>", "y")
    root = ET.fromstring(svg)
    assert len(list(root.iter(SVG_NS + "polyline"))) == 2
    assert root.findtext(SVG_NS + "title") == "t <&>"


def test_top_view_has_equal_scale():
    svg = top_view([Series((0.0, 10.0), (0.0, 2.0), "path")])
    pts = ET.fromstring(svg).find(SVG_NS + "polyline").get("points").split()
    (x0, y0), (x1, y1) = [tuple(map(float, p.split(","))) for p in pts]
    assert np.isclose((x1 - x0) / 10.0, (y0 - y1) / 2.0, rtol=5e-3)  # pixels are written to 0.1 px


def test_convex_hull_2d():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (200, 2))
    pts = np.vstack([pts, [[-2, -2], [2, -2], [2, 2], [-2, 2]]])
    hull = convex_hull_2d(pts)
    assert sorted(map(tuple, hull)) == [(-2, -2), (-2, 2), (2, -2), (2, 2)]
