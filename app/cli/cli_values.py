"""Command-line values: one clear line naming the option for a bad one (app/cli/cli.py turns it into exit 2)."""

from __future__ import annotations

import argparse
import math


class UsageError(ValueError):
    """A command-line value is wrong; the message names the option."""


def parse_floats(text: str, count: int, option: str) -> tuple[float, ...]:
    """Parse ``"1,2.5,-3"`` into floats, naming ``option`` when it is not ``count`` numbers."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise UsageError(f"{option}: expected {count} comma-separated numbers, got {text!r}") from None
    if len(values) != count or not all(v == v and abs(v) != float("inf") for v in values):
        raise UsageError(f"{option}: expected {count} comma-separated finite numbers, got {text!r}")
    return values


# The oracle's noise from the command line: option -> (OracleNoise field, metavar, lower, upper, help).
ORACLE_OPTIONS = {
    "--oracle-noise": ("keypoint_px_std", "PX", 0.0, None, "oracle keypoint pixel noise, std per axis (default 0)"),
    "--oracle-drop": ("drop_prob", "P", 0.0, 1.0, "probability that the oracle detects nothing in a frame (default 0)"),
    "--oracle-latency": ("latency_s", "S", 0.0, None,
                         "oracle latency: its result reaches the mission S s after the frame arrives (default 0)"),
}


def add_oracle_options(p: argparse.ArgumentParser, options=tuple(ORACLE_OPTIONS)) -> None:
    for option in options:
        _, metavar, _, _, text = ORACLE_OPTIONS[option]
        p.add_argument(option, metavar=metavar, default=None, help=text)


def oracle_overrides(args) -> dict[str, float]:
    """``perception.oracle.OracleNoise`` fields given by the ``--oracle-*`` options (parsed here, so that
    a bad value is one line naming the option); {} when none was given."""
    out = {}
    for option, (field, _, lo, hi, _) in ORACLE_OPTIONS.items():
        text = getattr(args, option[2:].replace("-", "_"), None)
        if text is None:
            continue
        try:
            value = float(text)
        except ValueError:
            raise UsageError(f"{option}: expected a number, got {text!r}") from None
        if not math.isfinite(value) or value < lo or (hi is not None and value > hi):
            bounds = f"in [{lo:g}, {hi:g}]" if hi is not None else f">= {lo:g}"
            raise UsageError(f"{option}: expected a finite number {bounds}, got {text!r}")
        out[field] = value
    if out and getattr(args, "perception", "oracle") != "oracle":
        given = [o for o, spec in ORACLE_OPTIONS.items() if spec[0] in out]
        raise UsageError(f"{given[0]}: applies only to --perception oracle, not {args.perception!r}")
    return out


def oracle_noise(args):
    from perception.oracle import OracleNoise

    return OracleNoise(**oracle_overrides(args))
