"""Classical crack baseline: multi-scale black-top-hat with contrast normalisation and shape cleaning.

``classical_probability(rgb)`` takes (H, W, 3) float RGB in 0..1 and returns (H, W) float32 in
[0, 1]. Steps: grey level; black-top-hat (closing minus image) with elliptical structuring
elements of diameters ``scales_px`` (a crack narrower than the element responds); the maximum
over scales divided by a robust noise level of the response (median + MAD of the image); a soft
ramp between ``lo`` and ``hi`` noise units; then connected components of the thresholded map that
are small (< ``min_area_px``) or not elongated (pores, aggregate) are suppressed. Defaults were
set on CrackForest training images (001-080) only.
"""

from __future__ import annotations

import numpy as np


def black_tophat(grey: np.ndarray, *, scales_px: tuple[int, ...] = (7, 11, 15)) -> np.ndarray:
    """(H, W) float32: max over scales of closing(grey) - grey (grey in 0..1)."""
    import cv2

    g = np.ascontiguousarray(grey, dtype=np.float32)
    out = np.zeros_like(g)
    for d in scales_px:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))
        out = np.maximum(out, cv2.morphologyEx(g, cv2.MORPH_BLACKHAT, k))
    return out


def _elongated(mask: np.ndarray, *, min_area_px: int, min_elongation: float) -> np.ndarray:
    """Keep components with area >= min_area_px and (major axis / sqrt(area)) >= min_elongation."""
    import cv2

    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    for i in range(1, n):
        area = stats[i, cv2.CC_STAT_AREA]
        extent = float(np.hypot(stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT]))
        keep[i] = area >= min_area_px and extent / np.sqrt(area) >= min_elongation
    return keep[lab]


def classical_probability(rgb: np.ndarray, *, scales_px: tuple[int, ...] = (7, 11, 15), lo: float = 0.0,
                          hi: float = 4.0, min_area_px: int = 40, min_elongation: float = 2.5,
                          smooth_px: float = 1.0) -> np.ndarray:
    """(H, W) float32 crack probability in [0, 1] of an (H, W, 3) float RGB image in 0..1."""
    import cv2

    grey = np.asarray(rgb, np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
    if smooth_px > 0:
        grey = cv2.GaussianBlur(grey, (0, 0), smooth_px)
    r = black_tophat(grey, scales_px=scales_px)
    med = float(np.median(r))
    mad = float(np.median(np.abs(r - med))) * 1.4826 + 1e-4
    z = (r - med) / mad
    prob = np.clip((z - lo) / (hi - lo), 0.0, 1.0).astype(np.float32)
    keep = _elongated(prob > 0.5, min_area_px=min_area_px, min_elongation=min_elongation)
    support = cv2.dilate(keep.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return np.where(support, prob, prob * 0.2).astype(np.float32)
