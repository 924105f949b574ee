"""fusion on the synthetic pier and wall (damagemap.synth) with its TRUE masks and depth maps.

Points on the ground-truth crack polylines (away from the tapered tips, where the crack spans at
least 1 px in the best view) must vote > 0.5; points 20 mm beside them on the same face, and away
from every crack, must vote < 0.05.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from damagemap.fusion import load_views, points_from_depth, vote, vote_per_view
from damagemap.scene import load_scene


@pytest.fixture(params=["tiny_pier", "tiny_wall"])
def pier(request):
    """The conftest's toy scenes (box pier, wall): 8 views of 240x180, 4 mm/px, cracks 6-12 mm."""
    return request.getfixturevalue(request.param)


def _face_normal(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Outward normal of the box face each point (M, 3) lies on (the axis at lo or hi)."""
    normals = np.zeros_like(points)
    for axis in (0, 1):  # vertical faces only (cracks lie on them)
        normals[np.isclose(points[:, axis], hi[axis], atol=1e-6), axis] = 1.0
        normals[np.isclose(points[:, axis], lo[axis], atol=1e-6), axis] = -1.0
    return normals


def _probe_points(gt: dict, offset_m: float):
    """Per crack vertex away from the tips: the vertex, its normal, and points offset_m beside it."""
    lo, hi = (np.array(b) for b in gt["bounds"])
    on, normals, beside, beside_n, on_w = [], [], [], [], []
    for crack in gt["cracks"]:
        line, widths = np.array(crack["polyline"]), np.array(crack["widths_m"])
        n = _face_normal(line, lo, hi)
        tangent = np.gradient(line, axis=0)
        side = np.cross(n, tangent)
        side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-12)
        good = (widths >= 0.5 * widths.max()) & (np.abs(n).sum(1) == 1)
        on.append(line[good])
        on_w.append(widths[good])
        normals.append(n[good])
        beside += [line[good] + s * offset_m * side[good] for s in (-1, 1)]
        beside_n += [n[good], n[good]]
    on, normals, on_w = np.concatenate(on), np.concatenate(normals), np.concatenate(on_w)
    beside, beside_n = np.concatenate(beside), np.concatenate(beside_n)
    # keep offset points that stay on a face and are away from every crack
    all_lines = np.concatenate([np.array(c["polyline"]) for c in gt["cracks"]])
    from scipy.spatial import cKDTree

    clear = cKDTree(all_lines).query(beside)[0] > 0.75 * offset_m
    inside = np.all((beside >= lo - 1e-9) & (beside <= hi + 1e-9), axis=1)
    return on, normals, on_w, beside[clear & inside], beside_n[clear & inside]


def test_true_masks_vote_on_and_beside_the_cracks(pier):
    gt = json.loads((pier / "gt.json").read_text())
    views = load_views(load_scene(pier), with_colors=False)
    on, n_on, width_on, beside, n_beside = _probe_points(gt, 0.020)
    assert len(on) > 100 and len(beside) > 100
    res_on = vote(on, n_on, views)
    res_beside = vote(beside, n_beside, views)
    seen_on, seen_beside = res_on.views > 0, res_beside.views > 0
    # an 8-view rig leaves some face strips seen only at grazing angles (cut by min_cos)
    assert seen_on.mean() > 0.8 and seen_beside.mean() > 0.8
    # The masks are pixel coverage, so a crack narrower than a pixel in every view that sees it
    # is < 0.5 everywhere. weight = cos / GSD is pixels per metre across the crack at worst-case
    # foreshortening: keep the points whose crack spans >= 1 px in their best view (on tiny_pier
    # 0.6-0.8 px gave 80 % > 0.5, 0.8-1 px 97 %, >= 1 px 100 %).
    probs, weights = vote_per_view(on, n_on, views)
    apparent_px = width_on * weights.max(axis=0)
    resolved = seen_on & (apparent_px >= 1.0)
    assert resolved.mean() > 0.5
    assert np.mean(res_on.prob[resolved] > 0.5) > 0.95
    assert np.median(res_on.prob[seen_on]) > 0.8
    assert np.mean(res_beside.prob[seen_beside] < 0.05) > 0.95


def test_fused_cloud_crack_points_lie_on_the_cracks(pier):
    gt = json.loads((pier / "gt.json").read_text())
    views = load_views(load_scene(pier), with_colors=False)
    cloud = points_from_depth(views, stride=2)
    res = vote(cloud.points, cloud.normals, views)
    from scipy.spatial import cKDTree

    lines = np.concatenate([np.array(c["polyline"]) for c in gt["cracks"]])
    max_half = max(c["max_width_m"] for c in gt["cracks"]) / 2
    dist = cKDTree(lines).query(cloud.points)[0]
    crack = res.prob > 0.5
    assert crack.sum() > 50
    # precision: crack points within half the widest crack plus one voxel of a true polyline
    assert np.mean(dist[crack] < max_half + cloud.spacing_m) > 0.95
    # far from cracks the cloud is clean
    assert np.mean(res.prob[dist > 0.03] < 0.05) > 0.99
