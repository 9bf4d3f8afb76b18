"""Reading a run folder (the shared contract, app/report/runlog.py) for the report and the replay.

``load_run(run_dir) -> RunData`` reads run.json, summary.json, events.jsonl,
ticks.jsonl and the captures once; a torn last JSONL line (a killed run) is a
note, anything else malformed is a :class:`RunFolderError` naming the file
(and line). The helpers below turn the logged ticks into what the report draws:
columns, the truth in the odometry's frame, the simulated car's outline, the
logged hull estimate, the capture positions and the per-part rows.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml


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


def column(ticks: list[dict], key: str, index: int | None = None) -> list[float]:
    out = []
    for t in ticks:
        v = t.get(key)
        if index is not None:
            v = v[index] if isinstance(v, (list, tuple)) and len(v) > index else None
        out.append(float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else float("nan"))
    return out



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


@dataclass(frozen=True, eq=False)
class LoggedHull:
    """One hull estimate the runner logged (app/drivers/mission_tick.py ``HullLog``): its time, what changed
    it (``induced``, ``reinduced``), its points (M, 3) world NED and their top-view outline (K, 2) (n, e)."""

    t_s: float
    cause: str
    points_ned_m: np.ndarray
    outline_ne_m: np.ndarray


def _hull_points(h) -> np.ndarray | None:
    if not isinstance(h, list) or len(h) < 3:
        return None
    try:
        pts = np.asarray(h, float)[:, :3]
    except (ValueError, IndexError, TypeError):
        return None
    return pts if pts.ndim == 2 and pts.shape[1] == 3 and np.all(np.isfinite(pts)) else None


def logged_hulls(events: list[dict]) -> list[LoggedHull]:
    """Every hull estimate in the events (``hull_world_m``, (M, 3) NED), in log order; malformed ones skipped."""
    out = []
    for e in events:
        pts = _hull_points(e.get("hull_world_m"))
        if pts is not None:
            out.append(LoggedHull(float(e.get("t_s") or 0.0), str(e.get("cause") or e.get("kind")), pts,
                                  convex_hull_2d(pts[:, :2])))
    return out


def logged_hull(events: list[dict]) -> np.ndarray | None:
    """The last hull estimate logged by the runner (``hull_world_m``, (M, 3) NED), if any."""
    hulls = logged_hulls(events)
    return hulls[-1].points_ned_m if hulls else None


def polygon_area_centroid(ring: np.ndarray) -> tuple[float, np.ndarray]:
    """Area (m^2) and centroid of a simple polygon (K, 2), by the shoelace formula."""
    x, y = np.asarray(ring, float).T
    cross = x * np.roll(y, -1) - np.roll(x, -1) * y
    area = 0.5 * float(np.sum(cross))
    if abs(area) < 1e-12:
        return 0.0, np.asarray(ring, float).mean(axis=0)
    c = np.array([np.sum((x + np.roll(x, -1)) * cross), np.sum((y + np.roll(y, -1)) * cross)]) / (6.0 * area)
    return abs(area), c


def truth_to_odometry(ticks: list[dict]):
    """``(N, 2) truth (n, e) -> (N, 2) in the odometry's frame``, the two frames aligned at the first
    tick where both are finite (the simulator's truth is in its own world, odometry starts at its own
    origin), so the gap between the curves is the odometry's drift. None without truth."""
    odo = np.c_[column(ticks, "pose_ned", 0), column(ticks, "pose_ned", 1), column(ticks, "pose_ned", 3)]
    tru = np.c_[column(ticks, "truth_ned", 0), column(ticks, "truth_ned", 1), column(ticks, "truth_ned", 3)]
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
    return None if f is None else f(np.c_[column(ticks, "truth_ned", 0), column(ticks, "truth_ned", 1)])


def true_car_outline(run: RunData, to_odometry) -> np.ndarray | None:
    """The simulated car's footprint (n, e) in the odometry's frame, from its shipped model; None for a
    car the simulator does not know (or a real flight)."""
    try:
        from sitl.cars.car import build_car, load_car  # only for simulated runs
        hull = build_car(load_car(str(run.run.get("car")))).hull_points_car_m
    except (ImportError, OSError, ValueError, KeyError):
        return None
    n, e, yaw = (list(run.run.get("car_pose") or []) + [0.0, 0.0, 0.0])[:3]
    c, s = np.cos(yaw), np.sin(yaw)
    ne = hull[:, :2] @ np.array([[c, -s], [s, c]]).T + [n, e] - np.asarray(truth_origin_ne(run, read_config(run.path)))
    return to_odometry(convex_hull_2d(ne))


def capture_ne(cap: dict, ticks: list[dict]) -> tuple[float, float] | None:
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


def read_config(run_dir: Path) -> dict:
    """config.yaml as a mapping, or {} when it is missing or malformed (the report only reads hints)."""
    try:
        cfg = yaml.safe_load((Path(run_dir) / "config.yaml").read_text()) or {}
    except (OSError, yaml.YAMLError):
        return {}
    return cfg if isinstance(cfg, dict) else {}


def logged_plan(cfg: dict) -> dict | None:
    """The mission plan a runner logged: ``mission.plan`` (app/drivers/lockstep.py) or ``mission_plan``
    (app/cli/mission_cmd.py)."""
    m = cfg.get("mission")
    plan = m.get("plan") if isinstance(m, dict) else None
    plan = plan if isinstance(plan, dict) else cfg.get("mission_plan")
    return plan if isinstance(plan, dict) else None


def logged_mission_config(cfg: dict) -> dict | None:
    """The MissionConfig a runner logged: ``mission.config``, or ``mission`` itself when it holds one."""
    m = cfg.get("mission")
    if not isinstance(m, dict):
        return None
    if "plan" in m or "config" in m or "file" in m:
        return m.get("config") if isinstance(m.get("config"), dict) else None
    return m


def truth_origin_ne(run: RunData, cfg: dict) -> tuple[float, float]:
    """Where the logged truth frame's origin lies in the simulator's world (n, e): real-time runs
    (app/cli/mission_cmd.py, its truth app/sim/sim_truth.py's) log the truth relative to the drone's first true position, the start
    ``start_ned_yaw_rad``; lockstep runs log the simulator's world itself."""
    start = cfg.get("start_ned_yaw_rad")
    if run.run.get("mode") == "realtime" and isinstance(start, list) and len(start) >= 2:
        return float(start[0]), float(start[1])
    return 0.0, 0.0


def planned_parts(run_dir: Path) -> list[tuple[str, float | None]]:
    """(part, A*) of the mission plan logged in config.yaml, if it is there."""
    plan = logged_plan(read_config(run_dir)) or {}
    try:
        return [(str(p["name"]), p.get("area_pct")) for s in plan.get("sides") or [] for p in (s.get("parts") or [])]
    except (KeyError, TypeError, AttributeError):
        return []
