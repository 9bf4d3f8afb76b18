"""The model card of a shipped weights folder, written from what training and evaluation recorded.

``python -m perception.train.card weights/lite [--eval FILE.json ...] [--bench FILE.json]``
reads, for each network sub-folder (``keypoints``, ``segmentation-stage1``,
``segmentation-stage2``), its ``best.pt`` (command, data, epoch, held-out metrics)
and ``log.jsonl`` (seed, threads, seconds per epoch), the ``dataset.json`` of the
data it was trained on when that folder still exists, and any
``mavinspect eval-perception`` / ``mavinspect bench perception`` results given, and
writes ``MODEL_CARD.md`` next to them. Nothing in the card is typed by hand.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

NETWORKS = ("keypoints", "segmentation-stage1", "segmentation-stage2")
OPTIONAL = ("segmentation-focus",)  # listed only when trained (perception/models/bundle.py)


def read_log(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def network_section(folder: Path) -> list[str]:
    """The card's lines for one trained network."""
    from perception.models.checkpoint import load_checkpoint

    ckpt = load_checkpoint(folder / "best.pt")
    meta, log = ckpt["meta"], read_log(folder / "log.jsonl")
    start = next((r for r in log if r.get("event") == "start"), {})
    epochs = [r for r in log if r.get("event") == "epoch"]
    params = sum(v.numel() for k, v in ckpt["state_dict"].items() if not k.endswith(("running_mean", "running_var",
                                                                                     "num_batches_tracked")))
    size_kb = (folder / "best.pt").stat().st_size / 1024
    lines = [f"### {folder.name}", "",
             f"- command: `{meta.get('command') or start.get('command', '?')}`",
             f"- architecture: {ckpt['arch']} {ckpt['kind']}, {params:,} parameters, input "
             f"{ckpt['input_size'][0]}x{ckpt['input_size'][1]} px, file {size_kb:.0f} KiB",
             f"- outputs: {', '.join(ckpt['names'])}",
             f"- seed {(meta.get('train_config') or {}).get('seed', start.get('seed', '?'))}, "
             f"{start.get('threads', '?')} torch thread(s), device "
             f"{start.get('device', '?')}, world size {start.get('world_size', '?')}",
             f"- training time: {sum(r.get('seconds', 0.0) for r in epochs) / 60:.1f} min over {len(epochs)} "
             f"epoch(s) of the {(meta.get('train_config') or {}).get('epochs', '?')} planned (sum of the epochs' "
             f"wall time in log.jsonl, on a shared 2-core CPU; best.pt is the best held-out epoch)",
             f"- best epoch {meta.get('epoch')}: {held_out_line(meta)}"]
    if meta.get("selected"):
        lines.append(f"- selected: {meta['selected']}")
    lines += init_lines(folder, meta.get("init"))
    split = meta.get("split") or {}
    if split:
        lines.append(f"- split: {split.get('train_samples')} training samples, {split.get('val_samples')} held-out "
                     f"samples of {len(split.get('val_cars', []))} held-out random cars")
    for data in meta.get("data", []):
        lines.append(f"- data: {dataset_line(Path(data))}")
    return lines + [""]


def init_lines(folder: Path, init: dict | None, depth: int = 0, seen: frozenset = frozenset()) -> list[str]:
    """A fine-tune's chain of starting checkpoints: each one's command and, from ``log_init.jsonl``
    (``log_init2.jsonl``, ... further back) when kept, its training time. A start recorded before
    checkpoints nested their own start is looked up in its file when that is still on this machine."""
    key = (init or {}).get("path"), (init or {}).get("epoch")
    if not init or depth > 8 or key in seen:
        return []
    lines = [f"- {'fine-tuned from' if depth == 0 else 'which was fine-tuned from'} `{init.get('path')}` (epoch "
             f"{init.get('epoch')}), itself trained by `{init.get('command', '?')}`"]
    if init.get("widened_from") is not None:
        lines.append(f"- widened from that net's options {init['widened_from']} with the same outputs "
                     f"(perception/models/grow.py), then trained")
    log = folder / ("log_init.jsonl" if depth == 0 else f"log_init{depth + 1}.jsonl")
    if log.is_file():
        epochs = [r for r in read_log(log) if r.get("event") == "epoch"]
        lines.append(f"- that training: {sum(r.get('seconds', 0.0) for r in epochs) / 60:.1f} min over "
                     f"{len(epochs)} epoch(s) (`{log.name}`)")
    earlier = init.get("init")
    if earlier is None and init.get("path") and Path(init["path"]).is_file():
        from perception.models.checkpoint import load_checkpoint
        earlier = load_checkpoint(Path(init["path"]))["meta"].get("init")
    return lines + init_lines(folder, earlier, depth + 1, seen | {key})


