"""Self-attention across the samples of one ray (the "A" of ABM-Nerfacto).

``RayAttention(width, heads)`` maps ``(R, S, width)`` -> ``(R, S, width)``: multi-head scaled
dot-product attention among the ``S`` samples of each of the ``R`` rays, added back residually
(``x + W_o softmax(QK^T / sqrt(d_head)) V``) so a freshly initialised block is close to the identity
path and training starts like the plain MLP. With ``width=256, heads=8`` the head size is 32, the
paper's layout. Consequence: a sample's output depends on the other samples of its ray, so the field
is only defined along rays (see :func:`damagemap.field.render_depth_maps`).
"""

from __future__ import annotations

import torch
from torch import nn


class RayAttention(nn.Module):
    def __init__(self, width: int, heads: int = 8):
        super().__init__()
        if width % heads:
            raise ValueError(f"attention width {width} is not divisible by {heads} heads")
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)
        self.out = nn.Linear(width, width)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        r, s, c = x.shape
        q, k, v = self.qkv(x).view(r, s, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        y = torch.nn.functional.scaled_dot_product_attention(q, k, v)  # (R, heads, S, d)
        return x + self.out(y.transpose(1, 2).reshape(r, s, c))
