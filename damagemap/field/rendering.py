"""Volume rendering along rays (normalised frame, unit directions, distances ``t``).

For bins with edges ``t_0 < ... < t_S`` (``(R, S + 1)``) and densities ``σ_i`` (``(R, S)``):
``δ_i = t_{i+1} - t_i`` (negative or NaN lengths count as 0), ``τ_i = clamp(σ_i δ_i, 0, TAU_MAX)``,
``α_i = 1 - exp(-τ_i)``, ``T_i = exp(-Σ_{j<i} τ_j)``, ``w_i = T_i α_i``. Then

- RGB ``Σ w_i c_i + (1 - Σ w_i) background``,
- accumulation ``Σ w_i`` in [0, 1],
- expected depth ``Σ w_i m_i / Σ w_i`` (``m_i`` the bin midpoints; ``far`` where nothing was hit),
- median depth: the midpoint of the first bin where the cumulative weight reaches 0.5.

``TAU_MAX`` keeps ``σδ ≫ 80`` from producing ``inf - inf``: beyond it ``exp(-τ)`` is 0 in float32.
``T_MAX`` caps distances: the normalised, contracted frame never needs more, and a depth of ~1e30
would make d(depth)/dσ ~ t·δ overflow float32 (found by the hypothesis test of these kernels).
"""

from __future__ import annotations

import torch

TAU_MAX = 1e4
T_MAX = 1e6


def render_weights(density: torch.Tensor, bins_t: torch.Tensor) -> torch.Tensor:
    """``(R, S)`` weights ``T_i α_i`` from densities ``(R, S)`` on edges ``(R, S + 1)``."""
    bins_t = bins_t.clamp_max(T_MAX)
    delta = torch.nan_to_num(bins_t[:, 1:] - bins_t[:, :-1], nan=0.0).clamp_min(0.0)
    tau = torch.nan_to_num(density * delta, nan=0.0, posinf=TAU_MAX).clamp(0.0, TAU_MAX)
    alpha = 1.0 - torch.exp(-tau)
    transmittance = torch.exp(-torch.cumsum(torch.cat([torch.zeros_like(tau[:, :1]), tau[:, :-1]], dim=-1), dim=-1))
    return alpha * transmittance


def render_rgb(weights: torch.Tensor, rgb: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """``(R, 3)`` composite of ``rgb`` (R, S, 3) over ``background`` ((3,) or (R, 3))."""
    acc = weights.sum(dim=-1, keepdim=True)
    return (weights[..., None] * rgb).sum(dim=-2) + (1.0 - acc).clamp_min(0.0) * background


def render_depth(weights: torch.Tensor, bins_t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Accumulation, expected depth and median depth, each ``(R,)``; depths lie in ``[t_0, t_S]``."""
    bins_t = bins_t.clamp_max(T_MAX)
    mids = 0.5 * (bins_t[:, 1:] + bins_t[:, :-1])
    acc = weights.sum(dim=-1)
    far = bins_t[:, -1]
    expected = (weights * mids).sum(dim=-1) / acc.clamp_min(1e-10)
    expected = torch.where(acc > 1e-10, expected, far)
    expected = torch.minimum(torch.maximum(expected, bins_t[:, 0]), far)
    cum = torch.cumsum(weights, dim=-1)
    idx = torch.searchsorted(cum.contiguous(), torch.full_like(cum[:, :1], 0.5)).clamp_max(mids.shape[-1] - 1)
    median = torch.where(acc >= 0.5, mids.gather(-1, idx)[:, 0], far)
    return acc, expected, median
