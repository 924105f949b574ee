"""The first session's STRNet (stride 8, full-resolution stem and 120-channel full-resolution head),
kept so that weight files of that network (format ``damagemap-strnet/1``) still load, and so that
``benchmarks/bench_segment.py`` can time it beside the current network in one run (before/after).
Not used by default: :mod:`damagemap.segment.model` is the network that is trained and shipped.

Its blocks are those of :mod:`damagemap.segment.blocks`. The first session wrote H-swish and
H-sigmoid out as ``x * relu6(x + 3) / 6`` and ``relu6(x + 3) / 6``; the fused kernels the blocks use
give the same floats (tests/test_segment_legacy.py holds this network's logits, eval, train and
inference mode, to a reference made before the blocks were shared, bit for bit)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from damagemap.segment.blocks import AttentionBlock, HSwish, STRModule
from damagemap.segment.blocks import conv_bn as _conv_bn
from damagemap.segment.model import count_parameters  # noqa: F401  (re-exported)

STRIDE = 8  # H and W must be multiples of this (three stride-2 stages)
TRUNK = 24
MEAN = (0.5, 0.5, 0.5)
STD = (0.25, 0.25, 0.25)


# (config, expanded width, kernel, stride, activation) per module: DESIGN.md's table.
ENCODER_TABLE = (
    (2, 24, 3, 2, "relu"),
    (1, 48, 3, 1, "relu"),    # 1/2-resolution widths cut from 108/132 for CPU speed (docs/segment.md)
    (1, 72, 3, 1, "relu"),    # output: the 1/2-resolution skip
    (2, 144, 5, 2, "swish"),  # -> 1/4
    (3, 360, 5, 1, "swish"),
    (3, 360, 5, 1, "swish"),
    (2, 180, 5, 1, "swish"),
    (3, 216, 5, 1, "swish"),  # output: the 1/4-resolution skip
    (2, 432, 5, 2, "swish"),  # -> 1/8
    (3, 864, 5, 1, "swish"),
    (3, 864, 5, 1, "swish"),
)
SKIP_AFTER = {2: "half", 7: "quarter"}


class STRNetV1(nn.Module):
    """STRNet: (B, 3, H, W) RGB 0..1 -> (B, 1, H, W) crack logits; H, W multiples of STRIDE."""

    def __init__(self):
        super().__init__()
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1), persistent=False)
        self.stem = nn.Sequential(_conv_bn(3, TRUNK, 3), HSwish())
        self.encoder = nn.ModuleList(
            STRModule(cfg, TRUNK, exp, TRUNK, k, s, act) for cfg, exp, k, s, act in ENCODER_TABLE)
        self.att1 = AttentionBlock(TRUNK, 48, pool=8)            # 1/8 -> 1/4
        self.att2 = AttentionBlock(48 + TRUNK, 48, pool=16)       # 1/4 (+ skip) -> 1/2
        self.coarse = nn.Sequential(                     # 1/2 (+ skip) -> full, 72 channels
            _conv_bn(48 + TRUNK, 48 + TRUNK, 3, groups=48 + TRUNK), HSwish(),
            _conv_bn(48 + TRUNK, 72, 1), HSwish())
        self.head = nn.Conv2d(TRUNK + 72 + TRUNK, 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[2] % STRIDE or x.shape[3] % STRIDE:
            raise ValueError(f"STRNet expects (B, 3, H, W) with H, W multiples of {STRIDE}; got {tuple(x.shape)}")
        x = (x - self.mean) / self.std
        stem = self.stem(x)
        y, skips = stem, {}
        for i, module in enumerate(self.encoder):
            y = module(y)
            if i in SKIP_AFTER:
                skips[SKIP_AFTER[i]] = y
        y = self.att1(y)
        y = self.att2(torch.cat([y, skips["quarter"]], dim=1))
        half = torch.cat([y, skips["half"]], dim=1)
        coarse = F.interpolate(self.coarse(half), scale_factor=2, mode="bilinear", align_corners=False)
        half_up = F.interpolate(skips["half"], scale_factor=2, mode="bilinear", align_corners=False)
        return self.head(torch.cat([stem, coarse, half_up], dim=1))
