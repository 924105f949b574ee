"""Field configuration: one flat dataclass, the named presets, and the ``auto`` resolution.

Distances in the config (``near``, ``far``) are in the field's *normalised* frame, where the region
of interest fills ``[-1, 1]^3`` (see :mod:`damagemap.field.frame`). Presets:

- ``nerfacto``: nerfstudio 1.1.5's nerfacto defaults (DESIGN.md "Stage notes: Field");
- ``modified-1``, ``modified-2``, ``abm``: the paper's Table 4 (``abm`` = Modified #2 + 8-head
  self-attention after the 2nd of 4 hidden layers of 256 in DANN-A and DANN-B);
- ``fast``: small grid, few samples, for CPUs and tests;
- ``auto`` (default): ``fast``'s structure sized from the scene by :func:`resolve_auto`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any

from damagemap.errors import InputError

CONFIG_VERSION = 1


@dataclass
class FieldConfig:
    """Everything that defines a field and its training (flat; units in each comment)."""

    preset: str = "fast"
    version: int = CONFIG_VERSION
    # training
    iters: int = 2000  # optimiser steps
    max_time_s: float = 0.0  # wall-clock budget for training in seconds (0 = none): stop early
    rays_per_batch: int = 4096
    lr: float = 1e-2  # Adam, hash grids and MLPs
    lr_final: float = 1e-4  # exponential decay to this at ``iters``
    seed: int = 0
    interlevel_weight: float = 1.0
    distortion_weight: float = 0.002
    proposal_anneal_iters: int = 1000  # proposal-weight annealing (exponent 0 -> 1), slope 10
    eval_every: int = 0  # held-out evaluation every N steps (0: only at the end); not counted in max_time_s
    eval_scale: float = 0.5  # periodic evaluation: first held-out view at this fraction of its size
    checkpoint_every: int = 500  # steps
    # hash grid of DANN-A
    levels: int = 8
    features: int = 2
    log2_table: int = 17
    base_res: int = 16
    max_res: int = 1024  # finest grid resolution over the contracted cube [-2, 2]^3
    # DANN-A (density + geometry feature) and DANN-B (colour)
    hidden: int = 64
    layers: int = 1  # hidden layers of DANN-A
    hidden_color: int = 64
    layers_color: int = 2  # hidden layers of DANN-B
    geo_features: int = 15
    appearance_dim: int = 0  # per-image appearance embedding (0 = none)
    sh_degree: int = 3  # spherical-harmonics degree of the view direction fed to DANN-B (0: colour independent of direction)
    attention: bool = False  # 8-head self-attention across a ray's samples after hidden layer 2
    heads: int = 8
    # sampling
    contract: bool = True  # scene contraction (∞-norm) for unbounded backgrounds
    spacing: str = "piecewise"  # "uniform" | "piecewise" (uniform then linear in disparity)
    near: float = 0.05  # normalised frame units
    far: float = 1000.0
    proposal_samples_1: int = 64
    proposal_samples_2: int = 32
    nerf_samples: int = 16
    proposal_levels: int = 5
    proposal_log2_table: int = 15
    proposal_max_res_1: int = 64
    proposal_max_res_2: int = 128
    proposal_hidden: int = 16
    background: str = "learned"  # "learned" | "black" | "white" | "last_sample" | "random" (model.BACKGROUNDS)
    # sparse depth prior (trainer.SparseRays): the rays through triangulated SIFT matches must turn
    # opaque within +- depth_window_rel of the point's distance; loss weight (0 = off), rays per step
    depth_weight: float = 0.0
    depth_window_rel: float = 0.02
    depth_rays: int = 512
    depth_samples: int = 8

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, source: str = "config") -> FieldConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(f"{source}: unknown field option(s) {', '.join(unknown)}")
        return cls(**d)

    def with_overrides(self, overrides: dict[str, Any]) -> FieldConfig:
        """A copy with ``overrides`` applied; values given as strings are converted to the field's type."""
        types = {f.name: f.type for f in fields(self)}
        values = {}
        for key, value in overrides.items():
            if key not in types:
                raise InputError(f"unknown field option {key!r} (known: {', '.join(sorted(types))})")
            values[key] = _convert(key, value, getattr(self, key))
        return dataclasses.replace(self, **values)


def _convert(key: str, value: Any, current: Any) -> Any:
    if not isinstance(value, str) or isinstance(current, str):
        return value
    try:
        if isinstance(current, bool):
            if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError
            return value.lower() in ("true", "1", "yes")
        return type(current)(value)
    except ValueError:
        raise InputError(f"field option {key}={value!r} is not a {type(current).__name__}") from None


_NERFACTO = dict(iters=30000, rays_per_batch=4096, levels=16, log2_table=19, base_res=16, max_res=2048,
                 hidden=64, layers=1, hidden_color=64, layers_color=2, appearance_dim=32,
                 proposal_samples_1=256, proposal_samples_2=96, nerf_samples=48, proposal_levels=5,
                 proposal_log2_table=17, proposal_max_res_1=128, proposal_max_res_2=256, contract=True,
                 spacing="piecewise", near=0.05, far=1000.0, background="last_sample")
