"""``dataset synth``'s part-focused options: more close-ups, aimed at named keypoints, from chosen distances.

Small parts (mirrors, lights) are a few dozen pixels in most views of the
default mix; a set of close-ups of just those parts (``--closeup-fraction 1
--closeup-keypoints mirror_l mirror_r``) gives the part segmenter large
examples of them. The views themselves are ``sitl.datagen.viewpoints``' close-ups.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from sitl.datagen.viewpoints import MIN_CLEARANCE_M, RandomViewRanges, closeup_indices

# --closeup-distance-m's limit: beyond it a view is no close-up, and clutter (beyond the farthest oblique
# view, >= 6 car half-lengths) stays out of every view.
MAX_CLOSEUP_DISTANCE_M = 6.0


@dataclass(frozen=True)
class CloseupOptions:
    """``dataset synth``'s part-focused options: close-up share, keypoints aimed at, distance range.

    The defaults (``None``) leave a set exactly as without them (same plan,
    same draws, same ``dataset.json``).
    """

    fraction: float | None = None  # --closeup-fraction
    keypoints: tuple[str, ...] | None = None  # --closeup-keypoints
    distance_m: tuple[float, float] | None = None  # --closeup-distance-m LO HI

    def __post_init__(self):
        f, d = self.fraction, self.distance_m
        if f is not None and not (isinstance(f, (int, float)) and 0.0 <= f <= 1.0):
            raise ValueError(f"--closeup-fraction must be in [0, 1], got {f!r}")
        if self.keypoints is not None:
            object.__setattr__(self, "keypoints", tuple(dict.fromkeys(self.keypoints)))
        if d is not None:
            d = tuple(float(x) for x in d)
            if len(d) != 2 or not (MIN_CLEARANCE_M <= d[0] <= d[1] <= MAX_CLOSEUP_DISTANCE_M):
                raise ValueError(f"--closeup-distance-m LO HI: need {MIN_CLEARANCE_M} <= LO <= HI <= "
                                 f"{MAX_CLOSEUP_DISTANCE_M} m, got {' '.join(map(str, d))}")
            object.__setattr__(self, "distance_m", d)

    def check(self, keypoint_names: tuple[str, ...]) -> None:
        """The keypoint names against the category's (a clear error before anything is rendered)."""
        closeup_indices(keypoint_names, self.keypoints)

    def ranges(self, base: RandomViewRanges = RandomViewRanges()) -> RandomViewRanges:
        """``base`` with these keypoints and distances."""
        return dataclasses.replace(base, closeup_keypoints=self.keypoints,
                                   closeup_distance_m=self.distance_m or base.closeup_distance_m)

    def options(self) -> list[str]:
        """The command-line options that give these (for the set's equivalent command)."""
        parts = [] if self.fraction is None else ["--closeup-fraction", f"{self.fraction:g}"]
        if self.keypoints is not None:
            parts += ["--closeup-keypoints", *self.keypoints]
        if self.distance_m is not None:
            parts += ["--closeup-distance-m", *(f"{x:g}" for x in self.distance_m)]
        return parts

    @staticmethod
    def from_args(args) -> "CloseupOptions":
        return CloseupOptions(getattr(args, "closeup_fraction", None), getattr(args, "closeup_keypoints", None),
                              getattr(args, "closeup_distance_m", None))


def add_closeup_arguments(p) -> None:
    """``dataset synth``'s part-focused options (app/cli/cli.py adds them to the subcommand)."""
    p.add_argument("--closeup-fraction", type=float, default=None, metavar="F",
                   help="share of close-up views (default 0.2 with the grid, 0.5 without; 1: close-ups only)")
    p.add_argument("--closeup-keypoints", nargs="+", default=None, metavar="NAME",
                   help="close-ups aim only at these keypoints (names from the category)")
    p.add_argument("--closeup-distance-m", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="close-up camera distance from the aim point (default 0.5 1.5)")
