"""Procedural concrete albedo evaluated on surface coordinates (the same in every view).

``concrete_albedo(uv, seed=..., tone=..., feature_m=...)`` takes (N, 2) surface coordinates in
metres (strip ``(s, z)`` for the structure's vertical faces, ``(x, y)`` for the ground and the top,
see :mod:`damagemap.synth.geometry`) and returns (N, 3) linear RGB albedo in [0, 1]. Detail at
several scales, all proportional to ``feature_m`` (the ground sampling distance, so a scene
looks alike at any scale): low-frequency stains and tint (~150 and ~40 feature sizes), mottling
(~10), aggregate speckles light and dark (~3), small dark pores (~2) and fine noise (~1.5).
Smooth noise alone gives SIFT too few features; the speckles and pores are blob-like corners.

The noise is hash-based value noise (no lattice table, so it never repeats).
"""

from __future__ import annotations

import numpy as np


def _hash01(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """Integer lattice (ix, iy) -> pseudo-random float32 in [0, 1) (a 32-bit integer mix)."""
    h = (ix.astype(np.uint32) * np.uint32(0x27D4EB2D)) ^ (iy.astype(np.uint32) * np.uint32(0x165667B1))
    h ^= np.uint32((seed * 0x9E3779B1) & 0xFFFFFFFF)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    h *= np.uint32(0x297A2D39)
    h ^= h >> np.uint32(15)
    return h.astype(np.float32) * np.float32(1.0 / 4294967296.0)


def value_noise(uv: np.ndarray, cell_m: float, seed: int) -> np.ndarray:
    """(N,) smooth value noise in [0, 1) on a square lattice of ``cell_m`` metres, turned by an
    angle drawn from ``seed`` (so the octaves' lattices are not aligned with each other)."""
    a = (seed * 0.6180339887) % 1.0 * np.pi
    c, s = np.cos(a), np.sin(a)
    uv = np.asarray(uv, dtype=np.float64)
    q = np.stack([c * uv[:, 0] - s * uv[:, 1], s * uv[:, 0] + c * uv[:, 1]], axis=-1) / cell_m
    f = np.floor(q)
    ix, iy = f[:, 0].astype(np.int64), f[:, 1].astype(np.int64)
    fr = (q - f).astype(np.float32)
    w = fr * fr * (3.0 - 2.0 * fr)
    wx, wy = w[:, 0], w[:, 1]
    a = _hash01(ix, iy, seed)
    b = _hash01(ix + 1, iy, seed)
    c = _hash01(ix, iy + 1, seed)
    d = _hash01(ix + 1, iy + 1, seed)
    top = a + (b - a) * wx
    bot = c + (d - c) * wx
    return top + (bot - top) * wy


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def concrete_albedo(uv: np.ndarray, *, seed: int, tone: tuple[float, float, float] = (0.62, 0.61, 0.58),
                    feature_m: float = 0.002) -> np.ndarray:
    """(N, 2) surface coordinates in metres -> (N, 3) float32 albedo in [0, 1]."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if len(uv) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    g = feature_m
    stain = value_noise(uv, 150 * g, seed + 1) * 0.6 + value_noise(uv, 40 * g, seed + 2) * 0.4
    tint = value_noise(uv, 90 * g, seed + 3) - 0.5
    mottle = value_noise(uv, 10 * g, seed + 4) - 0.5
    agg = value_noise(uv, 3.0 * g, seed + 5)
    agg2 = value_noise(uv + 0.37 * g, 2.2 * g, seed + 6)
    pores = value_noise(uv, 2.0 * g, seed + 7)
    fine = value_noise(uv, 1.5 * g, seed + 8) - 0.5
    lum = (1.0 + 0.30 * (stain - 0.5) + 0.16 * mottle + 0.07 * fine
           + 0.14 * _smoothstep(0.70, 0.82, agg) - 0.14 * _smoothstep(0.30, 0.18, agg2)
           - 0.45 * _smoothstep(0.86, 0.93, pores))
    rgb = np.asarray(tone, dtype=np.float32)[None, :] * lum[:, None]
    rgb[:, 0] *= 1.0 + 0.05 * tint
    rgb[:, 2] *= 1.0 - 0.05 * tint
    return np.clip(rgb, 0.0, 1.0).astype(np.float32)
