"""The options of one training run, as typed data (checked once, then passed everywhere)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

KINDS = ("keypoints", "segmentation")
CLASS_WEIGHTINGS = ("none", "inverse_sqrt", "median_frequency")


@dataclass(frozen=True)
class TrainConfig:
    """What ``mavinspect train`` was asked to do; errors name the command-line option."""

    kind: str  # "keypoints" | "segmentation"
    arch: str  # "lite" | "paper"
    data: tuple[Path, ...]  # one or more sets, trained on together (a single Path is accepted)
    out: Path
    stage: int = 2  # segmentation: 1 = car on the full frame, 2 = parts on the car crop
    epochs: int = 10
    batch: int = 8
    lr: float = 1e-3
    weight_decay: float = 1e-4
    resume: bool = False
    init: Path | None = None  # fine-tuning: start from this checkpoint's weights (perception.train.loop)
    workers: int = 0
    seed: int = 0
    threads: int | None = None  # torch intra-op threads per process (default: cores / processes)
    val_fraction: float = 0.15  # of the cars, held out for the "best" checkpoint
    input_size: tuple[int, int] | None = None  # (width_px, height_px); default: the arch's
    augment: bool = True
    class_weighting: str = "none"  # segmentation: see perception.train.data.class_weights
    stage1_classes: str = "car"  # stage 1 targets: "car" (car vs background) or "parts"
    pad_frac: float = 0.1  # the crop's padding (as inference's perception.models.common.square_box)
    sigma_cells: float = 1.0  # keypoint heatmap Gaussian, in heatmap cells
    # Keypoint loss: each heatmap cell's squared error weighs 1 + fg_weight x its target, so the few
    # cells near a keypoint are not drowned by the zeros (measured here: with 0, one epoch of 11.8 k
    # crops left the heatmap peaks at ~0.02 and PCK@0.1 at 0.15: the net had learnt "all zeros").
    fg_weight: float = 10.0
    # Stage 2: share of the samples cut as focus windows around these keypoints (perception.datasets.views
    # FocusSampling), each side_frac x the image width; 0: car crops only.
    focus_fraction: float = 0.0
    focus_keypoints: tuple[str, ...] = ("mirror_l", "mirror_r", "headlight_l", "headlight_r", "taillight_l",
                                        "taillight_r")
    focus_side_frac: float = 0.3
    # Focus windows' centre moved off the keypoint by N(0, (jitter x side)^2) per axis, as inference's
    # keypoint estimates move it (perception.datasets.views.FocusSampling); 0: on the keypoint (every
    # focus network trained before 2026-12-21).
    focus_jitter: float = 0.12
    fine_skip: bool = False  # segmentation (lite): classify at 1/2 resolution (LiteDilatedNet.fine_skip)
    width: int | None = None  # segmentation (lite): channels at 1/8 (None: LiteDilatedNet's 64)
    stem_channels: int | None = None  # segmentation (lite): the 1/2 stem and fine head (None: 16)
    max_steps_per_epoch: int | None = None  # smoke runs: stop each epoch after this many steps
    progress: bool = True
    command: str = ""  # the command line, recorded in the checkpoints and the log
    device: str = "auto"  # "auto" (a CUDA GPU if there is one), "cpu" or "cuda"

    def __post_init__(self):
        def bad(option, msg):
            raise ValueError(f"{option}: {msg}")

        data = (self.data,) if isinstance(self.data, (str, Path)) else tuple(self.data)
        object.__setattr__(self, "data", tuple(Path(d) for d in data))
        if not self.data:
            bad("--data", "give at least one dataset folder")

        if self.kind not in KINDS:
            bad("train KIND", f"must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.arch not in ("lite", "paper"):
            bad("--arch", f"must be lite or paper, got {self.arch!r}")
        if self.stage not in (1, 2):
            bad("--stage", f"must be 1 or 2, got {self.stage!r}")
        if self.kind == "keypoints" and self.stage != 2:
            bad("--stage", "keypoints are trained on the car crop only (stage 2)")
        for option, value, lo in (("--epochs", self.epochs, 1), ("--batch", self.batch, 1),
                                  ("--workers", self.workers, 0), ("--seed", self.seed, 0)):
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                bad(option, f"must be an integer >= {lo}, got {value!r}")
        if self.init is not None:
            object.__setattr__(self, "init", Path(self.init))
            if not self.init.is_file():
                bad("--init", f"{self.init}: checkpoint not found")
        if self.threads is not None and self.threads < 1:
            bad("--threads", f"must be >= 1, got {self.threads!r}")
        if not (self.lr > 0 and self.lr < 1):
            bad("--lr", f"must be in (0, 1), got {self.lr!r}")
        if not 0 <= self.val_fraction < 1:
            bad("--val-fraction", f"must be in [0, 1), got {self.val_fraction!r}")
        if not 0 <= self.fg_weight <= 1000:
            bad("--fg-weight", f"must be in [0, 1000], got {self.fg_weight!r}")
        if self.fine_skip and (self.kind != "segmentation" or self.arch != "lite"):
            bad("--fine-skip", "is an option of the lite segmenters only")
        for option, value, lo in (("--width", self.width, 8), ("--stem-channels", self.stem_channels, 4)):
            if value is None:
                continue
            if self.kind != "segmentation" or self.arch != "lite":
                bad(option, "is an option of the lite segmenters only")
            if isinstance(value, bool) or not isinstance(value, int) or value < lo or value > 1024:
                bad(option, f"must be an integer in [{lo}, 1024], got {value!r}")
        if self.width is not None and self.width % 2:
            bad("--width", f"must be even (1/4 resolution has half the channels), got {self.width}")
        if self.focus_fraction and (self.kind != "segmentation" or self.stage != 2):
            bad("--focus-fraction", "focus windows are stage 2's (segmentation --stage 2)")
        if not 0 <= self.focus_fraction <= 1:
            bad("--focus-fraction", f"must be in [0, 1], got {self.focus_fraction!r}")
        if not 0 < self.focus_side_frac <= 1:
            bad("--focus-side-frac", f"must be in (0, 1], got {self.focus_side_frac!r}")
        if not 0 <= self.focus_jitter <= 0.2:
            bad("--focus-jitter", f"must be in [0, 0.2], got {self.focus_jitter!r}")
        object.__setattr__(self, "focus_keypoints", tuple(self.focus_keypoints))
        if self.focus_fraction and not self.focus_keypoints:
            bad("--focus-keypoints", "give at least one keypoint name")
        if self.class_weighting not in CLASS_WEIGHTINGS:
            bad("--class-weighting", f"must be one of {', '.join(CLASS_WEIGHTINGS)}, got {self.class_weighting!r}")
        if self.stage1_classes not in ("car", "parts"):
            bad("--stage1-classes", f"must be car or parts, got {self.stage1_classes!r}")
        if self.input_size is not None:
            w, h = self.input_size
            if w < 16 or h < 16:
                bad("--size", f"must be at least 16x16, got {w}x{h}")
            if self.crops and w != h:
                bad("--size", f"the car crop is square; got {w}x{h}")
            if self.kind == "keypoints" and w % 4:
                bad("--size", f"keypoint crops must be a multiple of 4 (heatmaps at 1/4), got {w}")
        if self.device not in ("auto", "cpu", "cuda"):
            bad("--device", f"must be auto, cpu or cuda, got {self.device!r}")
        if self.max_steps_per_epoch is not None and self.max_steps_per_epoch < 1:
            bad("--steps-per-epoch", f"must be >= 1, got {self.max_steps_per_epoch!r}")

    @property
    def net_options(self) -> dict:
        """Keyword options of the network builder, recorded in the checkpoints (meta.net_options)."""
        options = {"fine_skip": True} if self.fine_skip else {}
        options.update({k: v for k, v in (("width", self.width), ("stem_channels", self.stem_channels))
                        if v is not None})
        return options

    @property
    def crops(self) -> bool:
        """Whether the network works on the car crop (keypoints, stage 2) rather than the full frame."""
        return self.kind == "keypoints" or self.stage == 2

    @property
    def network(self) -> str:
        """``keypoints``, ``segmentation-stage1`` or ``segmentation-stage2`` (names in logs and files)."""
        return "keypoints" if self.kind == "keypoints" else f"segmentation-stage{self.stage}"


def parse_size(text: str) -> tuple[int, int]:
    """``"160x120"`` or ``"128"`` (square) -> (width_px, height_px)."""
    parts = text.lower().split("x")
    try:
        vals = [int(p) for p in parts]
    except ValueError:
        raise ValueError(f"--size: expected WIDTHxHEIGHT or SIZE in pixels, got {text!r}") from None
    if len(vals) == 1:
        return vals[0], vals[0]
    if len(vals) != 2:
        raise ValueError(f"--size: expected WIDTHxHEIGHT or SIZE in pixels, got {text!r}")
    return vals[0], vals[1]
