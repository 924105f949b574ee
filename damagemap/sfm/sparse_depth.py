"""Sparse surface points of a posed scene: SIFT matches between neighbouring views, triangulated
with the known poses. The field's depth prior (``FieldConfig.depth_weight``) reads them.

Input: ``cameras`` (the scene's, any pose source: SfM, imported, the toy scene's true ones) and
their (H, W, 3) uint8 images. Output: :class:`SparsePoints`: ``points`` (M, 3) in the scene
frame, each with the camera (``camera`` (M,) int) it was seen from and its distance ``t`` (M,)
from that camera's centre (scene units); a point seen in two views gives two rows.

For each image, its ``neighbours`` cameras with the nearest centres (and an optical axis within
60 deg) are matched: OpenCV SIFT (``max_features`` per image), Lowe's ratio test (0.75) and a
mutual check. A match is triangulated at the midpoint of the two rays' closest approach and kept
when its reprojection error is under ``max_reproj_px`` in both images, both depths are positive
and the rays meet at more than ``min_angle_deg`` (a narrower angle leaves the depth uncertain by
more than a few per cent). Deterministic for given images (OpenCV's SIFT and brute-force matcher).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SparsePoints:
    points: np.ndarray  # (M, 3) float64, scene frame
    camera: np.ndarray  # (M,) int64, index of the camera that saw the point
    t: np.ndarray  # (M,) float64, distance from that camera's centre (scene units)

    def __len__(self) -> int:
        return len(self.points)


def _features(images: list[np.ndarray], max_features: int, valid=None):
    import cv2

    sift = cv2.SIFT_create(nfeatures=max_features)
    out = []
    for img, ok in zip(images, valid or [None] * len(images)):
        grey = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
        kp, desc = sift.detectAndCompute(grey, None if ok is None else ok.astype(np.uint8))
        uv = np.array([k.pt for k in kp], dtype=np.float64).reshape(-1, 2) + 0.5  # OpenCV: pixel centres at .0
        out.append((uv, desc if desc is not None else np.zeros((0, 128), np.float32)))
    return out


def _match(d1: np.ndarray, d2: np.ndarray, ratio: float = 0.75) -> np.ndarray:
    """(K, 2) index pairs: Lowe's ratio test both ways, mutual."""
    import cv2

    if len(d1) < 2 or len(d2) < 2:
        return np.zeros((0, 2), np.int64)
    bf = cv2.BFMatcher(cv2.NORM_L2)

    def one_way(a, b):
        best = {}
        for m, n in bf.knnMatch(a, b, k=2):
            if m.distance < ratio * n.distance:
                best[m.queryIdx] = m.trainIdx
        return best

    ab, ba = one_way(d1, d2), one_way(d2, d1)
    return np.array([(i, j) for i, j in ab.items() if ba.get(j) == i], dtype=np.int64).reshape(-1, 2)


def _pairs(cameras, neighbours: int) -> list[tuple[int, int]]:
    centres = np.array([c.center for c in cameras])
    axes = np.array([c.optical_axis for c in cameras])
    pairs = set()
    for i in range(len(cameras)):
        d = np.linalg.norm(centres - centres[i], axis=1)
        d[i] = np.inf
        d[axes @ axes[i] < 0.5] = np.inf  # axes more than 60 deg apart see different things
        for j in np.argsort(d)[:neighbours]:
            if np.isfinite(d[j]):
                pairs.add((min(i, int(j)), max(i, int(j))))
    return sorted(pairs)


def triangulate_midpoint(o1, d1, o2, d2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Midpoints (K, 3) of the closest approach of rays ``o + t d`` (unit ``d``), and ``t1``, ``t2``.

    The two-view case of :func:`damagemap.sfm.markers.triangulate_point`'s least squares (for two
    rays the point nearest both is this midpoint), for K matches at once; that one takes any number
    of views of one marker corner and drops outlier views."""
    w = o1 - o2
    b = np.sum(d1 * d2, axis=1)
    dd, e = np.sum(d1 * w, axis=1), np.sum(d2 * w, axis=1)
    den = np.maximum(1.0 - b * b, 1e-12)
    t1 = (b * e - dd) / den
    t2 = (e - b * dd) / den
    return 0.5 * (o1 + t1[:, None] * d1 + o2 + t2[:, None] * d2), t1, t2


def sparse_points(cameras, images: list[np.ndarray], *, neighbours: int = 4, max_features: int = 2000,
                  max_reproj_px: float = 1.0, min_angle_deg: float = 3.0,
                  valid: list[np.ndarray | None] | None = None) -> SparsePoints:
    """Triangulated SIFT matches between neighbouring views (see the module docstring); features
    are only detected on ``valid`` pixels ((H, W) bool per image, None = all; :mod:`damagemap.valid`)."""
    feats = _features(images, max_features, valid)
    pts, cams, ts = [], [], []
    cos_max = np.cos(np.radians(min_angle_deg))
    for i, j in _pairs(cameras, neighbours):
        m = _match(feats[i][1], feats[j][1])
        if len(m) == 0:
            continue
        uv1, uv2 = feats[i][0][m[:, 0]], feats[j][0][m[:, 1]]
        o1, d1 = cameras[i].rays(uv1, unit=True)
        o2, d2 = cameras[j].rays(uv2, unit=True)
        x, t1, t2 = triangulate_midpoint(o1, d1, o2, d2)
        ok = (t1 > 0) & (t2 > 0) & (np.sum(d1 * d2, axis=1) < cos_max)
        for cam, uv in ((cameras[i], uv1), (cameras[j], uv2)):
            p, z = cam.project(x)
            ok &= (z > 0) & (np.linalg.norm(p - uv, axis=1) < max_reproj_px)
        pts += [x[ok], x[ok]]
        cams += [np.full(ok.sum(), i), np.full(ok.sum(), j)]
        ts += [np.linalg.norm(x[ok] - o1[ok], axis=1), np.linalg.norm(x[ok] - o2[ok], axis=1)]
    if not pts:
        return SparsePoints(np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0))
    return SparsePoints(np.concatenate(pts), np.concatenate(cams).astype(np.int64), np.concatenate(ts))