PRESETS: dict[str, dict[str, Any]] = {
    "fast": dict(iters=1500, rays_per_batch=2048, levels=8, log2_table=16, max_res=512, hidden=32,
                 hidden_color=32, proposal_samples_1=48, proposal_samples_2=24, nerf_samples=12,
                 proposal_levels=4, proposal_log2_table=14),
    "auto": dict(),  # filled by resolve_auto
    "nerfacto": _NERFACTO,
    "modified-1": {**_NERFACTO, "iters": 100000, "rays_per_batch": 8192, "proposal_samples_1": 256,
                   "proposal_samples_2": 128, "nerf_samples": 64, "hidden": 256, "hidden_color": 128},
    "modified-2": {**_NERFACTO, "iters": 100000, "rays_per_batch": 16384, "proposal_samples_1": 512,
                   "proposal_samples_2": 512, "nerf_samples": 64, "hidden": 256, "hidden_color": 256,
                   "appearance_dim": 128},
}
PRESETS["abm"] = {**PRESETS["modified-2"], "attention": True, "layers": 4, "layers_color": 4}


def preset_config(name: str) -> FieldConfig:
    """The config of a named preset (``auto`` gives its scene-independent starting point)."""
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r} (expected one of {', '.join(PRESETS)})")
    return FieldConfig(preset=name, **PRESETS[name])


#: ``auto``'s finest grid resolution cap: in the few hundred steps a CPU budget gives, finer grids
#: (and larger tables) let the field memorise each view on floaters in front of it instead of
#: finding the surface (pier proxy, 300 steps: max_res 2048 -> 20 %, 512 -> 18 %, 256 -> 15 % median
#: expected-depth error; docs/benchmarks/field.md, "Levers").
AUTO_MAX_RES = 512
AUTO_NEAR_FRACTION = 0.8
AUTO_DEPTH_WEIGHT = 0.02  # the sparse depth prior's weight (losses.opacity_loss + free_space_loss)
AUTO_FAR_UNBOUNDED = 1000.0  # normalised units: nerfacto's far plane, the contracted shell at infinity


def resolve_auto(cfg: FieldConfig, *, gsd_field: float, depth_range_field: tuple[float, float],
                 bounded: bool, exposure_varies: bool) -> FieldConfig:
    """Size ``cfg`` from what the scene requires (all lengths in the normalised frame).

    - ``bounded`` (every ray ends on a surface inside the unit cube): no contraction, uniform
      spacing from ``near`` to ``far`` of the depth range; otherwise contraction and piecewise
      spacing up to 1.5x the farthest surface distance (beyond it: the learned background).
    - finest grid resolution: two cells per ground-sampling distance ``gsd_field`` at the
      surfaces, over the grid's span (4 units contracted, 2 bounded), capped at ``AUTO_MAX_RES``.
    - sample counts grow with the depth range (log-scaled, within CPU limits); proposal samples
      2x and 1x the NeRF samples (they are most of the grid lookups): 24->12->12 on the toy pier,
      where it equals 35->18->14 in held-out PSNR at equal steps for 25 % less CPU (third session).
    - unbounded: ``near`` at ``AUTO_NEAR_FRACTION`` of the nearest surface distance, ``far`` at
      1000 (nerfacto's: the contracted shell at infinity, one environment shared by every camera)
      and the ``last_sample`` background (nerfacto's). A learned constant background colour took
      the ground's mean colour and left the ground transparent, the sky became a shell at each
      camera's own ``far`` (1.5x the farthest surface): held-out views saw ground-coloured
      background through the sky (docs/benchmarks/field.md, third session).
    - appearance embedding only when exposure varies between images.
    - the sparse depth prior (``depth_weight`` ``AUTO_DEPTH_WEIGHT``): rays through triangulated SIFT
      matches opaque at their points and empty in front of them. Without it a wall that fills every
      view trained half transparent (the ``last_sample`` background takes the wall's own colour, so
      transparency costs nothing): toy wall fields 5/5 found with 2 false and two cracks 80-90 %
      short, 27.4 dB; with it 5/5, 0 false, every crack within 4 %, 28.1 dB (docs/benchmarks/field.md,
      session 15).
    """
    near, far = depth_range_field
    span = 2.0 if bounded else 4.0
    max_res = int(min(AUTO_MAX_RES, max(128, 2.0 * span / max(gsd_field, 1e-9))))
    depth_octaves = math.log2(max(far / max(near, 1e-6), 2.0))
    nerf = int(min(24, max(12, 6 + 2 * depth_octaves)))
    changes: dict[str, Any] = dict(
        preset="auto", max_res=max_res, nerf_samples=nerf,
        proposal_samples_1=int(min(64, round(2.0 * nerf))), proposal_samples_2=int(min(32, round(1.0 * nerf))),
        appearance_dim=16 if exposure_varies else 0,
        contract=not bounded, spacing="uniform" if bounded else "piecewise",
        # no sample closer than 0.8x the nearest surface: the room in front of each camera is where
        # per-view "screens" (floaters) memorise its pixels (0.5x: 20 % depth error, 0.8x: 17 %)
        near=float(near) if bounded else max(0.02, float(near) * AUTO_NEAR_FRACTION),
        far=float(far) if bounded else AUTO_FAR_UNBOUNDED,
        depth_weight=AUTO_DEPTH_WEIGHT,
    )
    if not bounded:
        changes["background"] = "last_sample"
    return dataclasses.replace(cfg, **changes)
