"""``mavinspect autopilot start px4-sih|ardupilot --dir DIR``: a real autopilot's SITL and its camera, in one command.

It starts the SITL build named by configuration (sitl/autopilot/autopilot_builds.py ``locate``: the folder
``MAVINSPECT_PX4_SITL`` / ``MAVINSPECT_ARDUPILOT_SITL`` names, else ``../shared/autopilots/<folder>``
beside the repository; a clear one-line error naming the path and the variable when it is not there),
waits until it is ready, then starts ``mavinspect sim follow`` on its ground-station link (the car
rendered from the pose the autopilot reports, served as MJPEG), prints the exact ``mavinspect fly``
command to run next, and waits. Ctrl-C, SIGTERM or SIGHUP (or either child ending) stops both.

Under DIR: ``<name>/`` the autopilot's workdir (its own log, ``px4.log`` or ``sitl.log``, its pid file,
parameters and flight logs), ``<name>-build/`` the scratch folder its ``run`` is called from,
``follow.log``, and while both run ``autopilot.pid`` and ``follow.pid`` (removed once each is stopped).

Invariant: every process this command started is stopped before it returns, whatever ended it (a
signal, a child's death, an error while starting): the follow child (its own session, so the
terminal's Ctrl-C reaches only us) by SIGINT, then SIGTERM, then SIGKILL; the autopilot by its
build's stop (sitl/autopilot/px4_build.py, sitl/autopilot/ardupilot_build.py: SIGTERM, then SIGKILL). Signals are ignored
while they are being stopped, so a second Ctrl-C cannot leave one behind. Only a SIGKILL of this
command itself can; the pid files say what to kill then.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import time
from pathlib import Path

FOLLOW_START_TIMEOUT_S = 90.0  # MuJoCo, the car scene and the renderer start in ~5-20 s on a busy machine
POLL_S = 0.5
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class AutopilotCommandError(ValueError):
    """The command cannot run; the message says why (the CLI prints it, exit code 2)."""


def add_parser(sub) -> None:
    """``mavinspect autopilot start ...`` on the CLI's subparsers (app/cli/cli.py)."""
    ap = sub.add_parser("autopilot", help="a real autopilot's SITL build and `sim follow`, for a dry run of `fly`")
    apsub = ap.add_subparsers(dest="autopilot_command", metavar="SUBCOMMAND", required=True)
    p = apsub.add_parser("start", help="start the SITL build and `sim follow`, print the `mavinspect fly` to run; "
                                       "Ctrl-C stops both")
    p.add_argument("autopilot", choices=("px4-sih", "ardupilot"))
    p.add_argument("--dir", required=True, metavar="DIR", help="logs, pid files and the autopilot's workdir go here")
    p.add_argument("--car", default="sedan", help="shipped car name or car YAML path (default sedan)")
    p.add_argument("--car-at", default="7,0,0", metavar="N,E,YAW_DEG",
                   help="where the car stands in the autopilot's local NED frame (default 7,0,0: ahead of it)")
    p.add_argument("--video-port", type=int, default=8554, help="follow's MJPEG port (default 8554)")
    p.add_argument("--truth-port", type=int, default=8555,
                   help="follow's ground-truth stream (for `fly --truth URL --perception oracle` and scoring; "
                        "default 8555)")
    p.add_argument("--seed", type=int, default=0, help="follow's scene (ground colours), as `mavinspect sim --seed`")
    p.add_argument("--config", metavar="FILE", help="simulator YAML for `sim follow` (default: config/sim.yaml)")
    p.add_argument("--wait", type=int, default=None, metavar="S",
                   help="seconds to wait for the autopilot to be ready (default 60 for PX4, 120 for ArduPilot)")
    p.set_defaults(func=cmd_autopilot_start)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def fly_command(name: str, video_port: int) -> str:
    """The ``mavinspect fly`` to run against what this command started."""
    from sitl.autopilot.autopilot_builds import BUILDS, OFFBOARD_PORT, ROOT

    config = ROOT / BUILDS[name].fly_config
    with contextlib.suppress(ValueError):
        config = config.relative_to(Path.cwd())
    return (f"mavinspect fly --connect udpin://0.0.0.0:{OFFBOARD_PORT} --video http://127.0.0.1:{video_port}/video "
            f"--mjpeg --config {config}")


def _start_autopilot(name: str, folder: Path, workdir: Path, wait_s: int | None):
    """The build's starter, started (it refuses while the ports are taken); ``stop()`` it in any case."""
    if name == "px4-sih":
        from sitl.autopilot.px4_build import READY_WAIT_S, Px4Sitl

        sitl = Px4Sitl(folder, workdir)
        wait = READY_WAIT_S if wait_s is None else wait_s
    else:
        from sitl.autopilot.ardupilot_build import READY_WAIT_S, ArduPilotSitl

        sitl = ArduPilotSitl(folder, workdir, port_wait_s=0.0)  # ports taken: refuse at once, do not wait
        wait = READY_WAIT_S if wait_s is None else wait_s
    return sitl, wait


