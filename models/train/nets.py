"""The two networks of the learned detector (PyTorch; training only).

Both are small fully convolutional encoder–decoders of depthwise-separable
blocks (MobileNet style), so that they run at hundreds of frame-views per
second on two CPU cores through onnxruntime.
"""

from __future__ import annotations

import torch
from torch import nn


def cbr(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


def dws(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    """Depthwise 3×3 (optionally strided / dilated) then pointwise 1×1."""
    return nn.Sequential(
        nn.Conv2d(cin, cin, 3, stride, dilation, dilation=dilation, groups=cin, bias=False),
        nn.BatchNorm2d(cin), nn.ReLU(inplace=True),
        nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class BallNet(nn.Module):
    """Stage 1: (B, 6, H, W) → (B, 4, H/2, W/2): heat logit, x/y offset, log radius."""

    def __init__(self) -> None:
        super().__init__()
        self.stem = cbr(6, 16, 2)
        self.e1 = nn.Sequential(dws(16, 32, 2), dws(32, 32))
        self.e2 = nn.Sequential(dws(32, 48, 2), dws(48, 48, dilation=2), dws(48, 48, dilation=4))
        self.d1 = dws(80, 32)
        self.d2 = dws(48, 24)
        self.head = nn.Conv2d(24, 4, 1)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        with torch.no_grad():
            self.head.bias.zero_()
            self.head.bias[0] = -2.19  # prior 0.1 (CenterNet)
            self.head.bias[1:3] = 0.5
            self.head.bias[3] = 2.3

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.stem(x)
        a = self.e1(s)
        b = self.e2(a)
        y = self.d1(torch.cat([self.up(b), a], 1))
        y = self.d2(torch.cat([self.up(y), s], 1))
        return self.head(y)


class MarkerNet(nn.Module):
    """Stage 2: (B, 3, S, S) crop → (B, 3, S/2, S/2): ball-mask, dot and X logits."""

    def __init__(self) -> None:
        super().__init__()
        self.stem = cbr(3, 16, 2)
        self.e1 = dws(16, 24)
        self.e2 = nn.Sequential(dws(24, 48, 2), dws(48, 48))
        self.e3 = nn.Sequential(dws(48, 64, 2), dws(64, 64, dilation=2), dws(64, 64, dilation=4))
        self.d1 = dws(112, 48)
        self.d2 = nn.Sequential(dws(72, 32), dws(32, 32))
        self.head = nn.Conv2d(32, 3, 1)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        with torch.no_grad():
            self.head.bias.copy_(torch.tensor([0.0, -2.19, -2.19]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.e1(self.stem(x))
        b = self.e2(s)
        c = self.e3(b)
        y = self.d1(torch.cat([self.up(c), b], 1))
        y = self.d2(torch.cat([self.up(y), s], 1))
        return self.head(y)
