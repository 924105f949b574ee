"""STRNet (Kang & Cha 2022): a small encoder-decoder that maps an RGB image to crack logits.

Contract: ``STRNet()(x)`` takes ``x`` of shape (B, 3, H, W), float32 RGB in 0..1 (normalised inside
the network), H and W multiples of :data:`STRIDE` (callers pad: see :mod:`damagemap.segment.infer`),
and returns logits of shape (B, 1, H, W); ``sigmoid`` gives the crack probability per pixel.

Layout (the paper's layer table was not found; this follows DESIGN.md "Stage notes: Segmentation",
shifted down one octave so that no layer runs at full resolution; docs/segment.md lists each
departure and its measured gain):

* stem: pixel-unshuffle x2 (space-to-depth: lossless, each 2x2 block becomes 12 channels), then
  conv 3x3 to 24 channels at 1/2 resolution, kept as the high-resolution skip;
* encoder: 11 STR modules over a 24-channel trunk (expanded width = 24 x ratio) in three
  configurations: ``1`` inverted residual without attention, ``2`` with squeeze-and-excitation
  (optionally strided), ``3`` "down-up": the module runs at half the resolution and the
  result is upsampled back before the residual sum. SE gates use H-sigmoid; activations are ReLU
  (modules 1-3, 1/4 resolution), H-swish (modules 4-9, 1/8) and learnable Swish
  ``x * sigmoid(beta x)`` with ``beta`` a parameter (modules 10-11, 1/16);
* decoder: two attention blocks (Q, K, V by pointwise conv, softmax attention over positions with
  K/V pooled to bound memory, concatenation with the input, transposed conv x2) from 1/16 to 1/4
  resolution, each concatenated with the encoder skip of that resolution; coarse upsampling
  (depthwise-separable conv 3x3 to 72 channels at 1/4, then pixel-shuffle x2 to 18 channels at
  1/2); head: concatenation [stem 24, coarse 18] -> conv 3x3 -> 4 channels -> pixel-shuffle x2
  -> 1 logit at full resolution (sub-pixel output).

About 2 M parameters: :func:`count_parameters` reports the exact count.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

STRIDE = 16  # H and W must be multiples of this (unshuffle x2 and three stride-2 stages)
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
    """Hard sigmoid ``relu6(x + 3) / 6`` (one fused kernel: ``F.hardsigmoid``)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.hardsigmoid(x)


class HSwish(nn.Module):
    """Hard swish ``x * relu6(x + 3) / 6`` (one fused kernel, in place at inference)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.hardswish(x, inplace=not torch.is_grad_enabled())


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


# (config, expanded width, kernel, stride, activation) per module: DESIGN.md's table. Resolutions
# are one octave lower than the table's (the stem unshuffles x2): modules 1-3 at 1/4, 4-8 at 1/8,
# 9-11 at 1/16; H-swish replaces learnable Swish at 1/8 and in module 9 (docs/segment.md: its measured cost).
ENCODER_TABLE = (
    (2, 24, 3, 2, "relu"),      # -> 1/4
    (1, 48, 3, 1, "relu"),      # 1/4-resolution widths cut from 108/132 (docs/segment.md)
    (1, 72, 3, 1, "relu"),      # output: the 1/4-resolution skip
    (2, 144, 5, 2, "hswish"),   # -> 1/8
    (3, 360, 5, 1, "hswish"),
    (3, 360, 5, 1, "hswish"),
    (2, 180, 5, 1, "hswish"),
    (3, 216, 5, 1, "hswish"),   # output: the 1/8-resolution skip
    (2, 432, 5, 2, "hswish"),   # -> 1/16 (its expansion runs at 1/8)
    (3, 864, 5, 1, "swish"),
    (3, 864, 5, 1, "swish"),
)
SKIP_AFTER = {2: "quarter", 7: "eighth"}
COARSE = 72   # coarse-upsampling width at 1/4 resolution (pixel-shuffled to COARSE // 4 at 1/2)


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


class STRNet(nn.Module):
    """STRNet: (B, 3, H, W) RGB 0..1 -> (B, 1, H, W) crack logits; H, W multiples of STRIDE."""

    def __init__(self):
        super().__init__()
        self.register_buffer("mean", torch.tensor(MEAN).repeat_interleave(4).view(1, 12, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).repeat_interleave(4).view(1, 12, 1, 1), persistent=False)
        self.stem = nn.Sequential(_conv_bn(12, TRUNK, 3), HSwish())     # 1/2 resolution
        self.encoder = nn.ModuleList(
            STRModule(cfg, TRUNK, exp, TRUNK, k, s, act) for cfg, exp, k, s, act in ENCODER_TABLE)
        self.att1 = AttentionBlock(TRUNK, 48, pool=4)                 # 1/16 -> 1/8
        self.att2 = AttentionBlock(48 + TRUNK, 48, pool=16)           # 1/8 (+ skip) -> 1/4
        self.coarse = nn.Sequential(                                  # 1/4 (+ skip) -> 1/2
            _conv_bn(48 + TRUNK, 48 + TRUNK, 3, groups=48 + TRUNK), HSwish(),
            _conv_bn(48 + TRUNK, COARSE, 1), HSwish(), nn.PixelShuffle(2))
        self.head = nn.Sequential(nn.Conv2d(TRUNK + COARSE // 4, 4, 3, padding=1), nn.PixelShuffle(2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[2] % STRIDE or x.shape[3] % STRIDE:
            raise ValueError(f"STRNet expects (B, 3, H, W) with H, W multiples of {STRIDE}; got {tuple(x.shape)}")
        x = (F.pixel_unshuffle(x, 2) - self.mean) / self.std
        stem = self.stem(x)
        y, skips = stem, {}
        for i, module in enumerate(self.encoder):
            y = module(y)
            if i in SKIP_AFTER:
                skips[SKIP_AFTER[i]] = y
        y = self.att1(y)
        y = self.att2(torch.cat([y, skips["eighth"]], dim=1))
        coarse = self.coarse(torch.cat([y, skips["quarter"]], dim=1))
        return self.head(torch.cat([stem, coarse], dim=1))


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters (the paper: about 2 M)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
