"""The verdict of a replay (app/drivers/replay.py): where the replayed mission agrees with the recording.

:func:`compare` takes the per-tick (recorded tick, replayed ``TickResult``) pairs and counts the
ticks whose state and part agree, the mission's commands equal within :data:`COMMAND_TOL` (the
recorded ``cmd_raw``, before the safety filter; else ``cmd``), the filtered commands (``cmd``, what
went to the vehicle) equal within it, and the stretches where they diverge; :func:`replay_notes` says what limits the fidelity for the run, and
:func:`format_summary` is the printed summary.
"""

from __future__ import annotations

import numpy as np

COMMAND_TOL = 1e-6  # commands equal within this (m/s, rad/s) count as agreeing
MAX_STRETCHES = 20


def _cmd(v) -> np.ndarray | None:
    return None if v is None else np.asarray(v, float)


def _diff(recorded, replayed) -> np.ndarray | None:
    """|recorded - replayed| per axis; inf where one of them has no command; None where neither has."""
    recorded = _cmd(recorded)
    replayed = None if replayed is None else replayed.as_array()
    if (recorded is None) != (replayed is None):
        return np.full(4, np.inf)
    return None if recorded is None else np.abs(recorded - replayed)


def _agreement(diffs: list, prefix: str = "") -> dict:
    d = np.asarray(diffs) if diffs else np.zeros((0, 4))
    finite = np.where(np.isfinite(d), d, np.nan)
    return {f"{prefix}command_presence_mismatches": int(np.sum(~np.isfinite(d[:, 0]))) if len(d) else 0,
            f"{prefix}command_max_abs_diff": [float(np.nanmax(finite[:, i])) if np.isfinite(finite[:, i]).any()
                                              else 0.0 for i in range(4)],
            f"{prefix}commands_agree": int(np.sum(np.all(d <= COMMAND_TOL, axis=1))) if len(d) else 0,
            f"{prefix}ticks_with_command": len(d)}


def compare(rows) -> dict:
    """Agreement of states/parts, of the mission's and the filtered commands, and the stretches where the
    replay diverged."""
    agree_state, stretches, first, diffs, filtered = 0, [], None, [], []
    for tick, result in rows:
        out = result.out
        rec, rep = (tick.get("state"), tick.get("part")), (out.state, out.part)
        same = rec == rep
        agree_state += same
        for into, recorded, replayed in ((diffs, tick.get("cmd_raw", tick.get("cmd")), out.command),
                                         (filtered, tick.get("cmd"), result.command)):
            d = _diff(recorded, replayed)
            if d is not None:
                into.append(d)
        if not same:
            if first is None:
                first = {"t_s": tick["t_s"], "recorded": list(rec), "replayed": list(rep)}
            if stretches and stretches[-1]["open"]:
                stretches[-1]["t1_s"] = tick["t_s"]
            elif len(stretches) < MAX_STRETCHES:
                stretches.append({"t0_s": tick["t_s"], "t1_s": tick["t_s"], "recorded": list(rec),
                                  "replayed": list(rep), "open": True})
        elif stretches:
            stretches[-1]["open"] = False
    for s in stretches:
        s.pop("open")
    n = len(rows)
    return {"ticks": n, "states_agree": agree_state, "state_agreement": agree_state / n if n else 0.0,
            "first_divergence": first, "divergent_stretches": stretches,
            **_agreement(diffs), **_agreement(filtered, "filtered_")}


def replay_notes(run, result: dict) -> list[str]:
    """What limits the replay's fidelity for this run."""
    notes = []
    if result.get("noise_overrides"):
        notes.append(f"the oracle's noise was changed from the recording's ({result['noise_overrides']}): "
                     "divergence is expected")
    if run.run.get("mode") == "realtime" and result["frame_source"] == "stamps":
        notes.append("real-time run whose ticks do not record frame_index (and frame_stamp_s): frames are "
                     "paired by their video stamps with a fixed latency, not as the runner delivered them "
                     "(newest frame wins, variable inference time); expect divergence")
    if result.get("telemetry_source") == "inferred":
        notes.append("ticks do not record the telemetry the safety filter read (velocity, ranges): the "
                     "replayed filter brakes on nothing and floors on odometry, so filtered commands may differ")
    if result["vehicle_source"] == "inferred":
        notes.append("vehicle status inferred from the recorded states and odometry (ticks do not record it)")
    if run.cut_short:
        notes.append("the run was cut short: its last ticks may be missing")
    return notes


def format_summary(r: dict) -> str:
    """The printed summary of a replay."""
    lines = [f"replay of {r['run_dir']} with {r['perception']} perception"
             + (" (the run was CUT SHORT: run.json complete=false)" if r["cut_short"] else ""),
             f"  {r['ticks']} ticks; state agreement {100 * r['state_agreement']:.1f} % "
             f"({r['states_agree']}/{r['ticks']}); commands equal (within {COMMAND_TOL:g}) on "
             f"{r['commands_agree']} of {r['ticks_with_command']} ticks with a command; after the safety filter "
             f"on {r['filtered_commands_agree']} of {r['filtered_ticks_with_command']}",
             f"  frames paired by {r['frame_source']}, vehicle status {r['vehicle_source']}, "
             f"pose at capture {r['pose_at_capture_source']}, telemetry {r.get('telemetry_source', 'inferred')}",
             "  max |command difference| fwd/right/down/yaw_rate: "
             + " / ".join(f"{v:.3g}" for v in r["command_max_abs_diff"]),
             f"  captures recorded {r['recorded_captures']}, replayed {r['replayed_captures']}",
             f"  final state recorded {r['recorded_final_state']}, replayed {r['replayed_final_state']}"]
    fd = r["first_divergence"]
    lines.append("  no divergence of state or part" if fd is None else
                 f"  first divergence at t={fd['t_s']:.2f} s: recorded {fd['recorded']}, replayed {fd['replayed']}")
    for s in r["divergent_stretches"][:5]:
        lines.append(f"    {s['t0_s']:.2f}-{s['t1_s']:.2f} s: recorded {s['recorded']} vs replayed {s['replayed']}")
    lines += [f"  note: {n}" for n in r.get("notes", [])]
    lines.append(f"  wrote {r.get('replay_json')}")
    return "\n".join(lines)
