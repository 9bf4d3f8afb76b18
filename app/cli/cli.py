"""The ``mavinspect`` command line.

Every command turns bad input into one clear line on stderr and exit code 2
(or 1 when a run fails), never a traceback: ``ConfigError`` names the file and
key, ``ValueError`` the value, ``OSError`` the resource (e.g. a port in use).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from config import ConfigError

from app.cli.cli_values import (ORACLE_OPTIONS, UsageError, add_oracle_options as _add_oracle_options,  # noqa: F401
                                oracle_noise as _oracle_noise, oracle_overrides, parse_floats)


def _sim_config(args):
    from config import load_sim_config

    return load_sim_config(getattr(args, "config", None))


# --- command handlers (imports are lazy so `mavinspect --help` is instant) -------------------


def cmd_sim_snapshot(args) -> int:
    from sitl.render.snapshot import write_snapshot

    pose = parse_floats(args.pose, 4, "--pose")
    out = write_snapshot(args.car, pose, Path(args.out), overlay=args.overlay, sim_cfg=_sim_config(args))
    print(f"wrote {out}")
    return 0


def cmd_sim_serve(args) -> int:
    from sitl.mavlink.serve import serve

    start = parse_floats(args.start, 3, "--start")
    return serve(args.car, start, seed=args.seed, sim_cfg=_sim_config(args), args=args)


def cmd_sim_follow(args) -> int:
    from sitl.follow.follow import follow_main

    car_at = parse_floats(args.car_at, 3, "--car-at")
    return follow_main(args.mavlink, args.car, car_at, sim_cfg=_sim_config(args), args=args)


def cmd_sim_bench(args) -> int:
    from app.video.video import OpenCvVideoSource
    from sitl.physics.bench import bench_main

    return bench_main(args.car, seconds=args.seconds, seed=args.seed, sim_cfg=_sim_config(args),
                      video_source_factory=OpenCvVideoSource, video_seconds=args.video_seconds)


def cmd_sim_mission(args) -> int:
    import inspect

    from app.cli import mission_cmd

    args.oracle_noise = _oracle_noise(args) if oracle_overrides(args) else None
    if args.oracle_noise is not None and "noise" not in inspect.signature(mission_cmd.perception_factory).parameters:
        given = next(o for o in ORACLE_OPTIONS if getattr(args, o[2:].replace("-", "_")) is not None)
        raise UsageError(f"{given}: the real-time `mavinspect sim` does not pass the oracle's noise on yet "
                         "(app/cli/mission_cmd.py); `mavinspect eval` takes it")
    return mission_cmd.cmd_sim(args)


def cmd_fly(args) -> int:
    from app.cli.mission_cmd import cmd_fly as fly

    return fly(args)


def cmd_report(args) -> int:
    from app.report.report import write_report

    print(f"wrote {write_report(Path(args.run_dir))}")
    return 0


def cmd_replay(args) -> int:
    from app.drivers.replay import replay_run
    from app.drivers.replay_compare import format_summary

    result = replay_run(Path(args.run_dir), perception=args.perception, out_dir=args.out,
                        noise_overrides=oracle_overrides(args), fusion=args.fusion,
                        perception_config=args.perception_config)
    print(format_summary(result))
    return 0


def cmd_dataset_synth(args) -> int:
    from sitl.datagen.dataset import synth_main

    return synth_main(args)


def cmd_train(args) -> int:
    from perception.train.cli import train_main

    return train_main(args)


def cmd_eval(args) -> int:
    from app.cli.eval_cli import cmd_eval as run

    return run(args, _oracle_noise(args))


def cmd_faults(args) -> int:
    from app.faults.faults import cmd_faults as run

    return run(args)


def cmd_bench_perception(args) -> int:
    from perception.bench import bench_main

    return bench_main(args)


def cmd_eval_perception(args) -> int:
    from perception.evaluate import eval_main

    return eval_main(args)


# --- parser --------------------------------------------------------------------------------


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="simulator YAML (default: config/sim.yaml)")


def _add_cnn_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fusion", choices=("on", "off"), default=None,
                   help="CNN perception: multiview fusion of the part probabilities (default: config/perception.yaml)")
    p.add_argument("--perception-config", metavar="FILE", default=None,
                   help="CNN perception YAML: arch, weights_dir, threads (default: config/perception.yaml)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mavinspect", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    sim = sub.add_parser("sim", help="the built-in simulator (and, with no subcommand, the mission)")
    sim.set_defaults(func=cmd_sim_mission)
    sim.add_argument("--car", default="sedan", help="shipped car name or car YAML path")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--perception", choices=("oracle", "cnn"), default="oracle",
                     help="ground-truth oracle from the simulator (default) or the CNNs")
    sim.add_argument("--out", metavar="DIR", help="run folder (default runs/YYYYmmdd-HHMMSS-<car>-s<seed>/)")
    sim.add_argument("--config", metavar="FILE", help="simulator YAML (default: config/sim.yaml)")
    sim.add_argument("--mission", metavar="FILE", help="mission YAML (default: config/missions/car_inspection.yaml)")
    sim.add_argument("--start", default=None, metavar="N,E,YAW_DEG",
                     help="the drone's start, local NED metres from the car's centre, yaw in degrees "
                          "(default: drawn from --seed)")
    sim.add_argument("--sim-faults", default=None, metavar="FILE.json",
                     help="faults for the simulator to inject into its video stream, read from FILE as it "
                          "changes (the real-time fault matrix writes it; sitl/video/video_faults.py)")
    _add_oracle_options(sim)
    _add_cnn_options(sim)
    simsub = sim.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")

    p = simsub.add_parser("snapshot", help="write what the drone's camera sees at a pose")
    p.add_argument("--car", default="sedan", help="shipped car name or car YAML path")
    p.add_argument("--pose", required=True, metavar="N,E,D,YAW_DEG",
                   help="drone pose, local NED metres with the car at the origin, yaw in degrees")
    p.add_argument("--out", required=True, metavar="FILE.png")
    p.add_argument("--overlay", action="store_true", help="blend part labels and keypoints")
    _add_common(p)
    p.set_defaults(func=cmd_sim_snapshot)

    p = simsub.add_parser("serve", help="run the simulator in real time behind MAVLink + video")
    p.add_argument("--car", default="sedan", help="shipped car name or car YAML path")
    p.add_argument("--start", default="-8,0,0", metavar="N,E,YAW_DEG",
                   help="drone start on the ground, local NED metres, yaw in degrees")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mavlink-port", type=int, default=None,
                   help="UDP port the offboard API client listens on (default 14540)")
    p.add_argument("--gcs-port", type=int, default=None, help="ground-station UDP port (default 14550)")
    p.add_argument("--video-port", type=int, default=None, help="MJPEG HTTP port (default 8554)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--events", metavar="FILE.jsonl", help="append simulator events (truth) here")
    p.add_argument("--nice", type=int, default=0, metavar="N",
                   help="lower the simulator's CPU priority by N (os.nice) before it starts (default 0)")
    p.add_argument("--truth", type=int, nargs="?", const=8555, default=None, metavar="PORT",
                   help="also serve ground-truth labels + keypoints per frame at http://HOST:PORT/truth "
                        "(default port 8555; 0 picks a free one)")
    p.add_argument("--faults", metavar="FILE.json", default=None,
                   help="video faults to inject, read from FILE as it changes (sitl/video/video_faults.py)")
    p.add_argument("--state-log", metavar="FILE.jsonl", default=None,
                   help="append the vehicle's true state (mode, armed, on the ground, clearance) at 10 Hz")
    _add_common(p)
    p.set_defaults(func=cmd_sim_serve)

    p = simsub.add_parser("follow", help="render the car scene from another autopilot's reported pose")
    p.add_argument("--mavlink", required=True, metavar="URL",
                   help="pymavlink URL to listen on, e.g. udpin:0.0.0.0:14550")
    p.add_argument("--car", default="sedan", help="shipped car name or car YAML path")
    p.add_argument("--car-at", default="8,0,0", metavar="N,E,YAW_DEG",
                   help="where the car stands in that autopilot's local NED frame")
    p.add_argument("--video-port", type=int, default=None)
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--seed", type=int, default=0,
                   help="the scene's ground colours and clutter, as `sim serve --seed`: the same seed renders "
                        "the same scene (default 0)")
    p.add_argument("--truth", type=int, nargs="?", const=8555, default=None, metavar="PORT",
                   help="also serve each frame's ground truth at http://HOST:PORT/truth, as `sim serve --truth` "
                        "(for `fly --truth URL --perception oracle`; default port 8555; 0 picks a free one)")
    p.add_argument("--frames-log", metavar="FILE.jsonl", default=None,
                   help="append one line per published frame: index, stamp, the pose it shows, its receipt "
                        "and publish times")
    p.add_argument("--events", metavar="FILE.jsonl", default=None,
                   help="append follow's collision events here (as `sim serve --events`), for `fly --truth-events`")
    _add_common(p)
    p.set_defaults(func=cmd_sim_follow)

    p = simsub.add_parser("bench", help="print the real-time factor of physics + rendering")
    p.add_argument("--car", default="sedan")
    p.add_argument("--seconds", type=float, default=10.0, help="simulated seconds to run")
    p.add_argument("--video-seconds", type=float, default=3.0,
                   help="seconds of video-stream latency measurement (0: skip)")
    p.add_argument("--seed", type=int, default=0)
    _add_common(p)
    p.set_defaults(func=cmd_sim_bench)

    p = sub.add_parser("report", help="(re)build RUN_DIR/report.html from a run folder")
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("replay", help="re-run perception and the mission on a run's recorded frames")
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.add_argument("--out", metavar="DIR", default=None, help="where replay.json goes (default: RUN_DIR)")
    p.add_argument("--perception", default="oracle", choices=("oracle", "cnn"),
                   help="oracle: re-render the truth at the recorded true poses (simulated runs only)")
    _add_oracle_options(p, ("--oracle-noise", "--oracle-drop"))  # the frames the runner gave are replayed as given
    _add_cnn_options(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("fly", help="fly the inspection on a real drone or PX4 SITL (MAVLink + video)")
    p.add_argument("--connect", default="udpin://0.0.0.0:14540", metavar="URL",
                   help="MAVSDK connection URL (default udpin://0.0.0.0:14540, PX4 SITL's offboard link)")
    p.add_argument("--video", required=True, metavar="URL", help="video URL (RTSP, udp://, http MJPEG, file, device)")
    p.add_argument("--mjpeg", action="store_true", help="read an http:// MJPEG stream natively (keeps X-Timestamp)")
    p.add_argument("--config", metavar="FILE", help="fly YAML: camera, mission_file, safety, runner")
    p.add_argument("--perception", choices=("oracle", "cnn"), default="cnn",
                   help="the CNNs (the oracle exists only in a simulator: needs --truth)")
    p.add_argument("--truth", metavar="URL", default=None,
                   help="a dry run through an autopilot's SITL: `sim follow --truth`'s ground-truth stream "
                        "(http://127.0.0.1:8555/truth) for --perception oracle and the captures' scores")
    p.add_argument("--truth-events", metavar="FILE.jsonl", default=None,
                   help="with --truth: `sim follow --events`'s file, so the run counts follow's collisions "
                        "(without it summary.json's collisions is null)")
    _add_cnn_options(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", metavar="DIR", help="run folder (default runs/YYYYmmdd-HHMMSS-drone-s<seed>/)")
    p.set_defaults(func=cmd_fly)

    from app.cli.autopilot_cmd import add_parser as add_autopilot_parser

    add_autopilot_parser(sub)  # `mavinspect autopilot start px4-sih|ardupilot --dir DIR`

    ds = sub.add_parser("dataset", help="training data")
    dssub = ds.add_subparsers(dest="dataset_command", metavar="SUBCOMMAND", required=True)
    p = dssub.add_parser("synth", help="render a synthetic training set")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--count", type=int, default=None, help="independent views (default 1000)")
    p.add_argument("--sequences", type=int, default=None, metavar="N",
                   help="instead: N image sequences, one car each (docs/dataset-format.md)")
    p.add_argument("--frames", type=int, default=None, metavar="F", help="frames per sequence (default 20)")
    p.add_argument("--frame-period-s", type=float, default=None, metavar="P",
                   help="seconds between frames (default 1 / camera rate_hz)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cars", nargs="*", metavar="CAR", help="use these cars (names or YAML paths)")
    p.add_argument("--exclude", nargs="*", metavar="CAR", default=[], help="leave these cars out")
    p.add_argument("--width", type=int, default=None, help="image width (default: camera config)")
    p.add_argument("--height", type=int, default=None)
    p.add_argument("--no-grid", action="store_true", help="random views only")
    from sitl.datagen.dataset_closeups import add_closeup_arguments  # argparse only

    add_closeup_arguments(p)
    _add_common(p)
    p.set_defaults(func=cmd_dataset_synth)

    from perception.train.cli import add_train_arguments  # argparse only; torch loads when a run starts

    p = sub.add_parser("train", help="train the keypoint network or a segmenter (one process or torchrun)")
    add_train_arguments(p)
    p.set_defaults(func=cmd_train)

    from app.cli.eval_cli import add_eval_arguments  # argparse only

    p = sub.add_parser("eval", help="fly the 12 evaluation cars in lockstep and score every part (tables 6-7)")
    add_eval_arguments(p)
    _add_cnn_options(p)
    _add_oracle_options(p)
    p.set_defaults(func=cmd_eval)

    from app.faults.faults import add_faults_arguments  # argparse only

    p = sub.add_parser("faults", help="the fault matrix: every injected fault in every phase ends safe, its run folder intact")
    add_faults_arguments(p)
    p.set_defaults(func=cmd_faults)

    p = sub.add_parser("eval-perception", help="score the CNN perception on a held-out set (PCK, IoU)")
    p.add_argument("--data", required=True, type=Path, metavar="DIR", help="a `mavinspect dataset synth` set")
    p.add_argument("--out", required=True, type=Path, metavar="FILE.json")
    p.add_argument("--weights", type=Path, default=None, metavar="DIR",
                   help="folder of trained checkpoints (default: the perception config's)")
    p.add_argument("--arch", choices=("lite", "paper"), default=None, help="default: the perception config's")
    p.add_argument("--fusion", choices=("on", "off", "both"), default="both",
                   help="multiview fusion on image sequences (single images are scored without)")
    p.add_argument("--limit", type=int, default=None, help="score only the first N samples")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    p.set_defaults(func=cmd_eval_perception)

    bench = sub.add_parser("bench", help="benchmarks")
    benchsub = bench.add_subparsers(dest="bench_command", metavar="SUBCOMMAND", required=True)
    p = benchsub.add_parser("perception", help="ms per CNN perception iteration, lite and paper, to a JSON file")
    p.add_argument("--out", required=True, type=Path, metavar="FILE.json")
    p.add_argument("--config", metavar="FILE", help="perception YAML (default: config/perception.yaml)")
    p.add_argument("--iterations", type=int, default=30, help="timed lite iterations (0: skip lite)")
    p.add_argument("--paper-iterations", type=int, default=3, help="timed paper iterations (0: skip paper)")
    p.add_argument("--threads", type=int, default=None,
                   help="inference threads (default: the config's torch_threads)")
    p.add_argument("--backends", nargs="+", choices=("torch", "onnxruntime"), default=None,
                   help="inference backends to time, interleaved frame by frame (default: the config's backend)")
    p.add_argument("--no-fusion", action="store_true", help="time without the multiview fusion")
    p.add_argument("--data", metavar="DIR", default=None,
                   help="time on this `mavinspect dataset synth` set's images, in order (default: synthetic "
                        "frames; trained networks may see no car in them and skip stage 2)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_bench_perception)
    return parser


# Options whose value is a comma-separated list of numbers that may start with "-"
# (argparse would take "-8,0,0" for an option).
_VECTOR_OPTIONS = ("--pose", "--start", "--car-at")


def _join_negative_vectors(argv: list[str]) -> list[str]:
    out, i = [], 0
    while i < len(argv):
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if argv[i] in _VECTOR_OPTIONS and nxt[:1] == "-" and (nxt[1:2].isdigit() or nxt[1:2] == "."):
            out.append(f"{argv[i]}={nxt}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_join_negative_vectors(sys.argv[1:] if argv is None else list(argv)))
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("OpenGL").setLevel(logging.WARNING)  # "No OpenGL_accelerate module" is noise
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ConfigError, UsageError) as exc:
        print(f"mavinspect: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, OSError) as exc:
        if args.verbose:
            raise
        print(f"mavinspect: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mavinspect: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
