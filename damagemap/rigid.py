"""Rigid and similarity fits of 3-D point sets, and the angle of a rotation: one home for both.

:func:`fit` is the least-squares closed form (Kabsch; Umeyama's with ``with_scale``), batched:
point sets ``src``, ``dst`` of shape (B, K, 3) give ``scale`` (B,), ``rotation`` (B, 3, 3) and
``translation`` (B, 3) minimising ``sum_k |scale R src_k + t - dst_k|^2`` for each set, never a
reflection. Units are the points' own; the scale is 1 without ``with_scale``. Users:
:mod:`damagemap.register_ransac` (thousands of 3-pair rigid hypotheses at once) and
:func:`damagemap.sfm.accuracy.similarity_align` (one set of camera centres, with scale).
"""

from __future__ import annotations

import numpy as np


def fit(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched fits ``dst ~ scale * R @ src + t`` of (B, K, 3) point sets (K >= 3 for a unique
    rotation): ``(scale (B,), R (B, 3, 3), t (B, 3))``. A set whose ``src`` points all coincide has
    no scale: NaN there with ``with_scale``."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    cs, cd = src.mean(axis=1, keepdims=True), dst.mean(axis=1, keepdims=True)
    xs = src - cs
    h = np.einsum("bki,bkj->bij", xs, dst - cd)
    u, sig, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("bij,bjk->bik", vt.transpose(0, 2, 1), u.transpose(0, 2, 1))))
    fix = np.ones((len(h), 3))
    fix[:, 2] = np.where(d == 0, 1.0, d)  # the last axis flipped where U V^T would reflect
    rot = np.einsum("bji,bj,bkj->bik", vt, fix, u)
    scale = np.ones(len(h))
    if with_scale:
        var = (xs ** 2).sum(axis=(1, 2))
        scale = (sig * fix).sum(axis=1) / np.where(var > 0, var, np.nan)
    return scale, rot, cd[:, 0] - scale[:, None] * np.einsum("bij,bj->bi", rot, cs[:, 0])


def rotation_angle_deg(r: np.ndarray) -> float:
    """The angle of a (3, 3) rotation in degrees, 0..180: from both its cosine (the trace) and its
    sine (the skew part), so that it stays exact near 0, where ``arccos`` of the trace alone
    resolves only ~1e-6 deg."""
    c = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    s = np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2.0
    return float(np.degrees(np.arctan2(s, c)))
