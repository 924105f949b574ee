"""Training losses and image metrics.

- :func:`interlevel_loss`: proposal supervision (mip-NeRF 360's ``lossfun_outer``): each proposal's
  weights must bound (from above) the NeRF weights of every bin they overlap. Inputs are s-space
  bins ``(R, S + 1)`` and weights ``(R, S)``; the NeRF side is detached.
- :func:`distortion_loss`: mip-NeRF 360's distortion on the NeRF bins (s-space), pulls weight into
  one compact interval along each ray.
- :func:`opacity_loss`: the sparse depth prior. Densities ``(R, S)`` at ``S`` points spread over a
  segment of length ``δ`` (``(R,)``) around each ray's sparse surface point: the mean squared
  transmittance ``exp(-Σ σ δ / S)²`` through the segment (0 when the ray turns opaque there, 1 when
  the field is transparent at the point).
- :func:`free_space_loss`: its other half, the mean opacity of the stretch in front of each sparse
  point (DS-NeRF's and Urban Radiance Fields' empty space: the camera saw the point through it).
- :func:`psnr`, :func:`ssim`, ``mse``: the seed's eqs. 17, 19, 20 on images in [0, 1]
  (``PSNR = 10 log10(1 / MSE)``; SSIM with an 11×11 Gaussian window, σ = 1.5, C1 = 0.01², C2 = 0.03²).
"""

from __future__ import annotations

import numpy as np
import torch

EPS = 1e-7


def _outer(t0: torch.Tensor, t1: torch.Tensor, y1: torch.Tensor) -> torch.Tensor:
    """Sum of ``y1`` (on edges ``t1``) over the bins that overlap each bin of edges ``t0``."""
    cy1 = torch.cat([torch.zeros_like(y1[:, :1]), torch.cumsum(y1, dim=-1)], dim=-1)
    lo = (torch.searchsorted(t1[:, :-1].contiguous(), t0[:, :-1].contiguous(), side="right") - 1)
    lo = lo.clamp(0, y1.shape[-1] - 1)
    hi = torch.searchsorted(t1[:, 1:].contiguous(), t0[:, 1:].contiguous(), side="right").clamp(0, y1.shape[-1] - 1)
    return torch.take_along_dim(cy1[:, 1:], hi, dim=-1) - torch.take_along_dim(cy1[:, :-1], lo, dim=-1)


def interlevel_loss(nerf_bins: torch.Tensor, nerf_weights: torch.Tensor,
                    proposal_bins: list[torch.Tensor], proposal_weights: list[torch.Tensor]) -> torch.Tensor:
    c, w = nerf_bins.detach(), nerf_weights.detach()
    loss = torch.zeros((), dtype=w.dtype, device=w.device)
    for cp, wp in zip(proposal_bins, proposal_weights):
        w_outer = _outer(c, cp.detach(), wp)
        loss = loss + torch.mean((w - w_outer).clamp_min(0.0) ** 2 / (w + EPS))
    return loss


def distortion_loss(bins: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    mids = 0.5 * (bins[:, 1:] + bins[:, :-1])
    inter = (weights * (weights[:, None, :] * (mids[:, :, None] - mids[:, None, :]).abs()).sum(-1)).sum(-1)
    intra = (weights**2 * (bins[:, 1:] - bins[:, :-1])).sum(-1) / 3.0
    return torch.mean(inter + intra)


def mse(pred: np.ndarray, target: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Mean squared error, over the ``valid`` (H, W) pixels only when given."""
    err = (np.asarray(pred, np.float64) - np.asarray(target, np.float64)) ** 2
    return float(np.mean(err if valid is None else err[valid]))


def psnr(pred: np.ndarray, target: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Peak signal-to-noise ratio in dB for images in [0, 1] (eq. 17); 100 dB for identical images.
    With ``valid`` ((H, W) bool), over those pixels only."""
    m = mse(pred, target, valid)
    return 100.0 if m <= 1e-10 else float(10.0 * np.log10(1.0 / m))


def ssim(pred: np.ndarray, target: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Mean structural similarity (eq. 19) of two (H, W, 3) images in [0, 1]. With ``valid``
    ((H, W) bool) the map is averaged over those pixels, the prediction's invalid pixels replaced by
    the target's first (so windows at a mask's edge compare only what was rendered there)."""
    from scipy.ndimage import gaussian_filter

    a, b = np.asarray(pred, np.float64), np.asarray(target, np.float64)
    if valid is not None:
        a = np.where(valid[..., None], a, b)
    c1, c2 = 0.01**2, 0.03**2
    blur = lambda x: gaussian_filter(x, sigma=(1.5, 1.5, 0), truncate=3.5)  # noqa: E731  11x11 window
    mu_a, mu_b = blur(a), blur(b)
    var_a = blur(a * a) - mu_a**2
    var_b = blur(b * b) - mu_b**2
    cov = blur(a * b) - mu_a * mu_b
    s = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2))
    return float(s.mean() if valid is None else s[valid].mean())


#: optical depth at which the sparse depth prior is met (transmittance e^-3 = 5 %): beyond it the
#: loss is 0 and pulls no further. Unbounded, it drove the density at the toy wall's points to
#: ~6e5, the hash grid carried it 15 % in front of the wall, and the field turned into a screen there
OPACITY_TAU = 3.0


def opacity_loss(density: torch.Tensor, segment: torch.Tensor) -> torch.Tensor:
    """Mean of ``T² - e^(-2 OPACITY_TAU)`` with ``T = exp(-min(Σ_j σ_j δ / S, OPACITY_TAU))`` the
    transmittance through each ray's segment: 0 once the segment is opaque enough."""
    tau = torch.nan_to_num(density, nan=0.0, posinf=1e30).clamp_min(0.0).mean(dim=-1) * segment
    return (torch.exp(-2.0 * tau.clamp_max(OPACITY_TAU)) - float(np.exp(-2.0 * OPACITY_TAU))).mean()


def free_space_loss(density: torch.Tensor, length: torch.Tensor) -> torch.Tensor:
    """Mean opacity ``1 - exp(-Σ_j σ_j L / S)`` of each ray's free stretch of length ``L`` (``(R,)``)
    in front of its sparse point, from densities ``(R, S)`` sampled over it: 0 when empty."""
    tau = torch.nan_to_num(density, nan=0.0, posinf=1e30).clamp_min(0.0).mean(dim=-1) * length
    return (1.0 - torch.exp(-tau.clamp_max(1e4))).mean()
