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
  result is upsampled back before the residual sum. SE gates use H-sigmoid, and each SE block
  averages over :data:`SE_CONTEXT` = 160 input px around each pixel (the training crop) rather than
  over the whole window, so that a large image's map does not depend on how it is tiled
  (:class:`~damagemap.segment.blocks.SqueezeExcite`; on 160-px crops both are the same;
  ``set_se_context(0)`` restores the paper's global average); activations are ReLU
  (modules 1-3, 1/4 resolution), H-swish (modules 4-9, 1/8) and learnable Swish
  ``x * sigmoid(beta x)`` with ``beta`` a parameter (modules 10-11, 1/16);
* decoder: two attention blocks (Q, K, V by pointwise conv, softmax attention over positions with
  K/V pooled to bound memory, concatenation with the input, transposed conv x2) from 1/16 to 1/4
  resolution, each concatenated with the encoder skip of that resolution; coarse upsampling
  (depthwise-separable conv 3x3 to 72 channels at 1/4, then pixel-shuffle x2 to 18 channels at
  1/2); head: concatenation [stem 24, coarse 18] -> conv 3x3 -> 4 channels -> pixel-shuffle x2
  -> 1 logit at full resolution (sub-pixel output).

About 2 M parameters: :func:`count_parameters` reports the exact count.

Option ``STRNet(width=W)`` (default 1.0 = the network above): every channel count (trunk, expanded
widths, decoder and coarse widths) scaled by W, for the study of a larger net (W = 2: about 4x the
parameters and 2x the training time per step on this CPU). Weight files record W as
``meta["width"]``.

Option ``STRNet(fullres=C)`` (C > 0; default 0 = the network above, unchanged): a residual refiner at
full resolution after the head: conv 3x3 on [normalised RGB, head logit] (4 -> C channels), H-swish,
conv 3x3 (C -> 1), added to the head logit; the last conv starts at zero, so a warm start computes
the same logits. Weight files record C as ``meta["fullres"]`` (:mod:`damagemap.segment.weights`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from damagemap.segment.blocks import (  # noqa: F401  (HSigmoid, Swish, SqueezeExcite: re-exported)
    AttentionBlock, HSigmoid, HSwish, SqueezeExcite, STRModule, Swish)
from damagemap.segment.blocks import conv_bn as _conv_bn

STRIDE = 16  # H and W must be multiples of this (unshuffle x2 and three stride-2 stages)
TRUNK = 24
MEAN = (0.5, 0.5, 0.5)
STD = (0.25, 0.25, 0.25)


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
SE_CONTEXT = 160  # input px each SE block averages over (the training crop; 0 = whole window)


class STRNet(nn.Module):
    """STRNet: (B, 3, H, W) RGB 0..1 -> (B, 1, H, W) crack logits; H, W multiples of STRIDE."""

    def __init__(self, *, fullres: int = 0, se_context: int = SE_CONTEXT, width: float = 1.0):
        super().__init__()
        if not 0.25 <= width <= 8:
            raise ValueError(f"width must be in [0.25, 8], got {width}")
        self.fullres, self.width = int(fullres), float(width)
        trunk, dec, coarse = (_scaled(c, width) for c in (TRUNK, 48, COARSE))
        self.trunk = trunk
        self.register_buffer("mean", torch.tensor(MEAN).repeat_interleave(4).view(1, 12, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).repeat_interleave(4).view(1, 12, 1, 1), persistent=False)
        self.stem = nn.Sequential(_conv_bn(12, trunk, 3), HSwish())     # 1/2 resolution
        self.encoder = nn.ModuleList(STRModule(cfg, trunk, _scaled(exp, width), trunk, k, s, act)
                                     for cfg, exp, k, s, act in ENCODER_TABLE)
        self.set_se_context(se_context)
        self.att1 = AttentionBlock(trunk, dec, pool=4)                # 1/16 -> 1/8
        self.att2 = AttentionBlock(dec + trunk, dec, pool=16)         # 1/8 (+ skip) -> 1/4
        self.coarse = nn.Sequential(                                  # 1/4 (+ skip) -> 1/2
            _conv_bn(dec + trunk, dec + trunk, 3, groups=dec + trunk), HSwish(),
            _conv_bn(dec + trunk, coarse, 1), HSwish(), nn.PixelShuffle(2))
        self.head = nn.Sequential(nn.Conv2d(trunk + coarse // 4, 4, 3, padding=1), nn.PixelShuffle(2))
        if self.fullres > 0:  # optional full-resolution residual refiner (module docstring)
            self.refine = nn.Sequential(nn.Conv2d(4, self.fullres, 3, padding=1), HSwish(),
                                        nn.Conv2d(self.fullres, 1, 3, padding=1))
            nn.init.zeros_(self.refine[2].weight)
            nn.init.zeros_(self.refine[2].bias)

    def set_se_context(self, px: int) -> None:
        """Make every SE block average over ``px`` input pixels around each pixel (0: the whole
        window); each block's context in its own pixels is ``px`` over its stride."""
        self.se_context, stride = int(px), 2  # the stem works at 1/2
        for module, (cfg, _, _, s, _) in zip(self.encoder, ENCODER_TABLE):
            at = stride * (2 if cfg == 3 else s)  # config 3 runs at half resolution; SE follows the strided conv
            for se in module.modules():
                if isinstance(se, SqueezeExcite):
                    se.context = max(1, self.se_context // at) if self.se_context > 0 else 0
            stride *= s

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[2] % STRIDE or x.shape[3] % STRIDE:
            raise ValueError(f"STRNet expects (B, 3, H, W) with H, W multiples of {STRIDE}; got {tuple(x.shape)}")
        rgb = x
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
        logit = self.head[1](self._head_conv(stem, coarse))
        if self.fullres <= 0:
            return logit
        feats = torch.cat([(rgb - MEAN[0]) / STD[0], logit], dim=1)  # MEAN, STD equal per channel
        return logit + self.refine(feats)

    def _head_conv(self, stem: torch.Tensor, coarse: torch.Tensor) -> torch.Tensor:
        """``head[0]`` on ``cat([stem, coarse])``, as the sum of its two halves: the same linear map
        without the concatenation, which cost more than the conv itself on channels-last tensors
        (docs/benchmarks/segment.md, "Seventeenth session")."""
        conv = self.head[0]
        w = conv.weight
        return (F.conv2d(stem, w[:, :self.trunk], conv.bias, padding=1)
                + F.conv2d(coarse, w[:, self.trunk:], None, padding=1))


def _scaled(channels: int, width: float) -> int:
    """``channels`` x ``width``, rounded to a multiple of 4 (the coarse width is pixel-shuffled x2)."""
    return channels if width == 1 else max(4, int(round(channels * width / 4)) * 4)


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters (the paper: about 2 M)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
