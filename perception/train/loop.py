"""The training loop: one network, checkpoints every epoch, the best on held-out cars, resume, log.

Segmentation minimises the pixelwise soft-max loss of eq. 5-6 (cross entropy on
the logits, optionally class-weighted); keypoints the Euclidean loss of sec. 5.1
(MSE to the Gaussian heatmaps, summed over every stack: Newell's intermediate
supervision), each keypoint weighted by its visibility weight. Optimiser AdamW
with a cosine learning-rate decay over the epochs (the paper's SGD at 3e-5 was
for fine-tuning from pretrained weights; these nets start from scratch).

Files in ``--out DIR``: ``latest.pt`` (every epoch, with the optimiser state for
``--resume``), ``best.pt`` (best held-out score: mean part IoU, or PCK@0.1),
``log.jsonl`` (one JSON object per line, flushed). ``--init CKPT`` fine-tunes:
the run starts from that checkpoint's weights (the same architecture, options
and names, else an error naming the file) with a fresh optimiser and schedule;
``meta.init`` and the log's start line say which. Checkpoints follow
``perception.models.checkpoint``; ``meta`` holds the stage, epoch, metrics, class
weights and ``logit_bias`` (add it to the logits at inference to undo the class
weighting's prior shift).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, DistributedSampler

from perception.metrics import mean_iou, per_class_iou, pixel_accuracy
from perception.models.checkpoint import load_checkpoint, model_from_checkpoint, save_checkpoint
from perception.models.factory import build_keypoint_net, build_segmenter
from perception.models.grow import widen_lite
from perception.models.hourglass import decode_heatmaps

from . import dist
from .config import TrainConfig
from .data import class_frequencies, class_weights, collate, input_size, split_views
from .progress import TrainProgress

PCK_ALPHA = 0.1


class JsonLog:
    """Append-only JSON lines, flushed per line (rank 0 only)."""

    def __init__(self, path: Path, enabled: bool):
        self.file = open(path, "a", encoding="utf-8") if enabled else None

    def write(self, **record) -> None:
        if self.file:
            self.file.write(json.dumps(record, separators=(",", ":"), default=str) + "\n")
            self.file.flush()

    def close(self) -> None:
        if self.file:
            self.file.close()


def train(cfg: TrainConfig) -> dict:
    """Train the network ``cfg`` names; returns the last epoch's summary (on every rank)."""
    world = dist.start(cfg.device)
    try:
        summary = _train(cfg, world)
        # Every rank done (rank 0 writes the checkpoints last) before the group is torn down: a rank
        # destroying the gloo group while another still worked aborted it once ("terminate called").
        dist.barrier(world)
        return summary
    finally:
        dist.stop(world)


def _train(cfg: TrainConfig, world: dist.World) -> dict:
    run = _Run(cfg, world)
    summary = {}
    try:
        for epoch in range(run.state["epoch"], cfg.epochs):
            summary = run.epoch(epoch)
    finally:
        run.log.close()
    return summary


