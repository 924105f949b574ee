"""Spatial helpers for voting: a Morton (Z-order) point order and a conservative box-in-view test.

Voting streams points in chunks; when the chunks are spatially compact (consecutive points in
Morton order), most chunk x view pairs of a large scene can be skipped after projecting only the
chunk's bounding box (8 corners) instead of its points.
"""

from __future__ import annotations

import numpy as np

from damagemap.cameras import Camera

MORTON_BITS = 10  # per axis: 1024^3 cells


def _spread_bits(x: np.ndarray) -> np.ndarray:
    """Insert two zero bits between each of the low 10 bits of ``x`` (uint64)."""
    x = x & np.uint64(0x3FF)
    x = (x | (x << np.uint64(16))) & np.uint64(0x030000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x0300F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x030C30C3)
    x = (x | (x << np.uint64(2))) & np.uint64(0x09249249)
    return x


def morton_order(points: np.ndarray) -> np.ndarray:
    """(N,) int64 permutation sorting (N, 3) points along a Z-order curve over cubic cells (the
    longest side of the bounding box split in 1024), so consecutive points fill compact, roughly
    isotropic regions even on a long thin structure. Non-finite points sort last."""
    points = np.asarray(points, dtype=np.float64)
    finite = np.all(np.isfinite(points), axis=1)
    if not finite.any():
        return np.arange(len(points))
    lo = np.array([np.min(points[finite, a]) for a in range(3)])
    extent = max(float(max(np.max(points[finite, a]) - lo[a] for a in range(3))), 1e-300)
    code = np.zeros(len(points), dtype=np.uint64)
    for axis in range(3):  # one axis at a time keeps the temporaries at O(N) 8-byte arrays
        scaled = (points[:, axis] - lo[axis]) * (2**MORTON_BITS / extent)
        cells = np.clip(np.nan_to_num(scaled), 0, 2**MORTON_BITS - 1).astype(np.uint64)
        code |= _spread_bits(cells) << np.uint64(axis)
    code[~finite] = np.uint64(2**63)
    return np.argsort(code)


def box_may_be_visible(cam: Camera, lo: np.ndarray, hi: np.ndarray) -> bool:
    """False only when the axis-aligned box [lo, hi] (world, same frame as ``cam``) certainly
    projects outside ``cam``'s image or lies behind it; True otherwise (conservative).

    A pinhole projection of a box wholly in front of the camera lies in the convex hull of its
    corners' projections, so all corners beyond one image edge prove the box outside. With lens
    distortion the image of a box is not convex: nothing is culled.
    """
    if cam.has_distortion:
        return True
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    uv, z = cam.project(corners)
    if np.all(z <= 0):
        return False
    if np.any(z <= 1e-9):
        return True  # the box straddles the camera plane
    u, v = uv[:, 0], uv[:, 1]
    return not (np.all(u < 0) or np.all(u >= cam.width) or np.all(v < 0) or np.all(v >= cam.height))
