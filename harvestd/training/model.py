"""The apple detector's network: a small residual backbone, a top-down feature pyramid merged at
stride 4, and a CenterNet/TTFNet-style head (a centre heatmap and the distances from each
position to the box's four sides).

The exported graph takes a float image (1, 3, H, W) in 0..255, H and W multiples of 32, and
returns the heatmap (1, 1, H/4, W/4) after the sigmoid and the boxes (1, 4, H/4, W/4) as
(x0, y0, x1, y1) in input pixels, continuous coordinates (the image spans 0..W).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812

STRIDE = 4
MEAN = (0.485 * 255, 0.456 * 255, 0.406 * 255)
STD = (0.229 * 255, 0.224 * 255, 0.225 * 255)


def conv_bn(c_in: int, c_out: int, stride: int = 1, groups: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, 1, groups=groups, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class Block(nn.Module):
    """A depthwise-separable residual block: 3x3 depthwise, 1x1 expand, 1x1 project."""

    def __init__(self, c: int, expand: int = 2) -> None:
        super().__init__()
        self.dw = nn.Sequential(nn.Conv2d(c, c, 3, 1, 1, groups=c, bias=False), nn.BatchNorm2d(c))
        self.pw = nn.Sequential(
            nn.Conv2d(c, c * expand, 1, bias=False),
            nn.BatchNorm2d(c * expand),
            nn.ReLU(inplace=True),
            nn.Conv2d(c * expand, c, 1, bias=False),
            nn.BatchNorm2d(c),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.pw(self.dw(x)))


def sep(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    """A depthwise-separable 3x3 convolution: 3x3 depthwise (at ``stride``), then 1x1 to the
    new width."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_in, 3, stride, 1, groups=c_in, bias=False),
        nn.BatchNorm2d(c_in),
        nn.Conv2d(c_in, c_out, 1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


def stage(c_in: int, c_out: int, blocks: int, full: bool = False) -> nn.Sequential:
    first = conv_bn(c_in, c_out, 2) if full else sep(c_in, c_out, 2)
    return nn.Sequential(first, *[Block(c_out) for _ in range(blocks)])


def _set_bias(conv: nn.Module, value: float) -> None:
    assert isinstance(conv, nn.Conv2d)
    assert conv.bias is not None
    nn.init.constant_(conv.bias, value)


class AppleNet(nn.Module):
    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, widths: tuple[int, ...] = (16, 40, 80, 144, 224), head: int = 40) -> None:
        super().__init__()
        w = widths
        self.stem = conv_bn(3, w[0], 2)  # /2
        self.s4 = stage(w[0], w[1], 1, full=True)  # /4
        self.s8 = stage(w[1], w[2], 3)  # /8
        self.s16 = stage(w[2], w[3], 4)  # /16
        self.s32 = stage(w[3], w[4], 2)  # /32
        self.lat = nn.ModuleList(nn.Conv2d(c, head, 1) for c in (w[1], w[2], w[3], w[4]))
        self.smooth = nn.ModuleList(sep(head, head) for _ in range(3))
        self.heat = nn.Sequential(sep(head, head), nn.Conv2d(head, 1, 1))
        self.box = nn.Sequential(sep(head, head), nn.Conv2d(head, 4, 1))
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1), persistent=False)
        _set_bias(self.heat[-1], -4.6)  # a prior of 0.01 on every position
        _set_bias(self.box[-1], 1.0)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        x = (x - self.mean) / self.std
        c4 = self.s4(self.stem(x))
        c8 = self.s8(c4)
        c16 = self.s16(c8)
        c32 = self.s32(c16)
        p: torch.Tensor = self.lat[3](c32)
        for level, c in ((2, c16), (1, c8), (0, c4)):
            p = F.interpolate(p, scale_factor=2.0, mode="nearest") + self.lat[level](c)
            p = self.smooth[level](p)
        return p

    def raw(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Heatmap logits and the side distances (input pixels, >= 0)."""
        p = self.features(x)
        return self.heat(p), F.relu(self.box(p)) * 16.0

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        logits, ltrb = self.raw(x)
        return torch.sigmoid(logits), distances_to_boxes(ltrb)


def distances_to_boxes(ltrb: torch.Tensor) -> torch.Tensor:
    # The positions' centres, built from the tensor itself so an exported graph keeps H and W
    # dynamic: (index + 0.5) * stride.
    ones = torch.ones_like(ltrb[:, 0])
    xs = (ones.cumsum(-1) - 0.5) * STRIDE
    ys = (ones.cumsum(-2) - 0.5) * STRIDE
    return torch.stack((xs - ltrb[:, 0], ys - ltrb[:, 1], xs + ltrb[:, 2], ys + ltrb[:, 3]), dim=1)
