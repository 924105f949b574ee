"""Networks of the field, all in the field's normalised frame.

- :class:`ProposalDensity`: a small hash grid + one tiny hidden layer -> density, for proposal sampling.
- :class:`RadianceField`: DANN-A (hash grid -> MLP -> density and a ``geo_features``-d feature) and
  DANN-B (SH(view direction) up to ``sh_degree``, 16 values at degree 3, + geometry feature + appearance embedding -> MLP -> RGB in [0, 1]),
  with optional 8-head self-attention after DANN-A's and DANN-B's 2nd hidden layer across a ray's
  samples. Inputs are per ray: positions ``(R, S, 3)`` (contracted frame mapped to [0, 1]), unit
  directions ``(R, 3)``, image indices ``(R,)`` (``None`` at inference: the mean embedding is used).

Densities use a truncated exponential (``exp`` whose gradient is clamped) as nerfacto does; every
output is finite for any finite input.
"""

from __future__ import annotations

import torch
from torch import nn

from damagemap.field.attention import RayAttention
from damagemap.field.encodings import HashGrid, spherical_harmonics

EXP_CLAMP = 15.0  # exp(15) ≈ 3.3e6: densities beyond that saturate every interval anyway


class _TruncExp(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return torch.exp(x.clamp(max=EXP_CLAMP))

    @staticmethod
    def backward(ctx, g):
        (x,) = ctx.saved_tensors
        return g * torch.exp(x.clamp(-EXP_CLAMP, EXP_CLAMP))


def trunc_exp(x: torch.Tensor) -> torch.Tensor:
    return _TruncExp.apply(x)


class RayMLP(nn.Module):
    """MLP on ``(R, S, in)`` with ReLU hidden layers and optional attention after hidden layer ``attention_after``."""

    def __init__(self, d_in: int, hidden: int, layers: int, d_out: int, *, attention_after: int | None = None,
                 heads: int = 8):
        super().__init__()
        dims = [d_in] + [hidden] * layers
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.attention_after = attention_after
        self.attention = RayAttention(hidden, heads) if attention_after is not None else None
        self.head = nn.Linear(dims[-1], d_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, layer in enumerate(self.hidden, start=1):
            x = torch.relu(layer(x))
            if self.attention is not None and i == self.attention_after:
                x = self.attention(x)
        return self.head(x)


class ProposalDensity(nn.Module):
    """Density only, for proposal sampling: ``forward(points01 (R, S, 3)) -> (R, S)``."""

    def __init__(self, *, levels: int = 5, log2_table: int = 17, base_res: int = 16, max_res: int = 128,
                 hidden: int = 16):
        super().__init__()
        self.grid = HashGrid(levels=levels, features=2, log2_table=log2_table, base_res=base_res, max_res=max_res)
        self.mlp = nn.Sequential(nn.Linear(self.grid.out_dim, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, points01: torch.Tensor) -> torch.Tensor:
        r, s, _ = points01.shape
        h = self.mlp(self.grid(points01.reshape(-1, 3)))
        return trunc_exp(h.view(r, s) - 1.0)


class RadianceField(nn.Module):
    """DANN-A + DANN-B. ``forward(points01 (R,S,3), dirs (R,3), image_idx (R,) | None) -> (density (R,S), rgb (R,S,3))``."""

    def __init__(self, *, levels: int, log2_table: int, base_res: int, max_res: int, features: int = 2,
                 hidden: int = 64, layers: int = 1, hidden_color: int = 64, layers_color: int = 3,
                 geo_features: int = 15, appearance_dim: int = 0, num_images: int = 1,
                 attention: bool = False, heads: int = 8, sh_degree: int = 3):
        super().__init__()
        if not 0 <= sh_degree <= 3:
            raise ValueError(f"sh_degree must be 0..3, got {sh_degree}")
        self.n_sh = (sh_degree + 1) ** 2
        self.grid = HashGrid(levels=levels, features=features, log2_table=log2_table, base_res=base_res,
                             max_res=max_res)
        att = 2 if attention else None
        if attention and (layers < 2 or layers_color < 2):
            raise ValueError("attention sits after the 2nd hidden layer: DANN-A and DANN-B need >= 2 layers")
        self.dann_a = RayMLP(self.grid.out_dim, hidden, layers, 1 + geo_features, attention_after=att, heads=heads)
        self.appearance = nn.Embedding(num_images, appearance_dim) if appearance_dim > 0 else None
        if self.appearance is not None:
            nn.init.normal_(self.appearance.weight, std=0.01)
        self.dann_b = RayMLP(self.n_sh + geo_features + appearance_dim, hidden_color, layers_color, 3,
                             attention_after=att, heads=heads)

    def density(self, points01: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r, s, _ = points01.shape
        h = self.dann_a(self.grid(points01.reshape(-1, 3)).view(r, s, -1))
        return trunc_exp(h[..., 0] - 1.0), h[..., 1:]

    def forward(self, points01: torch.Tensor, dirs: torch.Tensor, image_idx: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        density, geo = self.density(points01)
        r, s, _ = points01.shape
        parts = [spherical_harmonics(dirs)[:, None, : self.n_sh].expand(r, s, self.n_sh), geo]
        if self.appearance is not None:
            if image_idx is None:
                emb = self.appearance.weight.mean(dim=0).expand(r, -1)
            else:
                emb = self.appearance(image_idx)
            parts.append(emb[:, None, :].expand(r, s, -1))
        rgb = torch.sigmoid(self.dann_b(torch.cat(parts, dim=-1)))
        return density, rgb
