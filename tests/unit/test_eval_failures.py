"""Why a part did not converge (app/evaluation/eval_failures.py) and the evaluation's report.html (app/evaluation/eval_report.py)."""

import json
import xml.etree.ElementTree as ET

from app.evaluation.eval_failures import failures
from app.evaluation.eval_report import convergence_plot, render_eval_report
from app.evaluation.eval_stats import aggregate


def _folder(tmp_path, name, events, ticks=()):
    d = tmp_path / name
    d.mkdir()
    (d / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    (d / "ticks.jsonl").write_text("".join(json.dumps(t) + "\n" for t in ticks) + '{"t_s": 9, "sta')  # cut mid-line
    (d / "last_views").mkdir()
    for part in ("mirror_l", "wheel_lf", "headlight_l", "headlight_r"):
        (d / "last_views" / f"{part}.png").write_bytes(b"png")
    return d


def _part(name, converged=False, captured=False, **kw):
    return {"name": name, "converged": converged, "captured": captured, "area_pct": kw.get("area", 0.0),
            "area_target_pct": 1.0, "measured_area_pct": kw.get("measured"), "centroid_offset": 0.02,
            "image": f"captures/01_{name}.png" if captured else None}


def test_each_failure_is_named_by_the_stage_that_explains_it(tmp_path):
    induced = [{"kind": "stereo_view"}, {"kind": "stereo_view"}, {"kind": "induced"},
               {"kind": "part_skipped", "part": "wheel_lf", "reason": "side"},
               {"kind": "part_skipped", "part": "headlight_l", "reason": "part"},
               {"kind": "part_skipped", "part": "headlight_r", "reason": "part"}]
    ticks = [{"state": "PART_IBVS", "part": "headlight_l", "feature_error": None},
             {"state": "PART_IBVS", "part": "headlight_r", "feature_error": 0.3}]
    d = _folder(tmp_path, "a", induced, ticks)
    run = {"run_dir": str(d), "outcome": "completed",
           "parts": [_part("mirror_l", captured=True, area=0.4, measured=1.0), _part("wheel_lf"),
                     _part("headlight_l"), _part("headlight_r"), _part("mirror_r"), _part("wheel_rf", converged=True)]}
    got = {f["part"]: f for f in failures(run)}
    assert {p: f["stage"] for p, f in got.items()} == {
        "mirror_l": "wrong mask", "wheel_lf": "side navigation", "headlight_l": "part never seen",
        "headlight_r": "timeout", "mirror_r": "not reached"}
    assert "measured at 1.00 %" in got["mirror_l"]["detail"] and "true area 0.40 %" in got["mirror_l"]["detail"]
    assert got["wheel_lf"]["image"] == str(d / "last_views" / "wheel_lf.png") and got["wheel_lf"]["mask"] is None
    assert got["mirror_l"]["image"] is None  # its capture file is not in this fake folder


def test_no_induction_is_no_car_found_or_alignment(tmp_path):
    parts = [_part("wheel_lf")]
    blind = _folder(tmp_path, "blind", [{"kind": "stereo_view"}])
    misaligned = _folder(tmp_path, "mis", [{"kind": "stereo_view"}, {"kind": "stereo_view"},
                                           {"kind": "induction_failed"}])
    assert failures({"run_dir": str(blind), "parts": parts})[0]["stage"] == "no car found"
    assert failures({"run_dir": str(misaligned), "parts": parts})[0]["stage"] == "alignment"
    assert failures({"run_dir": str(blind), "parts": [_part("wheel_lf", converged=True)]}) == []


def test_the_report_is_one_valid_page_with_table_6_the_plot_and_the_failures(tmp_path):
    d = _folder(tmp_path, "nominal-run", [{"kind": "stereo_view"}])
    runs = [{"car": "sedan", "seed": 0, "variant": "nominal", "run_dir": str(d), "outcome": "completed",
             "collisions": 0, "min_clearance_m": 0.3, "mission_time_s": 100.0,
             "parts": [_part("wheel_lf"), _part("mirror_l", converged=True, area=1.0)]}]
    summary = {"runs": runs, "variants": {"nominal": aggregate(runs)}, "command": "mavinspect eval --out X",
               "perception": "oracle", "cars": ["sedan"], "seeds": [0], "completed_runs": 1, "crashed_runs": 0,
               "inert_ablations": {"no-side-ibvs": "the mission gives no side a car_mask_target"}}
    html = render_eval_report(summary, tmp_path)
    assert "88.54" in html and "Ours: nominal" in html and "no car found" in html
    assert 'src="nominal-run/last_views/wheel_lf.png"' in html and "car_mask_target" in html
    svg = convergence_plot(summary["variants"])
    ET.fromstring(svg)  # well-formed
    assert "nominal" in svg
