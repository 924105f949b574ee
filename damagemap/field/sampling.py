"""Sampling along rays in the field's normalised frame: spacing, stratified bins, PDF resampling.

Samples are handled as *bins*: ``(R, S + 1)`` edges in a normalised spacing coordinate ``s`` in
[0, 1] (the coordinate the proposal weights are resampled in, as in nerfstudio), mapped to distances
``t`` along unit rays by :class:`Spacing`:

- ``"uniform"``: ``t = near + s (far - near)`` (bounded scenes);
- ``"piecewise"``: uniform up to distance 1, then linear in disparity (contracted, unbounded scenes):
  ``g(t) = t / 2`` for ``t < 1`` else ``1 - 1 / (2 t)``, ``s = (g(t) - g(near)) / (g(far) - g(near))``.

:func:`pdf_bins` implements the seed's eqs. 8-10 (piecewise-constant PDF from weights, its CDF, and
inverse-transform sampling): ``w' = w + pad``, ``p = w' / Σ w'``, ``F = cumsum(p)``, edges at
``F^{-1}(u)``. All-zero (or NaN) weights give uniform bins; zero-length bins never divide by zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

SpacingKind = Literal["uniform", "piecewise"]


def _g(t: torch.Tensor) -> torch.Tensor:
    return torch.where(t < 1.0, t / 2.0, 1.0 - 1.0 / (2.0 * t.clamp_min(1.0)))


def _g_inv(y: torch.Tensor) -> torch.Tensor:
    return torch.where(y < 0.5, 2.0 * y, 1.0 / (2.0 - 2.0 * y.clamp(0.5, 1.0 - 1e-6)))


@dataclass
class Spacing:
    """Map between ``s`` in [0, 1] and distance ``t``; ``near``/``far`` are ``(R, 1)`` tensors."""

    kind: SpacingKind
    near: torch.Tensor
    far: torch.Tensor

    def to_t(self, s: torch.Tensor) -> torch.Tensor:
        if self.kind == "uniform":
            return self.near + s * (self.far - self.near)
        if self.kind == "piecewise":
            g0, g1 = _g(self.near), _g(self.far)
            return _g_inv(g0 + s * (g1 - g0))
        raise ValueError(f"unknown spacing {self.kind!r} (expected 'uniform' or 'piecewise')")


def uniform_bins(num_rays: int, num_samples: int, *, stratified: bool, device=None) -> torch.Tensor:
    """``(R, S + 1)`` edges in s-space: evenly spaced, jittered inside each bin when ``stratified``."""
    edges = torch.linspace(0.0, 1.0, num_samples + 1, device=device).expand(num_rays, -1)
    if not stratified:
        return edges.contiguous()
    mids = 0.5 * (edges[:, 1:] + edges[:, :-1])
    lower = torch.cat([edges[:, :1], mids], dim=-1)
    upper = torch.cat([mids, edges[:, -1:]], dim=-1)
    return lower + (upper - lower) * torch.rand_like(lower)


@torch.no_grad()
def pdf_bins(bins: torch.Tensor, weights: torch.Tensor, num_samples: int, *, stratified: bool,
             padding: float = 0.01, eps: float = 1e-5) -> torch.Tensor:
    """Resample ``num_samples`` bins (``num_samples + 1`` edges) from ``weights`` (R, S) on ``bins`` (R, S + 1)."""
    w = torch.nan_to_num(weights, nan=0.0, posinf=0.0, neginf=0.0).clamp_min(0.0) + padding
    total = w.sum(dim=-1, keepdim=True)
    w = w + (eps - total).clamp_min(0.0) / w.shape[-1]  # tiny totals: spread evenly
    pdf = w / w.sum(dim=-1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[:, :1]), torch.cumsum(pdf, dim=-1).clamp_max(1.0)], dim=-1)
    n = num_samples + 1
    if stratified:
        u = torch.linspace(0.0, 1.0 - 1.0 / n, n, device=bins.device).expand(w.shape[0], -1)
        u = u + torch.rand_like(u) / n
    else:
        u = torch.linspace(0.0, 1.0 - 1.0 / n, n, device=bins.device) + 1.0 / (2 * n)
        u = u.expand(w.shape[0], -1)
    u = u.contiguous()
    idx = torch.searchsorted(cdf.contiguous(), u, side="right")
    below = (idx - 1).clamp(0, cdf.shape[-1] - 1)
    above = idx.clamp(0, cdf.shape[-1] - 1)
    cdf_lo, cdf_hi = cdf.gather(-1, below), cdf.gather(-1, above)
    bin_lo, bin_hi = bins.gather(-1, below), bins.gather(-1, above)
    denom = cdf_hi - cdf_lo
    frac = torch.where(denom > 1e-12, (u - cdf_lo) / denom.clamp_min(1e-12), torch.zeros_like(denom))
    out = bin_lo + frac.clamp(0.0, 1.0) * (bin_hi - bin_lo)
    return torch.sort(out, dim=-1).values