class _Run:
    """The pieces of one training run (views, network, optimiser, loader, log) and one epoch of it."""

    def __init__(self, cfg: TrainConfig, world: dist.World):
        self.cfg, self.world = cfg, world
        self.threads = cfg.threads or dist.default_threads(world)
        torch.set_num_threads(self.threads)
        torch.manual_seed(cfg.seed)
        self.out = Path(cfg.out)
        _check_out(self.out, cfg.resume)
        self.train_view, self.val_view, self.split = split_views(cfg)
        self.names = tuple(self.train_view.class_names)
        build = build_keypoint_net if cfg.kind == "keypoints" else build_segmenter
        self.model = build(cfg.arch, len(self.names), **cfg.net_options).to(world.device)
        self.weights = _class_weights(cfg, self.train_view, len(self.names))
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.sched = torch.optim.lr_scheduler.CosineAnnealingLR(self.opt, T_max=cfg.epochs, eta_min=cfg.lr * 0.01)
        self.state = {"epoch": 0, "step": 0, "best_score": -math.inf, "best_epoch": None}
        self.init = None if cfg.init is None or cfg.resume else init_weights(cfg, self.model, self.names)
        if cfg.resume:  # latest.pt holds the weights (and what they were fine-tuned from)
            self.state = _resume(cfg, self.out / "latest.pt", self.model, self.opt, self.sched, self.names)
            self.init = self.state.pop("init")
        self._loader()
        self._open_log()

    def _loader(self) -> None:
        cfg, world = self.cfg, self.world
        gpu = world.device.type == "cuda"
        self.net = (DistributedDataParallel(self.model, device_ids=[world.device.index] if gpu else None)
                    if world.distributed else self.model)
        self.sampler = DistributedSampler(self.train_view, num_replicas=world.size, rank=world.rank, shuffle=True,
                                          seed=cfg.seed)
        self.loader = DataLoader(self.train_view, batch_size=cfg.batch, sampler=self.sampler,
                                 num_workers=cfg.workers, collate_fn=collate, pin_memory=gpu)

    def _open_log(self) -> None:
        cfg, world = self.cfg, self.world
        if world.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
        self.log = JsonLog(self.out / "log.jsonl", world.is_main)
        self.log.write(event="resume" if cfg.resume else "start", network=cfg.network, arch=cfg.arch,
                       world_size=world.size, threads=self.threads, device=str(world.device),
                       input_size=list(input_size(cfg)), names=list(self.names), **self.split,
                       class_weights=None if self.weights is None else self.weights.tolist(),
                       command=cfg.command, epoch=self.state["epoch"], init=self.init)

    def epoch(self, epoch: int) -> dict:
        """Train one epoch, score the held-out set, checkpoint (rank 0), log; the epoch's summary."""
        cfg, world, state = self.cfg, self.world, self.state
        t0 = time.perf_counter()
        self.train_view.set_epoch(epoch)
        self.sampler.set_epoch(epoch)
        loss, steps, images = _train_epoch(cfg, self.net, self.loader, self.opt, self.weights, world, epoch)
        metrics = (evaluate(cfg, self.model, self.val_view, self.names, self.weights, world)
                   if self.val_view is not None else {})
        lr = self.opt.param_groups[0]["lr"]
        self.sched.step()
        score = metrics.get("score", -loss)  # no held-out set: the training loss decides "best"
        improved = score > state["best_score"]
        if improved:
            state["best_score"], state["best_epoch"] = score, epoch + 1
        state["epoch"], state["step"] = epoch + 1, state["step"] + steps
        seconds = time.perf_counter() - t0
        summary = {"event": "epoch", "epoch": epoch + 1, "step": state["step"], "train_loss": loss, "lr": lr,
                   "seconds": round(seconds, 3), "images_per_s": round(images * world.size / max(seconds, 1e-9), 2),
                   **{k: v for k, v in metrics.items() if k != "score"}, "best_epoch": state["best_epoch"]}
        if world.is_main:
            _save(cfg, self.out, self.model, self.names, self.weights, state, summary, self.opt, self.sched,
                  self.split, improved, self.init)
        self.log.write(**summary)
        dist.barrier(world)
        return summary


def _check_out(out: Path, resume: bool) -> None:
    if resume and not (out / "latest.pt").is_file():
        raise ValueError(f"--resume: {out / 'latest.pt'} not found (nothing to resume in --out {out})")
    if not resume and (out / "latest.pt").exists():
        raise ValueError(f"--out {out}: already holds a training (latest.pt); pass --resume to continue it "
                         "or choose a new folder")


def _class_weights(cfg: TrainConfig, view, num_classes: int) -> np.ndarray | None:
    if cfg.kind != "segmentation" or cfg.class_weighting == "none":
        return None
    return class_weights(class_frequencies(view, num_classes), cfg.class_weighting)


def loss_of(cfg: TrainConfig, output, batch: dict, weights: np.ndarray | None) -> torch.Tensor:
    """Eq. 5-6 (weighted cross entropy) or the heatmap MSE summed over the stacks."""
    if cfg.kind == "segmentation":
        w = None if weights is None else torch.as_tensor(weights, dtype=torch.float32, device=output.device)
        return F.cross_entropy(output, batch["target"], weight=w)
    target, kw = batch["heatmaps"], batch["weights"][:, :, None, None]
    kw = kw * (1.0 + cfg.fg_weight * target)  # the cells near a keypoint count more (TrainConfig.fg_weight)
    return sum((kw * (o - target) ** 2).mean() for o in output)


