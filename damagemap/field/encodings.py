"""Input encodings of the field: multiresolution hash grid, spherical harmonics, scene contraction.

Frames and ranges:

- :func:`contract` maps points of the field's normalised frame (``(..., 3)``, any range) into the
  ∞-norm ball of radius 2: the unit cube ``[-1, 1]^3`` is kept as is, everything outside is squashed
  as ``(2 - 1/|x|∞) x/|x|∞`` (nerfacto's scene contraction with the ∞-norm).
- :class:`HashGrid` takes positions in ``[0, 1]^3`` (callers map ``[-2, 2]`` or ``[-1, 1]`` there)
  and returns ``(N, levels * features)``. Level ``l`` has resolution
  ``floor(base * b**l)`` with ``b = exp((ln max - ln base) / (levels - 1))``. A level whose
  ``(res + 1)^3`` vertices fit the table is indexed densely (no collisions); finer levels are hashed
  with the primes ``(1, 2654435761, 805459861)`` as in instant-NGP. Out-of-range inputs are clamped.
  The fast path is a custom autograd function that gathers all levels and corners in one indexing
  and scatters gradients with one ``index_add_``; :func:`hash_grid_reference` is the slow, obvious
  per-level, per-corner version that a test holds it to.
- :func:`spherical_harmonics` evaluates real SH up to degree 3 (16 values) of unit directions.
"""

from __future__ import annotations

import math

import torch
from torch import nn

PRIMES = (1, 2654435761, 805459861)


def contract(x: torch.Tensor) -> torch.Tensor:
    """∞-norm scene contraction: ``(..., 3)`` -> ``(..., 3)`` inside ``[-2, 2]^3``; finite for any finite input."""
    norm = x.abs().amax(dim=-1, keepdim=True)
    safe = norm.clamp_min(1.0)
    scale = torch.where(norm <= 1.0, torch.ones_like(norm), (2.0 - 1.0 / safe) / safe)
    return x * scale


def level_resolutions(levels: int, base_res: int, max_res: int) -> list[int]:
    """Grid resolution of each level (nerfacto's geometric growth factor)."""
    if levels == 1:
        return [int(base_res)]
    growth = math.exp((math.log(max_res) - math.log(base_res)) / (levels - 1))
    return [int(math.floor(base_res * growth**lvl)) for lvl in range(levels)]


def _wrap_int32(value: int) -> int:
    """``value`` mod 2^32 as a signed int32 (multiplication then wraps exactly like uint32)."""
    value &= 0xFFFFFFFF
    return value - (1 << 32) if value >= (1 << 31) else value


