"""Neighbourhoods of crack points in a cloud, in memory that scales with the cracks, not the cloud.

``points`` (N, 3) and ``query`` / ``cand_points`` (M, 3) are in the same frame and units (scene
frame, metres in a metric scene); ``radius`` in those units. Every function returns sorted int64
indices into ``points``. Before these, the measure stage asked a KD-tree for one ball per crack
point and held all the balls' Python lists (crack points x ~5,000 ints at 0.5 mm spacing: the
4.7 GB peak of docs/benchmarks/scaling.md), and it built a KD-tree over the whole cloud.
"""

from __future__ import annotations

import numpy as np

from damagemap.measure.params import MeasureParams


def near_indices_balls(tree, points: np.ndarray, query: np.ndarray, radius: float) -> np.ndarray:
    """Sorted indices of ``points`` (the cloud of ``tree``) within ``radius`` of any of ``query``
    (M, 3): the union of one ball per query point. Reference implementation of
    :func:`near_indices`; it holds every ball's Python list at once, O(M x points per ball)
    memory (4.7 GB at 0.5 mm/px: docs/benchmarks/scaling.md)."""
    near = tree.query_ball_point(query, r=radius)
    return np.unique(np.concatenate([np.asarray(n, dtype=np.int64) for n in near]))


def near_indices(tree, points: np.ndarray, query: np.ndarray, radius: float, *, chunk: int = 64) -> np.ndarray:
    """The same set as :func:`near_indices_balls` in O(result + M) memory.

    The query points are thinned to one per cell of ``radius / 2``; every query point lies within
    ``radius / 2 * sqrt(3)`` of its cell's representative, so the balls of radius
    ``radius * (1 + sqrt(3) / 2)`` around the representatives hold every wanted point (marked in
    an (N,) bool array, ``chunk`` balls at a time); the exact test keeps the points whose nearest
    query point is within ``radius``.
    """
    from scipy.spatial import cKDTree

    query = np.asarray(query, dtype=np.float64)
    if len(query) == 0:
        return np.zeros(0, np.int64)
    cell = radius / 2.0
    keys = np.floor((query - query.min(axis=0)) / cell).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    reps = query[np.sort(first)]
    mark = np.zeros(len(points), bool)
    for start in range(0, len(reps), chunk):
        for lst in tree.query_ball_point(reps[start:start + chunk], r=radius * (1.0 + np.sqrt(3.0) / 2.0)):
            mark[lst] = True
    cand = np.flatnonzero(mark)
    del mark
    d, _ = cKDTree(query).query(points[cand], distance_upper_bound=radius * (1.0 + 1e-9) + 1e-300)
    return cand[d <= radius]


def neighbourhood_radius(params: MeasureParams, spacing_m: float) -> float:
    """Distance from a crack candidate (``prob >= low_threshold``) within which measuring reads
    cloud points: the patch is fitted to points within ``margin`` of the crack's points, the grid
    cells lie within ``margin`` of them on the patch, and each cell reads the cloud within 3
    spacings; ``2 x margin + 4 x spacing`` leaves a cell up to ``margin + spacing`` off its patch."""
    return 2.0 * params.margin(spacing_m) + 4.0 * spacing_m


def near_candidates(points: np.ndarray, cand_points: np.ndarray, radius: float, *, chunk: int = 1 << 20) -> np.ndarray:
    """Sorted indices of ``points`` within ``radius`` of any of ``cand_points``, ``chunk`` points
    at a time (memory O(chunk + result))."""
    from scipy.spatial import cKDTree

    if len(cand_points) == 0:
        return np.zeros(0, np.int64)
    tree = cKDTree(cand_points)
    lo, hi = cand_points.min(axis=0) - radius, cand_points.max(axis=0) + radius
    out = []
    for start in range(0, len(points), chunk):
        part = points[start:start + chunk]
        box = np.flatnonzero(np.all((part >= lo) & (part <= hi), axis=1))
        d, _ = tree.query(part[box], distance_upper_bound=radius * (1.0 + 1e-9))
        out.append(start + box[d <= radius])
    return np.concatenate(out)
