"""The whole field: two proposal density networks, PDF resampling, DANN-A/B, volume rendering.

``FieldModel(cfg, num_images).forward(origins, dirs, image_idx, training=..., anneal=...)`` takes
rays in the field's normalised frame (``origins`` (R, 3), unit ``dirs`` (R, 3), ``image_idx`` (R,)
or None) and returns a dict of ``rgb`` (R, 3), ``accumulation`` (R,), ``depth`` (expected) and
``median_depth`` (R,) in normalised units along the unit ray, plus the bins and weights the losses
need. Sampling (seed eqs. 8-10): uniform bins -> proposal 1 -> PDF resample -> proposal 2 -> PDF
resample -> NeRF samples; the proposal weights are annealed (``w ** anneal``) before resampling.
"""

from __future__ import annotations

import torch
from torch import nn

from damagemap.field.config import FieldConfig
from damagemap.field.encodings import contract
from damagemap.field.networks import ProposalDensity, RadianceField
from damagemap.field.rendering import render_depth, render_rgb, render_weights
from damagemap.field.sampling import Spacing, pdf_bins, uniform_bins


def ray_box(origins: torch.Tensor, dirs: torch.Tensor, half: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Entry and exit distances ``(R,)`` of rays through the cube ``[-half, half]^3`` (exit <= entry: a miss)."""
    inv = 1.0 / torch.where(dirs.abs() < 1e-12, torch.full_like(dirs, 1e-12), dirs)
    t0, t1 = (-half - origins) * inv, (half - origins) * inv
    return torch.minimum(t0, t1).amax(dim=-1), torch.maximum(t0, t1).amin(dim=-1)


#: ``learned``: one RGB for every ray; ``black``/``white``: fixed; ``last_sample`` (nerfstudio's nerfacto
#: default): the colour of each ray's last sample takes the transmittance left at ``far``; ``random``: a
#: random colour per ray in training (so training rays must become opaque), ``last_sample`` at inference.
BACKGROUNDS = ("learned", "black", "white", "last_sample", "random")


class FieldModel(nn.Module):
    def __init__(self, cfg: FieldConfig, num_images: int):
        super().__init__()
        self.cfg = cfg
        self.proposals = nn.ModuleList(
            ProposalDensity(levels=cfg.proposal_levels, log2_table=cfg.proposal_log2_table, max_res=r,
                            hidden=cfg.proposal_hidden)
            for r in (cfg.proposal_max_res_1, cfg.proposal_max_res_2))
        self.field = RadianceField(levels=cfg.levels, features=cfg.features, log2_table=cfg.log2_table,
                                   base_res=cfg.base_res, max_res=cfg.max_res, hidden=cfg.hidden, layers=cfg.layers,
                                   hidden_color=cfg.hidden_color, layers_color=cfg.layers_color,
                                   geo_features=cfg.geo_features, appearance_dim=cfg.appearance_dim,
                                   num_images=max(1, num_images), attention=cfg.attention, heads=cfg.heads,
                                   sh_degree=cfg.sh_degree)
        if cfg.background not in BACKGROUNDS:
            raise ValueError(f"unknown background {cfg.background!r} (expected one of {', '.join(BACKGROUNDS)})")
        self.background_logit = nn.Parameter(torch.zeros(3), requires_grad=cfg.background == "learned")

    def background(self, rgb: torch.Tensor | None = None, *, training: bool = False) -> torch.Tensor:
        """``(3,)`` or, for ``last_sample`` / ``random``, ``(R, 3)`` from the samples' colours ``rgb`` (R, S, 3)."""
        if self.cfg.background == "random" and training:
            return torch.rand(rgb.shape[0], 3, device=rgb.device, dtype=rgb.dtype)
        if self.cfg.background in ("last_sample", "random"):
            return rgb[:, -1, :]
        if self.cfg.background == "learned":
            return torch.sigmoid(self.background_logit)
        return torch.full((3,), 1.0 if self.cfg.background == "white" else 0.0, device=self.background_logit.device)

    def to_grid(self, points: torch.Tensor) -> torch.Tensor:
        """Normalised-frame points -> hash grid input in [0, 1]^3."""
        if self.cfg.contract:
            return (contract(points) + 2.0) / 4.0
        return (points + 1.0) / 2.0

    def density_at(self, points: torch.Tensor) -> torch.Tensor:
        """DANN-A's density ``(R, S)`` at normalised-frame points ``(R, S, 3)``."""
        return self.field.density(self.to_grid(points))[0]

    def ray_range(self, origins: torch.Tensor, dirs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        near = torch.full_like(origins[:, :1], self.cfg.near)
        far = torch.full_like(origins[:, :1], self.cfg.far)
        if not self.cfg.contract:  # bounded: only inside the unit cube
            t_in, t_out = ray_box(origins, dirs)
            near = torch.maximum(near, t_in[:, None])
            far = torch.maximum(torch.minimum(far, t_out[:, None]), near)
        return near, far

    def forward(self, origins: torch.Tensor, dirs: torch.Tensor, image_idx: torch.Tensor | None = None, *,
                training: bool = False, anneal: float = 1.0, depth_only: bool = False) -> dict[str, torch.Tensor]:
        """``depth_only`` skips DANN-B (colour; it never feeds back into density, so depths are
        identical): ``rgb`` is then absent from the result."""
        cfg = self.cfg
        near, far = self.ray_range(origins, dirs)
        spacing = Spacing(cfg.spacing, near, far)
        r = origins.shape[0]
        bins = uniform_bins(r, cfg.proposal_samples_1, stratified=training, device=origins.device)
        prop_bins, prop_weights = [], []
        for k, prop in enumerate(self.proposals):
            t = spacing.to_t(bins)
            mids = 0.5 * (t[:, 1:] + t[:, :-1])
            pts = origins[:, None, :] + dirs[:, None, :] * mids[..., None]
            with torch.set_grad_enabled(training and torch.is_grad_enabled()):
                w = render_weights(prop(self.to_grid(pts)), t)
            prop_bins.append(bins)
            prop_weights.append(w)
            n_next = cfg.proposal_samples_2 if k == 0 else cfg.nerf_samples
            bins = pdf_bins(bins, w.detach() ** anneal, n_next, stratified=training)
        t = spacing.to_t(bins)
        mids = 0.5 * (t[:, 1:] + t[:, :-1])
        pts = origins[:, None, :] + dirs[:, None, :] * mids[..., None]
        if depth_only:
            density, rgb = self.field.density(self.to_grid(pts))[0], None
        else:
            density, rgb = self.field(self.to_grid(pts), dirs, image_idx)
        weights = render_weights(density, t)
        acc, depth, median = render_depth(weights, t)
        out = {"accumulation": acc, "depth": depth, "median_depth": median, "bins": bins, "weights": weights,
               "proposal_bins": prop_bins, "proposal_weights": prop_weights}
        if rgb is not None:
            out["rgb"] = render_rgb(weights, rgb, self.background(rgb, training=training))
        return out
