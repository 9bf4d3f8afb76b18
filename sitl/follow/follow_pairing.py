"""How far the pose the app paired with each frame is from the pose ``sim follow`` rendered it from.

``python -m sitl.follow.follow_pairing FRAMES_LOG RUN_DIR`` reads ``sim follow --frames-log``'s lines (per
published frame: the pose it was rendered from, the autopilot's estimate at that moment, when the
pose arrived and when the frame went out) and the run's ``ticks.jsonl`` (per tick: the frame index
the mission saw and ``pose_at_capture``, the odometry the app paired with it), and prints, over the
ticks that saw a frame:

- ``rendered``: pose_at_capture against the pose the frame shows (the truth when follow had it);
- ``estimate``: pose_at_capture against the autopilot's estimate when the frame was rendered, i.e.
  the app's own pairing error (the odometry is that estimate);
- the age of the pose at publish (follow starved or late).

Used for the figures of docs/autopilots.md (issue 16).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def _errors(pairs: list[tuple[np.ndarray, np.ndarray]]) -> dict:
    if not pairs:
        return {"ticks": 0}
    d = np.array([a - b for a, b in pairs])
    pos = np.linalg.norm(d[:, :3], axis=1)
    yaw = np.degrees(np.abs((d[:, 3] + np.pi) % (2 * np.pi) - np.pi))
    return {"ticks": len(pairs),
            "position_m": dict(zip(("p50", "p90", "max"), np.percentile(pos, [50, 90, 100]).round(3).tolist())),
            "yaw_deg": dict(zip(("p50", "p90", "max"), np.percentile(yaw, [50, 90, 100]).round(2).tolist())),
            "mean_ned_m": d[:, :3].mean(axis=0).round(3).tolist()}


def pairing_report(frames: list[dict], ticks: list[dict]) -> dict:
    """The figures above from the parsed frames log and ticks (see the module docstring)."""
    by_index = {f["index"]: f for f in frames}
    rendered, estimate = [], []
    for t in ticks:
        f = by_index.get(t.get("frame_index"))
        if f is None or t.get("pose_at_capture") is None:
            continue
        app = np.array(t["pose_at_capture"], float)
        rendered.append((app, np.array(f["body_ned"] + [f["yaw_rad"]], float)))
        if "estimate_ned" in f:
            estimate.append((app, np.array(f["estimate_ned"] + [f["estimate_yaw_rad"]], float)))
    age = np.array([f["published_s"] - f["pose_received_s"] for f in frames]) if frames else np.zeros(0)
    return {"rendered": _errors(rendered), "estimate": _errors(estimate),
            "pose_age_at_publish_ms": (dict(zip(("p50", "p90", "max"),
                                                (np.percentile(age, [50, 90, 100]) * 1000).round(1).tolist()))
                                       if age.size else None),
            "sources": sorted({f.get("source", "estimate") for f in frames})}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl.follow.follow_pairing", description=__doc__.splitlines()[0])
    p.add_argument("frames_log", type=Path, help="sim follow --frames-log FILE")
    p.add_argument("run_dir", type=Path, help="the fly run folder (its ticks.jsonl)")
    args = p.parse_args(argv)
    print(json.dumps(pairing_report(_read_jsonl(args.frames_log), _read_jsonl(args.run_dir / "ticks.jsonl")),
                     indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
