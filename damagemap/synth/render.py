"""Ray-cast rendering of a toy world: RGB, exact z-depth and antialiased crack coverage.

``render_view(world, camera, supersample=S)`` returns a :class:`View` with ``rgb`` (H, W, 3)
uint8, ``mask`` (H, W) float32 crack coverage in [0, 1] and ``depth`` (H, W) float32 z-depth in
metres (NaN where the pixel-centre ray meets no surface). Rays come from
:meth:`damagemap.cameras.Camera.rays` (pixel-corner origin, so pixel centres are at +0.5).

Every pixel is first cast through its centre. Pixels whose centre is near a crack (closer than the
crack's half width plus the pixel's footprint on the surface and the dark halo), on a marker, or
next to a change of surface or face (silhouettes, box edges, horizon) are re-cast with S x S
sub-rays at offsets ``(i + 0.5) / S``; their colour is the sub-ray mean and their mask value the
fraction of sub-rays whose exact hit point is inside a crack (area coverage). Elsewhere the mask
is exactly 0. Depth is always the pixel-centre value, so a pixel on a silhouette may have a mask
value > 0 (sub-rays on a crack of the pier) while its depth is the ground's, or NaN.

Shading (display values, no gamma): albedo x (ambient + diffuse x max(0, n . sun)); a crack darkens the albedo to
``CRACK_DARKEN`` with a soft halo of ``HALO_M`` outside its edge. Sky is a plain colour.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from damagemap.cameras import Camera
from damagemap.synth.cracks import CrackField
from damagemap.synth.geometry import GROUND, SKY, STRUCTURE, Box, Hits, intersect
from damagemap.synth.markers import Marker
from damagemap.synth.texture import concrete_albedo

SKY_RGB = np.array([0.74, 0.82, 0.92], dtype=np.float32)
CONCRETE_TONE = (0.76, 0.75, 0.72)
GROUND_TONE = (0.68, 0.64, 0.57)
CRACK_DARKEN = 0.2  # albedo factor inside a crack
HALO_M = 0.0006  # e-folding distance of the soft darkening just outside a crack edge
HALO_DEPTH = 0.35  # darkening at the crack edge, fading outwards
HALO_REACH = 4 * HALO_M  # halo cut off beyond this (its darkening there is < 1 %)
AMBIENT, DIFFUSE = 0.5, 0.5


@dataclass
class World:
    """A toy scene: structure box, ground square, cracks, markers, texture and light."""

    box: Box
    ground_half_m: float
    cracks: CrackField
    markers: list[Marker] = field(default_factory=list)
    seed: int = 0
    feature_m: float = 0.002
    sun: np.ndarray = field(default_factory=lambda: np.array([0.45, -0.35, 0.82]) / np.linalg.norm([0.45, -0.35, 0.82]))


@dataclass(frozen=True)
class View:
    rgb: np.ndarray  # (H, W, 3) uint8
    mask: np.ndarray  # (H, W) float32 coverage 0..1
    depth: np.ndarray  # (H, W) float32 z-depth, NaN = none


def surface_uv(world: World, hits: Hits) -> np.ndarray:
    """(N, 2) texture coordinates: strip (s, z) on the box sides, (x, y) on ground and top."""
    uv = np.stack([hits.points[:, 0], hits.points[:, 1]], axis=-1)
    side = (hits.surface == STRUCTURE) & (hits.face < 4)
    if side.any():
        s = world.box.world_to_strip(hits.points[side], hits.face[side])
        uv[side] = np.stack([s, hits.points[side, 2]], axis=-1)
    return uv


def crack_excess(world: World, hits: Hits, reach_m: float, candidates: np.ndarray | None = None) -> np.ndarray:
    """(N,) distance - half width to the nearest crack (m), exact below ``reach_m``; +inf off the
    structure's sides and outside ``candidates`` (a bool mask of points that may be near)."""
    out = np.full(len(hits.t), np.inf)
    sel = (hits.surface == STRUCTURE) & (hits.face < 4)
    if candidates is not None:
        sel &= candidates
    if sel.any():
        out[sel] = world.cracks.excess(hits.points[sel], reach_m=reach_m)
    return out


def marker_cover(world: World, hits: Hits) -> tuple[np.ndarray, np.ndarray]:
    """``covered`` (N,) bool (on a marker or its white quiet zone) and its grey albedo (N,)."""
    covered = np.zeros(len(hits.t), dtype=bool)
    grey = np.zeros(len(hits.t), dtype=np.float32)
    if not world.markers:
        return covered, grey
    ok = hits.surface != SKY
    p = hits.points
    for m in world.markers:
        n = np.cross(m.ex, m.ey)
        lo, hi = m.outline.min(axis=0) - 1e-9, m.outline.max(axis=0) + 1e-9
        near = ok & (p[:, 0] >= lo[0]) & (p[:, 0] <= hi[0]) & (p[:, 1] >= lo[1]) & (p[:, 1] <= hi[1])
        idx = np.flatnonzero(near)
        idx = idx[(p[idx, 2] >= lo[2]) & (p[idx, 2] <= hi[2]) & (np.abs((p[idx] - m.origin) @ n) < 1e-9)]
        if not len(idx):
            continue
        c, g = m.albedo(hits.points[idx])
        covered[idx[c]] = True
        grey[idx[c]] = g[c]
    return covered, grey