def _follow_child(args, log_path: Path):
    """``mavinspect sim follow`` on the autopilot's ground-station link, as a child in its own session."""
    from sitl.autopilot.autopilot_builds import GCS_PORT

    from app.cli.mission_cmd import ChildProcess

    cmd = [sys.executable, "-m", "app.cli", "sim", "follow", "--mavlink", f"udpin:0.0.0.0:{GCS_PORT}",
           "--car", str(Path(args.car).resolve()) if args.car.endswith((".yaml", ".yml")) else args.car,
           f"--car-at={args.car_at}", "--video-port", str(args.video_port), "--seed", str(args.seed),
           "--truth", str(args.truth_port), "--events", str(log_path.with_name("follow_events.jsonl"))]  # the child runs in the repository root
    if args.config:
        cmd += ["--config", str(Path(args.config).resolve())]
    return ChildProcess(cmd, log_path)  # its start waits for follow's ready line; stop: SIGINT, SIGTERM, SIGKILL


def cmd_autopilot_start(args) -> int:
    from sitl.autopilot.autopilot_builds import BUILDS, locate, tcp_port_taken

    from app.cli.cli import parse_floats

    build = BUILDS[args.autopilot]
    folder, why = locate(args.autopilot)
    if folder is None:
        raise AutopilotCommandError(why)
    parse_floats(args.car_at, 3, "--car-at")  # a bad value fails here, not in the child
    for flag, port in (("--video-port", args.video_port), ("--truth-port", args.truth_port)):
        if tcp_port_taken(port):
            raise AutopilotCommandError(f"{flag}: TCP port {port} is already in use (another `sim follow` or "
                                        "`sim serve`?); give another one")
    out = Path(args.dir).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    sitl, wait_s = _start_autopilot(args.autopilot, folder, out / args.autopilot, args.wait)
    follow = _follow_child(args, out / "follow.log")
    pid_files = {"autopilot": out / "autopilot.pid", "follow": out / "follow.pid"}
    old = {s: signal.signal(s, _raise_interrupt) for s in STOP_SIGNALS}
    ended = "stopped"
    try:
        print(f"mavinspect autopilot: starting {build.title} from {folder} (up to {wait_s} s) ...", flush=True)
        try:
            sitl.start(wait_s)
        except RuntimeError as exc:
            raise AutopilotCommandError(f"{build.title} did not start: {exc}") from None
        pid_files["autopilot"].write_text(f"{sitl.pid}\n")
        print(f"mavinspect autopilot: {build.title} ready, pid {sitl.pid}, log {sitl.log_path}", flush=True)
        try:
            follow.start(FOLLOW_START_TIMEOUT_S)
        except ValueError as exc:  # mission_cmd.MissionCommandError: exited or not ready, with its log's tail
            raise AutopilotCommandError(f"`sim follow` did not start (log {follow.log_path}): {exc}") from None
        pid_files["follow"].write_text(f"{follow.proc.pid}\n")
        print(f"mavinspect autopilot: sim follow pid {follow.proc.pid}, car {args.car!r} at {args.car_at}, "
              f"video http://127.0.0.1:{args.video_port}/video, log {follow.log_path}", flush=True)
        print(f"next, in another terminal:\n  {fly_command(args.autopilot, args.video_port)}\n"
              f"  (a dry run scored by follow's ground truth: add --truth http://127.0.0.1:{args.truth_port}/truth "
              f"--truth-events {out / 'follow_events.jsonl'}, and --perception oracle for ground-truth perception)\n"
              "Ctrl-C here stops both", flush=True)
        while True:
            if not sitl.alive():
                ended = f"{build.title} exited (see {sitl.log_path})"
                break
            if follow.proc.poll() is not None:
                ended = f"`sim follow` exited with code {follow.proc.returncode} (see {follow.log_path})"
                break
            time.sleep(POLL_S)
    except KeyboardInterrupt:
        pass
    finally:
        for s in STOP_SIGNALS:  # nothing may interrupt the stopping
            signal.signal(s, signal.SIG_IGN)
        try:
            with contextlib.suppress(Exception):
                follow.stop()
            sitl.stop()
            for path in pid_files.values():
                path.unlink(missing_ok=True)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    print(f"mavinspect autopilot: {ended}; both stopped (logs in {out})", file=sys.stderr, flush=True)
    return 0 if ended == "stopped" else 1


__all__ = ["add_parser", "cmd_autopilot_start", "fly_command", "AutopilotCommandError"]
