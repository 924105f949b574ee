"""How far the views disagree on a crack's width, and the resolution they measured it at.

:func:`width_spread` reads the crack's grid one view at a time (``fusion.voting.iter_per_view``:
each view's visible cells, probabilities and vote weights ``cos / GSD ** gsd_power``) and returns
the weighted spread of the per-view mean widths (cells), the effective number of views, the views
that see any of the path, and the GSD of the measuring views at the path (scene units per pixel,
weighted as their votes). :func:`weighted_spread` is the weighted standard deviation it uses.
"""

from __future__ import annotations

import numpy as np

from damagemap.measure.grid import Grid, cell_index
from damagemap.measure.trace2d import Trace2D, cross_widths, tangents_of


def width_spread(grid: Grid, tr: Trace2D, per_view, cameras) -> tuple[float, float, int, float]:
    """Spread (cells) of per-view mean widths over the main path, the effective number of views it
    was taken over (those seeing >= 30 % of the path), the number of views seeing any of it, and
    the GSD those views had at the path (scene units per pixel, weighted as the widths; NaN when no
    view sees 30 % of it): the resolution the crack was measured at.

    Each view counts with its mean vote weight over the path vertices it sees, the weight its
    probabilities had in the fused grid (``cos / GSD ** gsd_power``): the spread is the weighted
    standard deviation and the effective number ``(sum w)^2 / sum w^2``, so ``spread / sqrt(n)``
    is the standard error of a mean weighted as the fused one (equal weights: the plain std and
    count)."""
    path = tr.paths[0]
    tan = tangents_of(path)
    hw = float(np.max(tr.widths[0])) + 3.0
    cells = np.clip(np.round(path).astype(int), 0, np.array(grid.shape) - 1)
    vertex_idx = cell_index(grid.flat, cells[:, 0] * grid.shape[1] + cells[:, 1])
    means, weights, gsds, seen_by = [], [], [], 0
    for v, point, prob, weight in per_view:  # one view at a time (fusion.voting.iter_per_view)
        vals = np.zeros(len(grid.flat))
        vals[point] = prob
        wts = np.zeros(len(grid.flat))
        wts[point] = weight
        saw = np.zeros(len(grid.flat), bool)
        saw[point] = True
        vis = (vertex_idx >= 0) & saw[np.maximum(vertex_idx, 0)]
        if vis.sum() == 0:
            continue
        seen_by += 1
        if vis.mean() < 0.3:
            continue
        w_view = cross_widths(grid.image(vals), path[vis], tan[vis], hw)
        ref = float(np.mean(tr.widths[0][vis]))
        if ref > 0:
            means.append(float(np.mean(w_view)) / ref * tr.mean_width)
            weights.append(float(np.mean(wts[vertex_idx[vis]])))
            z = cameras[v].world_to_camera_cv(grid.points[vertex_idx[vis]].mean(axis=0, keepdims=True))[:, 2]
            gsds.append(float(cameras[v].ground_sampling_distance(z)[0]))
    w = np.asarray(weights)
    gsd = float(np.sum(w * np.asarray(gsds)) / np.sum(w)) if len(w) and np.sum(w) > 0 else float("nan")
    return (*weighted_spread(np.asarray(means), w), seen_by, gsd)


def weighted_spread(x: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Weighted standard deviation of ``x`` (K,) with weights ``w`` (K,) >= 0, and the effective
    number of samples ``(sum w)^2 / sum w^2``; ``(0, K)`` for fewer than 2 samples or no weight."""
    k = len(x)
    total = float(np.sum(w)) if k else 0.0
    if k < 2 or not total > 0:
        return 0.0, float(k)
    mean = float(np.sum(w * x)) / total
    std = float(np.sqrt(max(float(np.sum(w * (x - mean) ** 2)) / total, 0.0)))
    return std, total ** 2 / float(np.sum(w * w))
