"""``mavinspect train keypoints|segmentation`` options and handler (torch is imported only on run)."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path


def add_train_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``mavinspect train`` (app/cli/cli.py adds the subcommand)."""
    p.add_argument("kind", choices=("keypoints", "segmentation"), help="which network to train")
    p.add_argument("--arch", choices=("lite", "paper"), default="lite", help="network size (default lite)")
    p.add_argument("--data", required=True, type=Path, nargs="+", metavar="DIR",
                   help="one or more sets trained on together: `mavinspect dataset synth` sets, "
                        "PASCAL-Part roots, PASCAL3D+ roots")
    p.add_argument("--stage", type=int, choices=(1, 2), default=2,
                   help="segmentation: 1 = car on the full frame, 2 = parts on the car crop (default 2)")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="checkpoints and log.jsonl go here")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--batch", type=int, default=8, help="images per step per process")
    p.add_argument("--lr", type=float, default=1e-3, help="AdamW learning rate (cosine decay)")
    p.add_argument("--resume", action="store_true", help="continue from DIR/latest.pt")
    p.add_argument("--init", type=Path, default=None, metavar="CKPT",
                   help="fine-tune: start from this checkpoint's weights (same network; fresh optimiser "
                        "and schedule)")
    p.add_argument("--workers", type=int, default=0, help="data-loader worker processes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads per process (default: CPU cores / processes)")
    p.add_argument("--size", default=None, metavar="WxH", help="input size (default: the arch's)")
    p.add_argument("--val-fraction", type=float, default=0.15, help="fraction of the cars held out")
    p.add_argument("--class-weighting", choices=("none", "inverse_sqrt", "median_frequency"), default="none",
                   help="segmentation loss weights for small parts (logit_bias in the checkpoint undoes "
                        "their prior shift at inference)")
    p.add_argument("--stage1-classes", choices=("car", "parts"), default="car",
                   help="stage-1 targets: car vs background (default) or all classes")
    p.add_argument("--sigma-cells", type=float, default=1.0, help="keypoint heatmap Gaussian, in heatmap cells")
    p.add_argument("--fg-weight", type=float, default=10.0,
                   help="keypoint loss: a heatmap cell weighs 1 + FG_WEIGHT x its target (0: plain MSE)")
    p.add_argument("--fine-skip", action="store_true",
                   help="lite segmenter: classify at 1/2 resolution with a skip from the stem (small parts)")
    p.add_argument("--width", type=int, default=None, metavar="C",
                   help="lite segmenter: channels at 1/8 resolution (default 64); with --init of a narrower "
                        "net, that net is widened (perception/models/grow.py)")
    p.add_argument("--stem-channels", type=int, default=None, metavar="C",
                   help="lite segmenter: channels of the 1/2-resolution stem and fine head (default 16)")
    p.add_argument("--focus-fraction", type=float, default=0.0, metavar="F",
                   help="stage 2: share of samples cut as inference's focus windows around small parts' "
                        "keypoints when the car is large (perception/focus.py; default 0)")
    p.add_argument("--focus-keypoints", nargs="+", default=None, metavar="NAME",
                   help="keypoints the focus windows centre on (default: mirrors, headlights, taillights)")
    p.add_argument("--focus-side-frac", type=float, default=0.3, metavar="F",
                   help="focus window side over the image width (default 0.3: 192 px of 640)")
    p.add_argument("--focus-jitter", type=float, default=0.12, metavar="F",
                   help="focus windows' centre off the keypoint by a normal offset of F x the window side "
                        "per axis, as inference's keypoint estimates put it (default 0.12; 0: on the keypoint)")
    p.add_argument("--no-augment", action="store_true", help="train without augmentation")
    p.add_argument("--steps-per-epoch", type=int, default=None, help="stop each epoch after N steps (smoke runs)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                   help="auto (default): a CUDA GPU if there is one (DDP over nccl), else the CPU (gloo)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def config_from_args(args):
    from .config import TrainConfig, parse_size

    return TrainConfig(kind=args.kind, arch=args.arch, data=tuple(args.data), out=args.out, stage=args.stage,
                       epochs=args.epochs, batch=args.batch, lr=args.lr, resume=args.resume, init=args.init,
                       workers=args.workers,
                       seed=args.seed, threads=args.threads, val_fraction=args.val_fraction,
                       input_size=parse_size(args.size) if args.size else None, augment=not args.no_augment,
                       class_weighting=args.class_weighting, stage1_classes=args.stage1_classes,
                       sigma_cells=args.sigma_cells, fg_weight=args.fg_weight, fine_skip=args.fine_skip,
                       width=args.width, stem_channels=args.stem_channels,
                       focus_fraction=args.focus_fraction, focus_side_frac=args.focus_side_frac,
                       focus_jitter=args.focus_jitter,
                       **({"focus_keypoints": tuple(args.focus_keypoints)} if args.focus_keypoints else {}),
                       max_steps_per_epoch=args.steps_per_epoch, progress=not args.quiet, device=args.device,
                       command=" ".join(["mavinspect", *map(shlex.quote, sys.argv[1:])]))


def train_main(args) -> int:
    from .loop import train

    cfg = config_from_args(args)
    summary = train(cfg)
    if int(os.environ.get("RANK", "0")) != 0:  # under torchrun, rank 0 speaks for all
        return 0
    if summary and summary.get("epoch") is not None:
        score = {k: summary[k] for k in ("mean_iou", "pixel_accuracy", "pck") if summary.get(k) is not None}
        print(f"trained {cfg.network} ({cfg.arch}) to epoch {summary['epoch']}: train loss "
              f"{summary['train_loss']:.4f} {score} -> {cfg.out}/latest.pt, best.pt (epoch {summary['best_epoch']})",
              file=sys.stderr)
    else:
        print(f"nothing to do: {cfg.out}/latest.pt has already reached --epochs {cfg.epochs}", file=sys.stderr)
    return 0
