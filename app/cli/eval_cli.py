"""``mavinspect eval``'s arguments and handler (app/cli/cli.py wires them; app/evaluation/eval.py runs the evaluation)."""

from __future__ import annotations

from pathlib import Path


def add_eval_arguments(p) -> None:
    """The subcommand's options (``--fusion``, ``--perception-config`` and the ``--oracle-*`` ones are
    app/cli/cli.py's, shared with ``sim``)."""
    p.add_argument("--perception", choices=("oracle", "cnn"), default="oracle",
                   help="ground-truth oracle, or the trained CNNs on the frames their real-time worker would take")
    p.add_argument("--cnn-latency-ms", type=float, default=None, metavar="MS",
                   help="cnn: the worker's modelled time per frame (default 90, what real-time flights achieve here)")
    p.add_argument("--out", required=True, metavar="DIR", help="DIR/summary.json and one run folder per run")
    p.add_argument("--cars", nargs="*", metavar="CAR",
                   help="shipped car names (config/cars/) and/or car YAML files in that format, each flown with "
                        "every --seed; a YAML car goes by its file's stem (default: the 12 shipped non-template "
                        "cars, or none with --random-cars)")
    p.add_argument("--seed", type=int, nargs="+", default=[0], metavar="S",
                   help="one run per car and seed (default 0); with --random-cars each S also draws its own N cars, "
                        "flown with S only")
    p.add_argument("--random-cars", type=int, default=None, metavar="N",
                   help="for each --seed S, draw N procedural cars and fly each once, with seed S (the run's start "
                        "and odometry noise come from S as for any car). Car i (0..N-1) of S is sitl.cars.car.random_car "
                        "on numpy default_rng([S, 100, i]), uniform over its style's whole range of proportions; the "
                        "styles are balanced (every 7 consecutive cars are one of each of sedan, hatchback, suv, van, "
                        "pickup, sports and city, in an order drawn from S), each style over its evaluation "
                        "range (sitl/cars/car_random.py EXTENDED_RANGES: wider than the training sets'). "
                        "The same S gives the same cars, and car i the same for any N. Never an evaluation car, and "
                        "never a car of `dataset synth` (which the shipped networks were trained on: it draws from "
                        "default_rng([seed, 0-4, ...])), whatever the seed. Names random-S-ii-STYLE; each spec is "
                        "written to OUT/cars/NAME.yaml and flown from that file: re-fly one with --cars "
                        "OUT/cars/NAME.yaml --seed S (a YAML car's start and noise hash its name, the file's stem, "
                        "app/drivers/lockstep.py run_seed: the same flight from any folder). With --cars too, those cars are flown as well, with every seed")
    p.add_argument("--jobs", type=int, default=2, help="parallel runs (default 2)")
    p.add_argument("--sides", default=None, metavar="SIDE,...", help="inspect only these sides' parts")
    p.add_argument("--camera-size", choices=("default", "small"), default="default",
                   help="small: 320x240 with the same field of view (faster)")
    p.add_argument("--camera-rate", type=float, default=None, metavar="HZ", help="camera rate (default 30)")
    p.add_argument("--max-time", type=float, default=400.0, metavar="S", help="simulated seconds per run")
    p.add_argument("--mission", default=None, metavar="FILE",
                   help="mission YAML flown in every run (default: config/missions/car_inspection.yaml); a copy "
                        "of it with another setting measures that setting (its path goes into each run's config)")
    from app.evaluation.eval_variants import help_text

    conditions, ablations = help_text()
    p.add_argument("--condition", action="append", default=None, metavar="NAME",
                   help="fly every car under this condition (repeatable; default nominal). " + conditions)
    p.add_argument("--ablation", action="append", default=None, metavar="NAME",
                   help="also fly every car and condition with this part of the method removed or swapped "
                        "(repeatable; each ablation alone). " + ablations + ". Runs of a variant other than "
                        "nominal go to DIR/VARIANT/CAR-sSEED (VARIANT: CONDITION or CONDITION+ABLATION)")


def cmd_eval(args, noise) -> int:
    """Run it; exit status 1 unless every run completed. ``noise``: the oracle's, from ``--oracle-*``."""
    import shlex
    import sys

    from app.evaluation.eval import camera_overrides, run_eval

    sides = tuple(args.sides.split(",")) if args.sides else None
    summary = run_eval(Path(args.out), cars=args.cars, seeds=args.seed, jobs=args.jobs, sides=sides,
                       random_cars=args.random_cars,
                       camera=camera_overrides(args.camera_size, args.camera_rate), max_time_s=args.max_time,
                       noise=noise, perception=args.perception, cnn=cnn_options(args),
                       mission_file=None if args.mission is None else str(Path(args.mission).resolve()),
                       conditions=args.condition, ablations=args.ablation,
                       command=shlex.join(["mavinspect", *sys.argv[1:]]))
    return 0 if summary["completed_runs"] == len(summary["runs"]) else 1


def cnn_options(args):
    """``--perception cnn``'s options as app.drivers.lockstep.CnnOptions (None for the oracle; ValueError naming
    the option for a CNN option given without it, or a bad value)."""
    if args.perception != "cnn":
        given = [o for o, v in (("--fusion", args.fusion), ("--perception-config", args.perception_config),
                                ("--cnn-latency-ms", args.cnn_latency_ms)) if v is not None]
        if given:
            raise ValueError(f"{given[0]}: only with --perception cnn")
        return None
    from app.drivers.lockstep import CnnOptions
    from app.drivers.lockstep_perception import CNN_LATENCY_S
    from app.cli.mission_cmd import fusion_choice

    if args.cnn_latency_ms is not None and not args.cnn_latency_ms > 0:
        raise ValueError(f"--cnn-latency-ms: must be > 0, got {args.cnn_latency_ms:g}")
    latency_s = CNN_LATENCY_S if args.cnn_latency_ms is None else args.cnn_latency_ms / 1e3
    return CnnOptions(fusion=fusion_choice(args), config_file=args.perception_config, latency_s=latency_s)
