"""Widening a trained lite segmenter: a wider ``LiteDilatedNet`` that computes what the narrow one did.

Training a wider part segmenter from scratch on the 2 CPU cores here costs hours that the narrow
one's training already spent (weights/lite/MODEL_CARD.md: ~4 h for the focus network's lineage).
:func:`widen_lite` instead copies a trained narrow net into a wider one so that the wider one
starts with the same outputs, and training only has to find what the new channels add:

- every old channel keeps its weights, at its place in the wider layout (the two concatenations,
  ``[context | 1/4 skip]`` and ``[fused | 1/2 stem]``, move the second block up by the growth of
  the first);
- a new channel keeps the wider net's fresh initialisation for what it reads, and every weight
  that reads a new channel into an old one (or into the classifier) is zero, so no old channel and
  no logit sees the new ones until training moves those weights off zero (they get gradients at once:
  the new channels' activations are not zero).

Per-channel operations (depthwise convs, batch norm, ReLU, the residual adds, the bilinear
resizes) keep the channels apart, so the wider net's logits equal the narrow one's (in eval mode
and, with the same batch, in training mode); tests/unit/test_grow.py checks it.
"""

from __future__ import annotations

import torch

from .dilated import LiteDilatedNet


def _spaces(net: LiteDilatedNet) -> dict[str, list[int]]:
    """Each channel space of ``net`` as the list of its blocks' sizes (a concatenation has two)."""
    w, w4, s = net.width, net.width // 2, net.stem_channels
    return {"rgb": [3], "stem": [s], "quarter": [w4], "eighth": [w], "cat_fuse": [w, w4], "cat_fine": [w4, s],
            "classes": [net.num_classes]}


def _index(old_blocks: list[int], new_blocks: list[int]) -> torch.Tensor:
    """Where each old channel sits among the new ones: block by block, at the start of its block."""
    out, start = [], 0
    for n_old, n_new in zip(old_blocks, new_blocks):
        out.extend(range(start, start + n_old))
        start += n_new
    return torch.tensor(out, dtype=torch.long)


def _layout(net: LiteDilatedNet) -> dict[str, tuple[str, str]]:
    """``{parameter or buffer prefix: (output space, input space)}`` for every layer of ``net``."""
    out: dict[str, tuple[str, str]] = {}

    def conv(prefix, c_out, c_in):
        out[prefix] = (c_out, c_in)

    def bn(prefix, c):
        out[prefix] = (c, "")

    def sep(prefix, c_in, c_out):  # SeparableConv: body.0 depthwise, body.1 BN, body.3 pointwise, body.4 BN
        out[f"{prefix}.body.0"] = (c_in, "")
        bn(f"{prefix}.body.1", c_in)
        conv(f"{prefix}.body.3", c_out, c_in)
        bn(f"{prefix}.body.4", c_out)

    conv("to_quarter.0", "stem", "rgb")
    bn("to_quarter.1", "stem")
    sep("to_quarter.3", "stem", "quarter")
    sep("to_quarter.4", "quarter", "quarter")
    sep("to_eighth", "quarter", "eighth")
    for i, _ in enumerate(net.context):
        sep(f"context.{i}", "eighth", "eighth")
    conv("skip.0", "quarter", "quarter")
    bn("skip.1", "quarter")
    sep("fuse", "cat_fuse", "quarter")
    if net.fine is not None:
        conv("fine.skip.0", "stem", "stem")
        bn("fine.skip.1", "stem")
        sep("fine.fuse", "cat_fine", "stem")
    conv("classifier", "classes", "stem" if net.fine is not None else "quarter")
    return out


def _check(old: LiteDilatedNet, new: LiteDilatedNet) -> None:
    problems = []
    if (old.fine is None) != (new.fine is None):
        problems.append(f"fine_skip {old.fine is not None} vs {new.fine is not None}")
    if old.num_classes != new.num_classes:
        problems.append(f"{old.num_classes} vs {new.num_classes} classes")
    if len(old.context) != len(new.context) or any(
            a.body[0].dilation != b.body[0].dilation for a, b in zip(old.context, new.context)):
        problems.append("different context dilations")
    if new.width < old.width or new.stem_channels < old.stem_channels:
        problems.append(f"width {old.width} -> {new.width}, stem_channels {old.stem_channels} -> "
                        f"{new.stem_channels} (a net can only grow)")
    if problems:
        raise ValueError(f"widen_lite: the nets differ beyond their widths: {'; '.join(problems)}")


@torch.no_grad()
def widen_lite(old: LiteDilatedNet, new: LiteDilatedNet) -> LiteDilatedNet:
    """Copy ``old``'s weights into ``new`` (same options, at least as wide) so that ``new`` computes the
    same logits; returns ``new``. Raises ValueError when the nets differ beyond their widths."""
    _check(old, new)
    old_sp, new_sp = _spaces(old), _spaces(new)
    index = {k: _index(old_sp[k], new_sp[k]) for k in new_sp}
    layout, new_state = _layout(new), new.state_dict()
    missing = [name for name in old.state_dict() if name.rsplit(".", 1)[0] not in layout]
    if missing:
        raise ValueError(f"widen_lite: no place for {sorted(missing)}")
    for name, old_t in old.state_dict().items():
        c_out, c_in = layout[name.rsplit(".", 1)[0]]
        t = new_state[name]
        if t.ndim == 0:  # BN's num_batches_tracked
            t.copy_(old_t)
            continue
        rows = index[c_out]
        if t.ndim == 4 and c_in:  # a full conv: zero what reads new channels, then the old block
            cols = index[c_in]
            t[rows] = 0.0
            t[rows[:, None], cols[None, :]] = old_t
        else:  # depthwise conv, BN vectors, a bias: one value (or kernel) per output channel
            t[rows] = old_t
    new.load_state_dict(new_state)
    return new