def _train_epoch(cfg, net, loader, opt, weights, world, epoch):
    net.train()
    total = len(loader) if cfg.max_steps_per_epoch is None else min(len(loader), cfg.max_steps_per_epoch)
    bar = TrainProgress(total, f"train {cfg.network} epoch {epoch + 1}/{cfg.epochs}",
                        enabled=cfg.progress and world.is_main)
    loss_sum, steps, images = 0.0, 0, 0
    try:
        for batch in loader:
            if steps >= total:
                break
            batch = _to(batch, world.device)
            output = net(batch["image"])
            loss = loss_of(cfg, output, batch, weights)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            loss_sum, steps, images = loss_sum + loss.item(), steps + 1, images + len(batch["image"])
            bar.update(loss_sum / steps)
    finally:
        bar.close()
    mean = dist.all_sum(world, torch.tensor([loss_sum, steps]))
    return float(mean[0] / max(mean[1], 1)), steps, images


@torch.no_grad()
def evaluate(cfg: TrainConfig, model, view, names, weights, world: dist.World) -> dict:
    """Held-out loss and metrics (mean part IoU, pixel accuracy, per-class IoU; or PCK@0.1), all ranks' shards."""
    model.eval()
    n = len(names)
    mine = list(range(world.rank, len(view), world.size))
    acc = torch.zeros(n * n + 2 if cfg.kind == "segmentation" else 2 * n + 2, dtype=torch.float64)
    for start in range(0, len(mine), cfg.batch):
        batch = _to(collate([view[i] for i in mine[start:start + cfg.batch]]), world.device)
        output = model(batch["image"])
        acc[-2] += float(loss_of(cfg, output, batch, weights)) * len(batch["image"])
        acc[-1] += len(batch["image"])
        acc[:-2] += _counts(cfg, output, batch, n)
    acc = dist.all_sum(world, acc)
    val_loss = float(acc[-2] / max(acc[-1], 1))
    if cfg.kind == "segmentation":
        conf = acc[:-2].reshape(n, n).numpy()
        miou = mean_iou(conf)
        return {"val_loss": val_loss, "mean_iou": miou, "pixel_accuracy": pixel_accuracy(conf),
                "per_class_iou": dict(zip(names, per_class_iou(conf))), "score": -math.inf if miou is None else miou}
    correct, total = acc[:n].numpy(), acc[n:2 * n].numpy()
    pck = float(correct.sum() / total.sum()) if total.sum() else None
    return {"val_loss": val_loss, "pck": pck,
            "per_keypoint_pck": {k: (float(c / t) if t else None) for k, c, t in zip(names, correct, total)},
            "score": -val_loss if pck is None else pck}


def _counts(cfg: TrainConfig, output, batch: dict, n: int) -> torch.Tensor:
    if cfg.kind == "segmentation":
        pred, truth = output.argmax(1).ravel(), batch["target"].ravel()
        return torch.bincount(truth * n + pred, minlength=n * n).to("cpu", torch.float64)
    counts = torch.zeros(2 * n, dtype=torch.float64)
    visible, truth, box = (batch[k].cpu().numpy() for k in ("visible", "keypoints", "box_size_px"))
    for j, heat in enumerate(output[-1]):
        uv, _ = decode_heatmaps(heat)
        vis = visible[j]
        dist_px = np.linalg.norm(uv - truth[j], axis=1)
        ok = vis & (dist_px <= PCK_ALPHA * float(box[j]))
        counts[:n] += torch.from_numpy(ok.astype(np.float64))
        counts[n:] += torch.from_numpy(vis.astype(np.float64))
    return counts


def _to(batch: dict, device: torch.device) -> dict:
    if device.type == "cpu":
        return batch
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def _meta(cfg: TrainConfig, weights, state: dict, summary: dict, split: dict, init: dict | None) -> dict:
    meta = {"init": init, "stage": cfg.stage if cfg.kind == "segmentation" else 2, "epoch": state["epoch"],
            "step": state["step"], "metrics": summary, "best_epoch": state["best_epoch"],
            "command": cfg.command, "data": [str(d) for d in cfg.data], "pad_frac": cfg.pad_frac, "split": split,
            "train_config": asdict(cfg)}
    if cfg.kind == "keypoints":
        meta["sigma_cells"] = cfg.sigma_cells
        meta["fg_weight"] = cfg.fg_weight
    else:
        meta["stage1_classes"] = cfg.stage1_classes if cfg.stage == 1 else None
    if weights is not None:
        meta["class_weights"] = weights.tolist()
        meta["logit_bias"] = (-np.log(weights)).tolist()  # add to the logits at inference
    if cfg.net_options:
        meta["net_options"] = cfg.net_options
    return json.loads(json.dumps(meta, default=str))  # plain data only (weights_only loading)


