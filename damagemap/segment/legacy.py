"""The first session's STRNet (stride 8, full-resolution stem and 120-channel full-resolution head),
kept so that weight files of that network (format ``damagemap-strnet/1``) still load, and so that
``benchmarks/bench_segment.py`` can time it beside the current network in one run (before/after).
Not used by default: :mod:`damagemap.segment.model` is the network that is trained and shipped."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

STRIDE = 8  # H and W must be multiples of this (three stride-2 stages)
TRUNK = 24
MEAN = (0.5, 0.5, 0.5)
STD = (0.25, 0.25, 0.25)


class Swish(nn.Module):
    """Learnable Swish: ``x * sigmoid(beta * x)`` with ``beta`` a trained parameter (init 1)."""

    def __init__(self, beta: float = 1.0):
        super().__init__()
        self.beta = nn.Parameter(torch.tensor(float(beta)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(self.beta * x)


class HSigmoid(nn.Module):
    """Hard sigmoid ``relu6(x + 3) / 6``."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu6(x + 3.0) / 6.0


class HSwish(nn.Module):
    """Hard swish ``x * relu6(x + 3) / 6``."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * F.relu6(x + 3.0) / 6.0


def _act(name: str) -> nn.Module:
    if name == "relu":
        return nn.ReLU(inplace=True)
    if name == "swish":
        return Swish()
    if name == "hswish":
        return HSwish()
    raise ValueError(f"unknown activation {name!r}; expected relu, swish or hswish")


class SqueezeExcite(nn.Module):
    """Channel attention: global average -> FC (C/2) -> ReLU -> FC (C) -> H-sigmoid gate, ``x * s``."""

    def __init__(self, channels: int, reduction: int = 2):
        super().__init__()
        hidden = max(8, channels // reduction)
        self.fc1 = nn.Conv2d(channels, hidden, 1)
        self.fc2 = nn.Conv2d(hidden, channels, 1)
        self.gate = HSigmoid()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = F.adaptive_avg_pool2d(x, 1)
        s = self.gate(self.fc2(F.relu(self.fc1(s), inplace=True)))
        return x * s


def _conv_bn(cin: int, cout: int, k: int, *, stride: int = 1, groups: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, groups=groups, bias=False), nn.BatchNorm2d(cout))


class STRModule(nn.Module):
    """One STR module over the trunk: expand (1x1) -> depthwise (k x k) [-> SE] -> project (1x1).

    ``config`` 1: no SE, stride 1, residual. 2: SE, stride 1 (residual) or 2. 3: SE, "down-up": the
    module runs on the input average-pooled x2 and its result is upsampled x2 (bilinear) before the
    residual sum (a wider receptive field at a quarter of the cost).
    """

    def __init__(self, config: int, cin: int, expanded: int, cout: int, kernel: int, stride: int, act: str):
        super().__init__()
        if config not in (1, 2, 3):
            raise ValueError(f"STR config must be 1, 2 or 3, got {config}")
        self.config, self.stride = config, stride
        dw_stride = 1 if config == 3 else stride
        layers: list[nn.Module] = []
        if expanded != cin:
            layers += [_conv_bn(cin, expanded, 1), _act(act)]
        layers += [_conv_bn(expanded, expanded, kernel, stride=dw_stride, groups=expanded), _act(act)]
        if config in (2, 3):
            layers.append(SqueezeExcite(expanded))
        layers.append(_conv_bn(expanded, cout, 1))
        self.body = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.config == 3:
            y = self.body(F.avg_pool2d(x, 2, ceil_mode=True))
            y = F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)
        else:
            y = self.body(x)
        return x + y if self.residual else y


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


class AttentionBlock(nn.Module):
    """Q, K, V by pointwise conv; softmax(Q K^T / sqrt(d)) V over positions (K, V average-pooled
    by ``pool`` to bound memory); concatenate with the input; transposed conv x2 to ``cout``."""

    def __init__(self, cin: int, cout: int, *, d: int = 32, pool: int = 4):
        super().__init__()
        self.q, self.k, self.v = nn.Conv2d(cin, d, 1), nn.Conv2d(cin, d, 1), nn.Conv2d(cin, cin, 1)
        self.pool, self.scale = pool, d ** -0.5
        self.up = nn.Sequential(nn.ConvTranspose2d(2 * cin, cout, 2, stride=2, bias=False),
                                nn.BatchNorm2d(cout), HSwish())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        kv = F.avg_pool2d(x, self.pool, ceil_mode=True) if min(h, w) >= self.pool else x
        q = self.q(x).flatten(2).transpose(1, 2)             # (B, HW, d)
        k = self.k(kv).flatten(2)                             # (B, d, hw)
        v = self.v(kv).flatten(2).transpose(1, 2)             # (B, hw, C)
        attn = torch.softmax((q @ k) * self.scale, dim=-1)    # (B, HW, hw)
        a = (attn @ v).transpose(1, 2).reshape(b, c, h, w)
        return self.up(torch.cat([x, a], dim=1))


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


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters (the paper: about 2 M)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
