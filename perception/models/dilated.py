"""Dilated segmentation networks: the paper's module (table 1) and a CPU-sized one.

Both map a normalised image (N, 3, H, W) (see ``common.preprocess``) to class logits
(N, C, H, W) at the input's resolution; the loss is the pixelwise soft-max of the
paper's eq. 5-6 (``nn.CrossEntropyLoss`` on the logits) and inference takes the
arg-max (eq. 7). The same module serves stage 1 (car on the full frame) and stage 2
(parts on the car crop) of the cascade (sec. 7.1.1); they are trained separately.

- :class:`DilatedVGG16` - table 1 (Yu & Koltun's front end): VGG-16 with pool4 and pool5
  dropped, conv5 at dilation 2, fc6 as a 7x7 conv at dilation 4 (4096 channels), fc7 1x1,
  a 1x1 classifier at 1/8 resolution and a learned 16x16 stride-8 deconvolution
  initialised to bilinear upsampling. Table 1 lists pool3 with stride 1, but its output
  (47 from 94) is that of stride 2, which is what Yu & Koltun use; stride 2 is built here.
- :class:`LiteDilatedNet` - depthwise-separable convs (MobileNet style) down to 1/8,
  residual dilated blocks (dilations 1, 2, 4, 8, 1) for context, a 1/4-resolution skip
  for the small parts (mirrors, lights), bilinear upsampling. ~0.1 M parameters.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


def _conv_relu(c_in: int, c_out: int, k: int = 3, dilation: int = 1) -> list[nn.Module]:
    pad = dilation * (k - 1) // 2
    return [nn.Conv2d(c_in, c_out, k, padding=pad, dilation=dilation), nn.ReLU(inplace=True)]


class DilatedVGG16(nn.Module):
    """Table 1 of the paper: the dilated VGG-16 module (376x376 input in the paper)."""

    def __init__(self, num_classes: int, dropout: float = 0.5):
        super().__init__()
        layers: list[nn.Module] = []
        c = 3
        for width, convs in ((64, 2), (128, 2), (256, 3)):  # conv1..conv3, each followed by a 2x2/2 pool
            for _ in range(convs):
                layers += _conv_relu(c, width)
                c = width
            layers.append(nn.MaxPool2d(2, 2))
        for _ in range(3):  # conv4_x, no pool4
            layers += _conv_relu(c, 512)
            c = 512
        for _ in range(3):  # conv5_x at dilation 2, no pool5
            layers += _conv_relu(512, 512, dilation=2)
        layers += _conv_relu(512, 4096, k=7, dilation=4) + [nn.Dropout2d(dropout)]  # fc6
        layers += _conv_relu(4096, 4096, k=1) + [nn.Dropout2d(dropout)]  # fc7
        layers.append(nn.Conv2d(4096, num_classes, 1))  # fc-final
        self.features = nn.Sequential(*layers)
        self.upsample = nn.ConvTranspose2d(num_classes, num_classes, 16, stride=8, padding=4,
                                           groups=num_classes, bias=False)
        with torch.no_grad():
            self.upsample.weight.copy_(bilinear_kernel(16).expand(num_classes, 1, 16, 16))
        self.num_classes = num_classes

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.upsample(self.features(x))
        return y if y.shape[-2:] == x.shape[-2:] else F.interpolate(y, size=x.shape[-2:], mode="bilinear",
                                                                    align_corners=False)


def bilinear_kernel(size: int) -> torch.Tensor:
    """(1, 1, size, size) bilinear-interpolation weights (FCN's deconvolution initialisation)."""
    factor = (size + 1) // 2
    centre = factor - 1 if size % 2 == 1 else factor - 0.5
    og = torch.arange(size, dtype=torch.float32)
    filt = 1 - (og - centre).abs() / factor
    return (filt[:, None] * filt[None, :])[None, None]


class SeparableConv(nn.Module):
    """Depthwise 3x3 (with dilation and stride) then pointwise 1x1, each with BN and ReLU;
    a residual connection when the shape is kept."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1, dilation: int = 1):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(c_in, c_in, 3, stride=stride, padding=dilation, dilation=dilation, groups=c_in, bias=False),
            nn.BatchNorm2d(c_in), nn.ReLU(inplace=True),
            nn.Conv2d(c_in, c_out, 1, bias=False), nn.BatchNorm2d(c_out))
        self.residual = stride == 1 and c_in == c_out

    def forward(self, x):
        y = self.body(x)
        return F.relu(y + x if self.residual else y, inplace=True)


class LiteDilatedNet(nn.Module):
    """The CPU segmenter: separable convs to 1/8, dilated context at 1/8, a 1/4 skip, bilinear up.

    ``fine_skip`` adds a second skip from the 1/2-resolution stem and classifies at 1/2
    instead of 1/4: a headlight or a mirror is often only 2-3 cells wide at 1/4 of the
    crop, so the coarse head cannot draw it (measured: IoU ~0.4 for lights, ~0.2 for
    mirrors after two epochs, against ~0.85 for body and windows).

    ``width`` (channels at 1/8; 1/4 has half) and ``stem_channels`` (the 1/2 stem and the fine
    head) size it; :func:`perception.models.grow.widen_lite` copies a narrower net into a wider one
    with the same function, so a wider net starts from a trained narrow one.
    """

    def __init__(self, num_classes: int, width: int = 64, dilations: tuple[int, ...] = (1, 2, 4, 8, 1),
                 fine_skip: bool = False, stem_channels: int = 16):
        super().__init__()
        if width < 8 or width % 2 or stem_channels < 4:
            raise ValueError(f"LiteDilatedNet: width must be an even number >= 8 and stem_channels >= 4, "
                             f"got width {width}, stem_channels {stem_channels}")
        w4, s = width // 2, stem_channels
        self.width, self.stem_channels = width, stem_channels
        self.to_quarter = nn.Sequential(  # [0:3] is the 1/2-resolution stem (the fine skip's input)
            nn.Conv2d(3, s, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(s), nn.ReLU(inplace=True),
            SeparableConv(s, w4, stride=2), SeparableConv(w4, w4))
        self.to_eighth = SeparableConv(w4, width, stride=2)
        self.context = nn.Sequential(*(SeparableConv(width, width, dilation=d) for d in dilations))
        self.skip = nn.Sequential(nn.Conv2d(w4, w4, 1, bias=False), nn.BatchNorm2d(w4), nn.ReLU(inplace=True))
        self.fuse = SeparableConv(width + w4, w4)
        self.fine = None
        if fine_skip:
            self.fine = nn.ModuleDict({"skip": nn.Sequential(nn.Conv2d(s, s, 1, bias=False), nn.BatchNorm2d(s),
                                                             nn.ReLU(inplace=True)),
                                       "fuse": SeparableConv(w4 + s, s)})
        self.classifier = nn.Conv2d(s if fine_skip else w4, num_classes, 1)
        self.num_classes = num_classes

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        half = self.to_quarter[:3](x)
        quarter = self.to_quarter[3:](half)
        ctx = self.context(self.to_eighth(quarter))
        ctx = F.interpolate(ctx, size=quarter.shape[-2:], mode="bilinear", align_corners=False)
        y = self.fuse(torch.cat([ctx, self.skip(quarter)], dim=1))
        if self.fine is not None:
            y = F.interpolate(y, size=half.shape[-2:], mode="bilinear", align_corners=False)
            y = self.fine["fuse"](torch.cat([y, self.fine["skip"](half)], dim=1))
        return F.interpolate(self.classifier(y), size=x.shape[-2:], mode="bilinear", align_corners=False)