def grid_indices(x: torch.Tensor, resolutions: torch.Tensor, dense: torch.Tensor, table_size: int
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Table columns ``(L, 8, N)`` int32 (level offset included) and trilinear weights ``(L, 8, N)`` of ``x`` (N, 3) in [0, 1].

    Corner ``c`` has offsets ``((c >> 2) & 1, (c >> 1) & 1, c & 1)`` along (x, y, z). Arrays are
    level-major with the points innermost (contiguous, which is what makes this fast on a CPU); the
    per-axis terms of the two corner choices are combined by broadcasting. Hashing is done in
    wrapping int32 arithmetic, exact for the low bits that a power-of-two table keeps.
    """
    n, levels = x.shape[0], resolutions.numel()
    res_f = resolutions.to(x.dtype)[:, None, None]
    scaled = x.clamp(0.0, 1.0).t()[None] * res_f  # (L, 3, N)
    cell = torch.minimum(scaled.floor(), res_f - 1.0)  # x == 1 stays in the last cell
    frac = scaled - cell
    ci = cell.to(torch.int32)
    side = (resolutions + 1).to(torch.int32)
    mult_dense = torch.stack([torch.ones_like(side), side, side * side], dim=-1)  # (L, 3)
    mult_hash = torch.tensor([_wrap_int32(p) for p in PRIMES], dtype=torch.int32, device=x.device)
    two = torch.stack([ci, ci + 1], dim=2)  # (L, 3, 2, N)
    n_dense = int(dense.sum())  # resolutions grow with the level: dense levels come first
    parts = []
    for sl, combine in ((slice(0, n_dense), "sum"), (slice(n_dense, levels), "xor")):
        if sl.stop <= sl.start:
            continue
        mult = mult_dense[sl] if combine == "sum" else mult_hash[None, :].expand(sl.stop - sl.start, 3)
        t = two[sl] * mult[:, :, None, None]
        ax, ay, az = t[:, 0, :, None, None], t[:, 1, None, :, None], t[:, 2, None, None, :]
        comb = (ax + ay + az) if combine == "sum" else (ax ^ ay ^ az)
        parts.append(comb.reshape(-1, 8, n) & (table_size - 1))
    idx = torch.cat(parts, dim=0) if len(parts) > 1 else parts[0]
    idx = idx + (torch.arange(levels, device=x.device, dtype=torch.int32) * table_size)[:, None, None]
    wf = torch.stack([1.0 - frac, frac], dim=2)  # (L, 3, 2, N)
    w = (wf[:, 0, :, None, None] * wf[:, 1, None, :, None] * wf[:, 2, None, None, :]).reshape(levels, 8, n)
    return idx, w


class _GatherInterp(torch.autograd.Function):
    """``out[f, l, n] = sum_k w[l, k, n] * table[f, idx[l, k, n]]``; gradients flow to ``table`` only."""

    @staticmethod
    def forward(ctx, table: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        features = table.shape[0]
        cols = table.index_select(1, idx.reshape(-1)).view(features, *idx.shape)
        ctx.save_for_backward(idx, w)
        ctx.table_shape = table.shape
        return (cols * w[None]).sum(dim=2)  # (F, L, N)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        idx, w = ctx.saved_tensors
        contrib = (grad_out.contiguous()[:, :, None, :] * w[None]).reshape(ctx.table_shape[0], -1)
        grad_table = torch.zeros(ctx.table_shape, dtype=grad_out.dtype, device=grad_out.device)
        grad_table.index_add_(1, idx.reshape(-1).long(), contrib)  # int32 indices take a slow path here
        return grad_table, None, None


class HashGrid(nn.Module):
    """Multiresolution hash encoding. ``forward(x)``: (N, 3) in [0, 1] -> (N, levels * features).

    Output columns are level-major: ``[level 0 feature 0, level 0 feature 1, level 1 feature 0, ...]``.
    The table parameter has shape ``(features, levels * table_size)``.
    """

    def __init__(self, *, levels: int = 16, features: int = 2, log2_table: int = 19, base_res: int = 16,
                 max_res: int = 2048, init_scale: float = 1e-4):
        super().__init__()
        self.levels, self.features, self.table_size = levels, features, 2**log2_table
        if levels * self.table_size >= 2**31:
            raise ValueError("levels * 2**log2_table must stay below 2**31 (int32 indices)")
        res = level_resolutions(levels, base_res, max_res)
        self.register_buffer("resolutions", torch.tensor(res, dtype=torch.int64), persistent=False)
        self.register_buffer("dense", torch.tensor([(r + 1) ** 3 <= self.table_size for r in res]), persistent=False)
        if any(d2 and not d1 for d1, d2 in zip(self.dense.tolist(), self.dense.tolist()[1:])):
            raise ValueError("level resolutions must not decrease")
        self.table = nn.Parameter((torch.rand(features, levels * self.table_size) * 2 - 1) * init_scale)

    @property
    def out_dim(self) -> int:
        return self.levels * self.features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        idx, w = grid_indices(x, self.resolutions, self.dense, self.table_size)
        out = _GatherInterp.apply(self.table, idx, w.to(self.table.dtype))  # (F, L, N)
        return out.permute(2, 1, 0).reshape(x.shape[0], -1)


def hash_grid_reference(grid: HashGrid, x: torch.Tensor) -> torch.Tensor:
    """Slow reference of :meth:`HashGrid.forward`: one level and one corner at a time, plain autograd."""
    table = grid.table.t().reshape(grid.levels, grid.table_size, grid.features)
    outs = []
    x = x.clamp(0.0, 1.0)
    for lvl in range(grid.levels):
        r = int(grid.resolutions[lvl])
        scaled = x * r
        cell = scaled.floor().clamp_max(r - 1)
        frac = scaled - cell
        acc = torch.zeros(x.shape[0], grid.features, dtype=table.dtype)
        for c in range(8):
            bit = torch.tensor([(c >> 2) & 1, (c >> 1) & 1, c & 1])
            corner = cell.long() + bit
            if (r + 1) ** 3 <= grid.table_size:
                idx = corner[:, 0] + corner[:, 1] * (r + 1) + corner[:, 2] * (r + 1) ** 2
            else:
                idx = (corner[:, 0] * PRIMES[0]) ^ (corner[:, 1] * PRIMES[1]) ^ (corner[:, 2] * PRIMES[2])
            idx = idx % grid.table_size  # table sizes are powers of two: same as keeping the low bits
            weight = torch.where(bit > 0, frac, 1 - frac).prod(dim=-1)
            acc = acc + weight[:, None] * table[lvl][idx]
        outs.append(acc)
    return torch.cat(outs, dim=-1)


def spherical_harmonics(d: torch.Tensor) -> torch.Tensor:
    """Real spherical harmonics of degree 0..3 of unit directions ``(N, 3)`` -> ``(N, 16)``."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    xx, yy, zz = x * x, y * y, z * z
    return torch.stack([
        torch.full_like(x, 0.28209479177387814),
        -0.48860251190291987 * y, 0.48860251190291987 * z, -0.48860251190291987 * x,
        1.0925484305920792 * x * y, -1.0925484305920792 * y * z, 0.94617469575755997 * zz - 0.31539156525251999,
        -1.0925484305920792 * x * z, 0.54627421529603959 * (xx - yy),
        0.59004358992664352 * y * (-3.0 * xx + yy), 2.8906114426405538 * x * y * z,
        0.45704579946446572 * y * (1.0 - 5.0 * zz), 0.3731763325901154 * z * (5.0 * zz - 3.0),
        0.45704579946446572 * x * (1.0 - 5.0 * zz), 1.4453057213202769 * z * (xx - yy),
        0.59004358992664352 * x * (-xx + 3.0 * yy),
    ], dim=-1)
