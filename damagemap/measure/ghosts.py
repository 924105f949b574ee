"""Traces that are not cracks of the surface: ghosts of a real crack, seen through a floater.

A radiance field's floater (a blob of density in front of the surface that the images do not
show) is in the depth maps but not in the masks, so its cloud points take the probability of the
crack behind it, and the measure stage may trace a second, "ghost" crack on it. Two tests:

- :func:`path_support` (per trace, 2-D, in grid cells): the share of a trace's main path that lies
  near its instance's own points. The plane sweep can move a floater's grid onto a plane through
  the real crack, where the views agree, and the trace then runs far past the floater's few
  points (the demo field of session 10: 21 points under an 81 mm trace, support 0.27; every real
  crack measured so far: 0.98-1.0).
- :func:`find_ghosts` (per crack, 3-D): a crack whose polyline, in the views whose masks mark it,
  falls on the image of a longer crack is that crack's ghost: a second real crack lines up with
  another in every view only where it is the same curve, however the two lie in depth.

Frames: polylines in the scene frame (metres in a metric scene), as the cameras'.
"""

from __future__ import annotations

import numpy as np

from damagemap.measure.surface import densify_polyline


def path_support(path: np.ndarray, points: np.ndarray, radius: float) -> float:
    """Fraction (0..1) of the length of the polyline ``path`` (K, 2) within ``radius`` of one of
    ``points`` (P, 2), same units; each vertex carries half of each segment beside it. A path of
    zero length counts its vertices; an empty path is supported (1), no points support nothing (0)."""
    from scipy.spatial import cKDTree

    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(path) == 0:
        return 1.0
    if len(points) == 0:
        return 0.0
    near = cKDTree(points).query(path)[0] <= radius
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    weight = np.r_[seg, 0.0] + np.r_[0.0, seg]
    if weight.sum() <= 0:
        return float(near.mean())
    return float(weight[near].sum() / weight.sum())


def _in_view(cam, poly: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    uv, z = cam.project(poly)
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    return uv, z, inside


def _marked(prob: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(K,) bool: the mask ``prob`` (H, W) is >= 0.5 within one pixel of each of ``uv`` (K, 2)."""
    h, w = prob.shape
    col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    hit = np.zeros(len(uv), bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            r, c = np.clip(row + dr, 0, h - 1), np.clip(col + dc, 0, w - 1)
            hit |= prob[r, c] >= 0.5
    return hit


def find_ghosts(polylines: list[np.ndarray], widths_m: list[float], views, *, share: float = 0.8,
                tol_px: float = 2.0, min_views: int = 2) -> dict[int, int]:
    """``{ghost: crack}``: indices into ``polylines`` (each (K, 3), longest first) of the cracks
    that are ghosts of a longer one, and of that crack.

    A crack's *marking* views are those that see half of its polyline and whose mask marks
    ``share`` of its vertices as crack. It is a ghost of a longer crack (not itself a ghost) when
    it has ``min_views`` marking views and in ``share`` of them ``share`` of its vertices project
    within ``tol_px`` plus half that crack's width of that crack's projected polyline (the width
    in pixels at the ghost's depth). No occlusion test: the crack behind a floater is hidden in the
    floater's depth, not in the images. Each view's mask is read once (``views.probs[k]``).
    """
    from scipy.spatial import cKDTree

    n = len(polylines)
    marked = np.zeros(n, int)
    agree = np.zeros((n, n), int)
    polys = [np.asarray(p, dtype=np.float64) for p in polylines]
    for k, cam in enumerate(views.cameras):
        proj = [_in_view(cam, p) for p in polys]
        prob = None
        boxes = [None] * n
        for i, (uv, z, inside) in enumerate(proj):
            if len(uv) and inside.mean() >= 0.5:
                boxes[i] = (uv[inside].min(axis=0), uv[inside].max(axis=0))
        for i in range(1, n):
            if boxes[i] is None:
                continue
            uv, z, inside = proj[i]
            prob = views.probs[k] if prob is None else prob
            if np.mean(_marked(prob, uv[inside])) < share:
                continue
            marked[i] += 1
            gsd = float(np.median(cam.ground_sampling_distance(z[inside])))
            for j in range(i):
                if boxes[j] is None:
                    continue
                reach = tol_px + 0.5 * widths_m[j] / gsd
                if np.any(boxes[i][0] > boxes[j][1] + reach) or np.any(boxes[i][1] < boxes[j][0] - reach):
                    continue
                ouv, _, oin = _in_view(cam, densify_polyline(polys[j], 0.5 * gsd))
                d, _ = cKDTree(ouv[oin]).query(uv[inside])
                agree[i, j] += float(np.mean(d <= reach)) >= share
    ghosts: dict[int, int] = {}
    for i in range(1, n):
        if marked[i] < min_views:
            continue
        for j in range(i):
            if j not in ghosts and agree[i, j] >= share * marked[i]:
                ghosts[i] = j
                break
    return ghosts
