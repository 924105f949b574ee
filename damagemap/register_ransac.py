"""Seeded RANSAC over feature correspondences: the global step of :mod:`damagemap.register`, repeatable.

Open3D's ``registration_ransac_based_on_feature_matching`` runs its hypotheses on several threads
and stops on a confidence they update as they go, so the same seed returned other poses on a loaded
CPU (a wall slid 0.53 m, docs/benchmarks/compare.md, session 23). This is the same algorithm on one
NumPy random stream, in batches, so a seed always gives the same pose:

1. correspondences: each source point's nearest target point in feature space (FPFH, 33-D), kept
   where the target's nearest source point is that point (mutual); all of them when fewer than
   ``MIN_MUTUAL`` are mutual (a 180-degree-turned wall kept 8 mutual pairs, 2 of them right, and
   every seed returned the same wrong pose; its 660 plain pairs hold 12 right ones);
2. hypotheses: 3 correspondences drawn at random; kept when every edge of the source triangle is
   within ``edge_ratio`` of the target's (both ways), then the rigid fit (Kabsch) moves each
   sampled source point within ``dist`` of its target;
3. each kept hypothesis is scored on the geometry, as Open3D does: the source points it brings
   within ``dist`` of a target point (ties: the lower RMS). Counting only the correspondences it
   brings close was tried first: on a wall turned 90 degrees (16 correspondences, 6 right) a
   wrong half turn won, the same for every seed, and 30 seeds never came near the truth;
4. the draws stop after ``max_iter``, or once the best hypothesis's share ``w`` of correspondence
   inliers makes ``log(1 - confidence) / log(1 - w^3)`` draws enough. The best hypothesis is
   returned as fitted to its three samples: ICP refines it.

Shapes: points (N, 3) and (M, 3) float64 in metres; features (N, D) and (M, D). Returns a (4, 4)
rigid transform mapping source points onto target points (the identity when there are fewer than
3 correspondences or no triple passes the checks).
"""

from __future__ import annotations

import numpy as np

from damagemap.rigid import fit

BATCH = 4096  # hypotheses drawn at once
EVAL_CHUNK = 256  # hypotheses scored at once against every source point
MIN_MUTUAL = 9  # three samples' worth, Open3D's rule too


def correspondences(src_features: np.ndarray, dst_features: np.ndarray,
                    min_mutual: int = MIN_MUTUAL) -> tuple[np.ndarray, np.ndarray]:
    """(source indices, target indices) of the mutual nearest neighbours in feature space."""
    from scipy.spatial import cKDTree

    if len(src_features) == 0 or len(dst_features) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    fwd = cKDTree(dst_features).query(src_features)[1]
    back = cKDTree(src_features).query(dst_features)[1]
    src = np.arange(len(src_features))
    mutual = back[fwd] == src
    if mutual.sum() >= min_mutual:
        return src[mutual], fwd[mutual]
    return src, fwd


def ransac(src: np.ndarray, dst: np.ndarray, src_features: np.ndarray, dst_features: np.ndarray, *,
           dist: float, seed: int, edge_ratio: float = 0.9, max_iter: int = 100_000,
           confidence: float = 0.999) -> np.ndarray:
    """The rigid (4, 4) transform taking ``src`` onto ``dst`` (see the module docstring)."""
    from scipy.spatial import cKDTree

    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    ci, cj = correspondences(np.asarray(src_features), np.asarray(dst_features))
    best = np.eye(4)
    if len(ci) < 3:
        return best
    ps, pd, tree = src[ci], dst[cj], cKDTree(dst)
    rng = np.random.default_rng(seed)
    best_key = (0, 0.0)  # (inlier points, -rms): larger is better
    drawn, needed = 0, max_iter
    while drawn < min(max_iter, needed):
        b = min(BATCH, max_iter - drawn)
        drawn += b
        rot, tr = _hypotheses(ps, pd, rng.integers(0, len(ps), (b, 3)), dist, edge_ratio)
        for k in range(0, len(rot), EVAL_CHUNK):
            r, q = rot[k:k + EVAL_CHUNK], tr[k:k + EVAL_CHUNK]
            d = tree.query((np.einsum("bij,nj->bni", r, src) + q[:, None]).reshape(-1, 3),
                           distance_upper_bound=dist)[0].reshape(len(r), -1)
            inl = np.isfinite(d)
            n = inl.sum(axis=1)
            rms = np.sqrt(np.where(inl, d * d, 0.0).sum(axis=1) / np.maximum(n, 1))
            j = int(np.lexsort((rms, -n))[0])
            if (int(n[j]), -float(rms[j])) > best_key:
                best_key = (int(n[j]), -float(rms[j]))
                best = np.eye(4)
                best[:3, :3], best[:3, 3] = r[j], q[j]
                needed = min(needed, _draws_needed(np.mean(np.sum((ps @ r[j].T + q[j] - pd) ** 2, axis=1) < dist * dist),
                                                   confidence, max_iter))
    return best


def _hypotheses(ps: np.ndarray, pd: np.ndarray, idx: np.ndarray, dist: float,
                edge_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Rigid fits (rotations (H, 3, 3), translations (H, 3)) of the sampled correspondence triples
    ``idx`` (B, 3) that pass the edge-length and distance checks."""
    idx = idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])]
    s, t = ps[idx], pd[idx]
    es = np.linalg.norm(s[:, [0, 0, 1]] - s[:, [1, 2, 2]], axis=2)
    et = np.linalg.norm(t[:, [0, 0, 1]] - t[:, [1, 2, 2]], axis=2)
    ok = np.all((es >= edge_ratio * et) & (et >= edge_ratio * es), axis=1)
    _, rot, tr = fit(s[ok], t[ok])
    moved = np.einsum("bij,bkj->bki", rot, s[ok]) + tr[:, None]
    close = np.all(np.linalg.norm(moved - t[ok], axis=2) < dist, axis=1)
    return rot[close], tr[close]


def _draws_needed(w: float, confidence: float, max_iter: int) -> int:
    """Draws that find an all-inlier triple with ``confidence`` at inlier share ``w``."""
    if w ** 3 < 1e-12:
        return max_iter
    if w >= 1.0:
        return 1
    return min(max_iter, int(np.ceil(np.log(1 - confidence) / np.log1p(-w ** 3))))
