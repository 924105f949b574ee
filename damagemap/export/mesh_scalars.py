"""Mesh vertex values from the cloud, and crack areas on the mesh: the last stage of
:func:`damagemap.export.mesh.make_mesh`.

Contract: ``cloud_points`` (N, 3) and ``vertices`` (V, 3) in the same frame and units; ``faces``
(F, 3) integer vertex indices; per-point ``scalars`` {name: (N,)} become per-vertex (V,) arrays
(float32 for float scalars, the input dtype for integer ones), ``colors`` (N, 3) uint8 become
(V, 3) uint8; areas are in units squared. Re-exported by :mod:`damagemap.export.mesh`.
"""

from __future__ import annotations

import numpy as np

CRACK_THRESHOLD = 0.5


def transfer_scalars(cloud_points: np.ndarray, vertices: np.ndarray, scalars: dict[str, np.ndarray],
                     colors: np.ndarray | None, *, k: int = 4, radius: float) -> dict:
    """Carry the cloud's per-point values onto mesh vertices.

    Float scalars: inverse-distance weights (power 2) over the ``k`` nearest points within
    ``radius`` (the nearest one alone when none is that close). Integer scalars (ids, counts):
    nearest point. Colours: same weights as floats. Returns ``{"scalars", "colors", "support_dist"}``.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(cloud_points)
    k = max(1, min(k, len(cloud_points)))
    dist, idx = tree.query(vertices, k=k)
    dist, idx = dist.reshape(len(vertices), k), idx.reshape(len(vertices), k)
    w = 1.0 / np.maximum(dist, 1e-3 * radius) ** 2
    w[dist > radius] = 0.0
    w[:, 0] = np.where(w.sum(axis=1) == 0, 1.0, w[:, 0])
    w /= w.sum(axis=1, keepdims=True)
    out_scalars = {}
    for name, values in scalars.items():
        values = np.asarray(values)
        if np.issubdtype(values.dtype, np.integer):
            out_scalars[name] = values[idx[:, 0]]
        else:
            out_scalars[name] = np.einsum("ij,ij->i", w, values.astype(np.float64)[idx]).astype(np.float32)
    out_colors = None
    if colors is not None:
        out_colors = np.clip(np.round(np.einsum("ij,ijc->ic", w, colors.astype(np.float64)[idx])), 0, 255)
        out_colors = out_colors.astype(np.uint8)
    return {"scalars": out_scalars, "colors": out_colors, "support_dist": dist[:, 0].astype(np.float32)}


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) areas of triangles ``faces`` (F, 3) over ``vertices`` (V, 3)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def area_above(values: np.ndarray, faces: np.ndarray, areas: np.ndarray, threshold: float) -> np.ndarray:
    """(F,) area of each triangle where the linearly interpolated vertex value is >= threshold.

    For a linear function on a triangle with sorted vertex values f0 <= f1 <= f2 the region
    {f >= t} is a corner triangle (t > f1: fraction ((f2-t)^2 / ((f2-f0)(f2-f1)))) or the complement
    of one (t <= f1: 1 - (t-f0)^2 / ((f1-f0)(f2-f0))).
    """
    f = np.sort(values[faces].astype(np.float64), axis=1)
    f0, f1, f2 = f[:, 0], f[:, 1], f[:, 2]
    frac = np.zeros(len(f))
    frac[f0 >= threshold] = 1.0
    mid = (f0 < threshold) & (f2 >= threshold)
    hi = mid & (threshold > f1)
    lo = mid & ~hi
    with np.errstate(divide="ignore", invalid="ignore"):
        frac[hi] = (f2[hi] - threshold) ** 2 / ((f2[hi] - f0[hi]) * (f2[hi] - f1[hi]))
        frac[lo] = 1.0 - (threshold - f0[lo]) ** 2 / ((f1[lo] - f0[lo]) * (f2[lo] - f0[lo]))
    return np.clip(np.nan_to_num(frac, nan=1.0), 0.0, 1.0) * areas


def crack_areas(vertices: np.ndarray, faces: np.ndarray, crack_prob: np.ndarray,
                crack_id: np.ndarray | None = None, *, threshold: float = CRACK_THRESHOLD):
    """(integral of crack_prob dA, area with crack_prob >= threshold, {id: thresholded area})."""
    areas = triangle_areas(vertices, faces)
    weighted = float(np.sum(areas * crack_prob[faces].mean(axis=1)))
    above = area_above(crack_prob, faces, areas, threshold)
    by_id: dict[int, float] = {}
    if crack_id is not None:
        face_id = crack_id[faces].max(axis=1)  # a face touching a crack vertex belongs to it
        for cid in np.unique(face_id[face_id >= 0]):
            by_id[int(cid)] = float(above[face_id == cid].sum())
    return weighted, float(above.sum()), by_id