def shade(world: World, hits: Hits, crack_candidates: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """RGB (N, 3) float32 in [0, 1] and ``inside`` (N,) bool (hit point inside a crack).

    ``crack_candidates``: optional bool mask outside which points are known to be farther than
    the halo from every crack (skips the crack search there)."""
    n = len(hits.t)
    rgb = np.empty((n, 3), dtype=np.float32)
    rgb[:] = SKY_RGB
    uv = surface_uv(world, hits)
    structure = hits.surface == STRUCTURE
    ground = hits.surface == GROUND
    albedo = np.zeros((n, 3), dtype=np.float32)
    if structure.any():
        albedo[structure] = concrete_albedo(uv[structure], seed=world.seed * 7919 + 11, tone=CONCRETE_TONE,
                                            feature_m=world.feature_m)
    if ground.any():
        albedo[ground] = concrete_albedo(uv[ground], seed=world.seed * 7919 + 29, tone=GROUND_TONE,
                                         feature_m=world.feature_m * 1.3)
    covered, grey = marker_cover(world, hits)
    albedo[covered] = grey[covered, None]
    excess = crack_excess(world, hits, reach_m=HALO_REACH, candidates=crack_candidates)
    inside = excess < 0.0
    halo = np.where(excess < HALO_REACH, HALO_DEPTH * np.exp(-np.clip(excess, 0.0, None) / HALO_M), 0.0)
    dark = np.where(inside, 1.0 - CRACK_DARKEN, halo).astype(np.float32)
    albedo *= (1.0 - dark)[:, None]
    hit = hits.surface != SKY
    light = AMBIENT + DIFFUSE * np.clip(hits.normals[hit] @ world.sun, 0.0, None)
    rgb[hit] = albedo[hit] * light[:, None].astype(np.float32)
    return rgb, inside


def _to_8bit(rgb: np.ndarray) -> np.ndarray:
    """Display values in [0, 1] -> uint8 (no gamma: a crack at x0.2 albedo is x0.2 in the image)."""
    return np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)


def _neighbour_change(label: np.ndarray) -> np.ndarray:
    """(H, W) bool: a pixel whose label differs from one of its 8 neighbours."""
    pad = np.pad(label, 1, mode="edge")
    h, w = label.shape
    out = np.zeros(label.shape, dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                out |= pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] != label
    return out


def render_view(world: World, camera: Camera, *, supersample: int = 3) -> View:
    """Render one camera of ``world`` (see the module docstring)."""
    if supersample < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    h, w = camera.height, camera.width
    uv = camera.pixel_centers().reshape(-1, 2)
    origins, dirs = camera.rays(uv)
    hits = intersect(world.box, world.ground_half_m, origins, dirs)
    side = (hits.surface == STRUCTURE) & (hits.face < 4)
    # pixel footprint on the surface (m): z-depth / focal, stretched by the incidence angle; a
    # sub-ray hit is at most ~0.71 footprints from the centre hit and excess is 1-Lipschitz
    unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    cos = np.abs(np.einsum("ij,ij->i", unit, hits.normals))
    foot = np.where(side, hits.t / min(camera.fx, camera.fy) / np.maximum(cos, 0.05), 0.0)
    margin = (0.75 if supersample > 1 else 0.0) * foot + HALO_REACH
    lower = np.full(len(uv), np.inf)  # cheap lower bound of the distance past a crack's edge
    if side.any() and world.cracks.tree is not None:
        lower[side] = world.cracks.lower_bound(hits.points[side], bound_m=float(margin[side].max()))
    rgb, inside = shade(world, hits, crack_candidates=lower < HALO_REACH)
    mask = inside.astype(np.float32)
    depth = np.where(hits.surface == SKY, np.nan, hits.t).astype(np.float32)
    if supersample > 1:
        near_crack = lower < margin
        near_marker = np.zeros(len(uv), dtype=bool)
        if world.markers:
            near_marker = _grow(marker_cover(world, hits)[0].reshape(h, w)).ravel()
        label = (hits.surface * 8 + hits.face).reshape(h, w)
        cand = near_crack | near_marker | _neighbour_change(label).ravel()
        idx = np.flatnonzero(cand)
        if len(idx):
            s = supersample
            off = (np.arange(s) + 0.5) / s - 0.5
            ox, oy = np.meshgrid(off, off)
            sub = (uv[idx, None, :] + np.stack([ox.ravel(), oy.ravel()], axis=-1)[None]).reshape(-1, 2)
            o2, d2 = camera.rays(sub)
            sub_hits = intersect(world.box, world.ground_half_m, o2, d2)
            sub_rgb, sub_inside = shade(world, sub_hits)
            rgb[idx] = sub_rgb.reshape(len(idx), s * s, 3).mean(axis=1)
            mask[idx] = sub_inside.reshape(len(idx), s * s).mean(axis=1)
    return View(rgb=_to_8bit(rgb).reshape(h, w, 3), mask=mask.reshape(h, w), depth=depth.reshape(h, w))


def _grow(m: np.ndarray) -> np.ndarray:
    return _neighbour_change(m.astype(np.int8)) | m
