"""Small U-Net fully convolutional network for the pick, query and key streams.

The paper's streams are FCNs (the Ravens backbone is a 43-layer ResNet); three of these run
per sample on a 2-core CPU here, so the net is kept narrow: one 3x3 conv per level, channels
``width * 2**i`` at level ``i`` (the bottleneck keeps the channels of the level above it),
decoder levels halving the channels as they upsample. GroupNorm, not BatchNorm, so train and
eval behave the same at batch 1. A dilated residual block at the bottleneck widens the receptive
field (the pick must compare regions far apart in the current and goal images) at low cost.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["FCN"]


def _groups(channels: int) -> int:
    for g in (8, 4, 2):
        if channels % g == 0:
            return g
    return 1


class _ConvBlock(nn.Sequential):
    def __init__(self, cin: int, cout: int, dilation: int = 1) -> None:
        super().__init__(
            nn.Conv2d(cin, cout, 3, padding=dilation, dilation=dilation, bias=False),
            nn.GroupNorm(_groups(cout), cout),
            nn.ReLU(inplace=True),
        )


class FCN(nn.Module):
    """U-Net: stem, ``depth`` max-pool downsamplings, bilinear upsampling with skip connections.

    Output has the input's height and width, which must be divisible by ``2**depth``.
    """

    def __init__(self, in_channels: int = 6, out_channels: int = 1, width: int = 32, depth: int = 3) -> None:
        super().__init__()
        if depth < 1:
            raise ValueError("depth must be at least 1")
        self.depth = depth
        chans = [width * 2 ** min(i, depth - 1) for i in range(depth + 1)]
        self.stem = _ConvBlock(in_channels, chans[0])
        self.down = nn.ModuleList(_ConvBlock(chans[i], chans[i + 1]) for i in range(depth))
        self.bottleneck = _ConvBlock(chans[depth], chans[depth], dilation=2)
        # Decoder level i (from the bottom): upsampled features + skip at level i -> out_ch[i].
        up_in = chans[depth]
        self.up = nn.ModuleList()
        for i in reversed(range(depth)):
            out = chans[max(i - 1, 0)]
            self.up.append(_ConvBlock(up_in + chans[i], out))
            up_in = out
        self.head = nn.Conv2d(up_in, out_channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        """(B, in_channels, H, W) -> (B, out_channels, H, W)."""
        h, w = x.shape[-2:]
        factor = 2**self.depth
        if h % factor or w % factor:
            raise ValueError(f"FCN with depth {self.depth} needs H and W divisible by {factor}, got {h}x{w}")
        skips = [self.stem(x)]
        for block in self.down:
            skips.append(block(F.max_pool2d(skips[-1], 2)))
        y = skips.pop()
        y = y + self.bottleneck(y)
        for block in self.up:
            skip = skips.pop()
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = block(torch.cat([y, skip], dim=1))
        return self.head(y)
