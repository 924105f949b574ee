"""Building blocks of STRNet shared by the current network (:mod:`damagemap.segment.model`) and the
first session's (:mod:`damagemap.segment.legacy`, weight format ``damagemap-strnet/1``).

Contract: every block maps a (B, C, H, W) float tensor to a (B, C', H', W') one; the submodule names
(and so the ``state_dict`` keys of a network built from them) are part of the weight-file format and
must not change, nor may what they compute: tests/test_segment_legacy.py holds the first network
to logits recorded before it shared these blocks, bit for bit (fork a block into model.py before
changing it for the current network alone).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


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


def make_act(name: str) -> nn.Module:
    """The activation called ``name`` (``relu``, ``swish`` or ``hswish``)."""
    if name == "relu":
        return nn.ReLU(inplace=True)
    if name == "swish":
        return Swish()
    if name == "hswish":
        return HSwish()
    raise ValueError(f"unknown activation {name!r}; expected relu, swish or hswish")


def conv_bn(cin: int, cout: int, k: int, *, stride: int = 1, groups: int = 1) -> nn.Sequential:
    """Conv k x k ('same' padding, no bias) followed by BatchNorm: keys ``0.weight``, ``1.*``."""
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, groups=groups, bias=False), nn.BatchNorm2d(cout))


class SqueezeExcite(nn.Module):
    """Channel attention: average -> FC (C/2) -> ReLU -> FC (C) -> H-sigmoid gate, ``x * s``.

    ``context`` (feature pixels; 0, the default, = the global average of the paper): on a map
    larger than ``context`` the average is taken around each pixel instead, so that a pixel's gate
    depends on what lies near it, not on the size of the window or where its edges fall. That
    local average is coarse, to stay cheap: the map is average-pooled in cells of
    ``q = max(2, context // 4)`` pixels, a box mean of ``n`` cells (odd, ``n q`` ~ ``context``:
    1.0-1.25x it) is taken over the cells, the gate is computed per cell (the FCs run on the cell
    grid) and upsampled bilinearly. A map no larger than ``context`` takes the global average, so
    a network trained on crops of that size computes exactly the same there.
    """

    def __init__(self, channels: int, reduction: int = 2, *, context: int = 0):
        super().__init__()
        hidden = max(8, channels // reduction)
        self.fc1 = nn.Conv2d(channels, hidden, 1)
        self.fc2 = nn.Conv2d(hidden, channels, 1)
        self.gate = HSigmoid()
        self.context = int(context)

    def _gate(self, s: torch.Tensor) -> torch.Tensor:
        return self.gate(self.fc2(F.relu(self.fc1(s), inplace=True)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k = self.context
        if k <= 0 or max(x.shape[-2:]) <= k:
            return x * self._gate(F.adaptive_avg_pool2d(x, 1))
        q = max(2, k // 4)
        n = max(3, round(k / q) | 1)
        cells = F.avg_pool2d(x, q, stride=q, ceil_mode=True)
        g = self._gate(F.avg_pool2d(cells, n, stride=1, padding=n // 2, count_include_pad=False))
        return x * F.interpolate(g, size=x.shape[-2:], mode="bilinear", align_corners=False)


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
            layers += [conv_bn(cin, expanded, 1), make_act(act)]
        layers += [conv_bn(expanded, expanded, kernel, stride=dw_stride, groups=expanded), make_act(act)]
        if config in (2, 3):
            layers.append(SqueezeExcite(expanded))
        layers.append(conv_bn(expanded, cout, 1))
        self.body = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.config == 3:
            y = self.body(F.avg_pool2d(x, 2, ceil_mode=True))
            y = F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)
        else:
            y = self.body(x)
        return x + y if self.residual else y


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