def _save(cfg, out, model, names, weights, state, summary, opt, sched, split, improved, init) -> None:
    meta = _meta(cfg, weights, state, summary, split, init)
    kw = dict(arch=cfg.arch, kind=cfg.kind, names=names, input_size=input_size(cfg))
    if improved:
        save_checkpoint(out / "best.pt", model, meta=meta, **kw)
    resume = {"optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
              "best_score": state["best_score"], "best_epoch": state["best_epoch"]}
    save_checkpoint(out / "latest.pt", model, meta={**meta, "resume": resume}, **kw)


def _resume(cfg: TrainConfig, path: Path, model, opt, sched, names) -> dict:
    ckpt = load_checkpoint(path)
    meta = ckpt["meta"]
    theirs = (ckpt["arch"], ckpt["kind"], meta.get("stage"), tuple(ckpt["names"]))
    ours = (cfg.arch, cfg.kind, cfg.stage if cfg.kind == "segmentation" else 2, tuple(names))
    if theirs != ours:
        raise ValueError(f"--resume: {path} is a {theirs[:3]} network of {len(theirs[3])} outputs, "
                         f"not the {ours[:3]} of {len(ours[3])} asked for")
    model.load_state_dict({k.removeprefix("module."): v for k, v in ckpt["state_dict"].items()})
    opt.load_state_dict(meta["resume"]["optimizer"])
    sched.load_state_dict(meta["resume"]["scheduler"])
    return {"epoch": int(meta["epoch"]), "step": int(meta["step"]), "init": meta.get("init"),
            "best_score": float(meta["resume"]["best_score"]), "best_epoch": meta["resume"]["best_epoch"]}


def init_weights(cfg: TrainConfig, model, names) -> dict:
    """``--init``: load ``cfg.init``'s weights into ``model``; returns what they were (for meta and log).

    The checkpoint must be the network this run trains: the same architecture,
    kind, stage, ``net_options`` and output names (input size may differ: the
    nets are fully convolutional). Errors name the file and what differs.
    """
    path = Path(cfg.init)
    ckpt = load_checkpoint(path)
    meta = ckpt["meta"]
    theirs = {"arch": ckpt["arch"], "kind": ckpt["kind"], "stage": meta.get("stage"),
              "net_options": dict(meta.get("net_options") or {}), "names": list(ckpt["names"])}
    ours = {"arch": cfg.arch, "kind": cfg.kind, "stage": cfg.stage if cfg.kind == "segmentation" else 2,
            "net_options": cfg.net_options, "names": list(names)}
    sizes = ("width", "stem_channels")
    widen = (theirs["net_options"] != ours["net_options"]
             and _without(theirs["net_options"], sizes) == _without(ours["net_options"], sizes))
    wrong = [f"{k} {theirs[k]!r} (this run: {ours[k]!r})" for k in ours
             if theirs[k] != ours[k] and not (k == "net_options" and widen)]
    if wrong:
        raise ValueError(f"--init {path}: not the network this run trains: {'; '.join(wrong)}")
    if widen:  # a narrower lite segmenter: the wider net starts computing what it computed
        try:
            widen_lite(model_from_checkpoint(ckpt, str(path)), model)
        except ValueError as exc:
            raise ValueError(f"--init {path}: cannot widen it to {ours['net_options']}: {exc}") from None
    else:
        try:
            model.load_state_dict({k.removeprefix("module."): v for k, v in ckpt["state_dict"].items()})
        except RuntimeError as exc:
            raise ValueError(f"--init {path}: weights do not fit: {str(exc).splitlines()[0]}") from None
    return {"path": str(path), "epoch": meta.get("epoch"), "input_size": ckpt["input_size"],
            "command": meta.get("command"), "data": meta.get("data"), "init": meta.get("init"),
            **({"widened_from": theirs["net_options"]} if widen else {})}


def _without(options: dict, keys) -> dict:
    return {k: v for k, v in options.items() if k not in keys}