def held_out_line(meta: dict) -> str:
    metrics = meta.get("metrics") or {}
    keys = ("train_loss", "val_loss", "pck", "mean_iou", "pixel_accuracy")
    shown = {k: metrics[k] for k in keys if isinstance(metrics.get(k), (int, float))}
    return ", ".join(f"{k} {v:.3f}" for k, v in shown.items()) or "(no metrics recorded)"


def dataset_line(folder: Path, held_out: bool = False) -> str:
    """A data set's command, size, seed and camera tilt, from its ``dataset.json``; a training set's line says the
    evaluation cars are not in it, a held-out set's (``held_out``) says nothing of them."""
    info_path = folder / "dataset.json"
    if not info_path.is_file():
        return f"{folder} (no longer on this machine)"
    info = json.loads(info_path.read_text(encoding="utf-8"))
    tilt = (info.get("camera") or {}).get("tilt_deg")
    tilt = "" if tilt is None else f", camera tilt {tilt:g} deg"
    cars = "" if held_out else "; the 12 evaluation cars are never in it"
    return (f"`{info.get('command', '?')}` ({info.get('written', info.get('count'))} images, seed "
            f"{info.get('seed')}{tilt}{cars})")


def results_section(title: str, path: Path, keys: tuple[str, ...]) -> list[str]:
    result = json.loads(path.read_text(encoding="utf-8"))
    lines = [f"### {title}: `{path.name}`", ""]
    if result.get("command"):
        lines.append(f"- command: `{result['command']}`")
    for key in keys:
        if key in result:
            lines.append(f"- {key}: {json.dumps(_rounded(result[key]), default=str)}")
        if key == "data" and result.get("data"):
            lines.append(f"- rendered by: {dataset_line(Path(result['data']), held_out=True)}")
    return lines + [""]


def _rounded(value):
    if isinstance(value, float):
        return round(value, 4)
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    return value


def fusion_lines(path: Path) -> list[str]:
    """Mean part IoU with and without fusion, when the result has both."""
    by = json.loads(path.read_text(encoding="utf-8")).get("by_fusion") or {}
    if not {"on", "off"} <= set(by):
        return []
    return [f"- fusion {m}: mean part IoU {by[m]['mean_part_iou']:.4f}, per part "
            f"{json.dumps(_rounded(by[m]['per_part_iou']))}" for m in ("off", "on")] + [""]


def write_card(weights: Path, evals: list[Path], bench: Path | None) -> Path:
    lines = [f"# Model card: `{weights}`", "",
             "The CNN perception's trained networks (issue 4). Written by "
             f"`python -m perception.train.card {weights}` from the checkpoints and logs; do not edit.", "",
             "## Networks", ""]
    for name in NETWORKS:
        if (weights / name / "best.pt").is_file():
            lines += network_section(weights / name)
        else:
            lines += [f"### {name}", "", "- not trained", ""]
    for name in OPTIONAL:
        if (weights / name / "best.pt").is_file():
            lines += network_section(weights / name)
    if evals or bench:
        lines += ["## Results", ""]
    for path in evals:
        lines += results_section("held-out evaluation", path, ("data", "samples", "sequences", "pck",
                                                               "mean_part_iou", "per_part_iou", "mean_iou",
                                                               "per_class_iou", "pixel_accuracy"))
        lines += fusion_lines(path)
    if bench:
        lines += results_section("speed", bench, ("frames", "camera_px", "torch_threads", "paper_over_lite",
                                                  "machine", "load_avg_start"))
        result = json.loads(bench.read_text(encoding="utf-8"))
        for arch in ("lite", "paper"):
            if arch in result:
                r = result[arch]
                stages = ", ".join(f"{k} {v['median_ms']:.1f}" for k, v in r["stages"].items())
                lines.append(f"- {arch} ({r['weights']} weights): median {r['median_ms']:.1f} ms, p90 "
                             f"{r['p90_ms']:.1f} ms per iteration ({stages})")
        lines.append("")
    out = weights / "MODEL_CARD.md"
    out.write_text("\n".join(lines), encoding="utf-8")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perception.train.card", description=__doc__.split("\n")[0])
    ap.add_argument("weights", type=Path, help="the weights folder, e.g. weights/lite")
    ap.add_argument("--eval", type=Path, nargs="*", default=[], help="mavinspect eval-perception results")
    ap.add_argument("--bench", type=Path, help="mavinspect bench perception results")
    args = ap.parse_args(argv)
    for path in [*args.eval, *([args.bench] if args.bench else [])]:
        if not path.is_file():
            print(f"{path}: no such file", file=sys.stderr)
            return 2
    if not args.weights.is_dir():
        print(f"{args.weights}: no such folder", file=sys.stderr)
        return 2
    print(write_card(args.weights, args.eval, args.bench))
    return 0


if __name__ == "__main__":
    sys.exit(main())
