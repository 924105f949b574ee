"""Segmentation metrics (the seed's eqs. 21-24) and their 2-pixel tolerant form.

For a binary prediction P and truth T (H, W) bool: strict precision = |P & T| / |P|, recall =
|P & T| / |T|, F1 = 2 PR / (P + R), mIoU = mean of IoU(crack) = |P & T| / |P | T| and
IoU(background) (the same for the complements). Tolerant (``tol_px`` = 2): a predicted pixel is
correct when a true pixel lies within ``tol_px`` (Euclidean), a true pixel is found when a
predicted one lies within ``tol_px``. Overall figures sum the counts over images (micro average).
Empty denominators give 1.0 (nothing to find / nothing claimed is not an error).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COUNT_KEYS = ("tp", "fp", "fn", "tn", "tp_p", "n_p", "tp_t", "n_t")


def _near(mask: np.ndarray, tol_px: float) -> np.ndarray:
    """Pixels within ``tol_px`` of a True pixel of ``mask``."""
    import cv2

    if not mask.any():
        return np.zeros_like(mask, bool)
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist <= tol_px


def counts(pred: np.ndarray, true: np.ndarray, *, tol_px: float = 2.0,
           near_true: np.ndarray | None = None) -> dict[str, int]:
    """Pixel counts of one image for strict and tolerant metrics (bool masks, same shape).

    ``near_true``: ``_near(true, tol_px)`` when already computed (a threshold sweep reuses it)."""
    pred, true = np.asarray(pred, bool), np.asarray(true, bool)
    if pred.shape != true.shape:
        raise ValueError(f"prediction {pred.shape} and truth {true.shape} differ in shape")
    tp = int(np.count_nonzero(pred & true))
    fp = int(np.count_nonzero(pred & ~true))
    fn = int(np.count_nonzero(~pred & true))
    tn = int(pred.size - tp - fp - fn)
    return {"tp": tp, "fp": fp, "fn": fn, "tn": tn,
            "tp_p": int(np.count_nonzero(pred & (_near(true, tol_px) if near_true is None else near_true))),
            "n_p": tp + fp,
            "tp_t": int(np.count_nonzero(true & _near(pred, tol_px))), "n_t": tp + fn}


def _ratio(a: int, b: int) -> float:
    return a / b if b else 1.0


def _f1(p: float, r: float) -> float:
    return 2 * p * r / (p + r) if p + r else 0.0


@dataclass(frozen=True)
class Scores:
    precision: float
    recall: float
    f1: float
    miou: float
    precision_tol: float
    recall_tol: float
    f1_tol: float

    def as_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


def scores(c: dict[str, int]) -> Scores:
    """Metrics from (summed) counts."""
    p, r = _ratio(c["tp"], c["tp"] + c["fp"]), _ratio(c["tp"], c["tp"] + c["fn"])
    iou_c = _ratio(c["tp"], c["tp"] + c["fp"] + c["fn"])
    iou_b = _ratio(c["tn"], c["tn"] + c["fp"] + c["fn"])
    pt, rt = _ratio(c["tp_p"], c["n_p"]), _ratio(c["tp_t"], c["n_t"])
    return Scores(p, r, _f1(p, r), 0.5 * (iou_c + iou_b), pt, rt, _f1(pt, rt))


def add(a: dict[str, int], b: dict[str, int]) -> dict[str, int]:
    return {k: a.get(k, 0) + b[k] for k in COUNT_KEYS}


def evaluate(probs: list[np.ndarray], trues: list[np.ndarray], *, threshold: float = 0.5, tol_px: float = 2.0,
             sweep: tuple[float, ...] = tuple(np.round(np.arange(0.05, 0.96, 0.05), 2))) -> dict:
    """Per-image and overall scores at ``threshold``, and the threshold in ``sweep`` with the best
    overall strict F1 (and the best tolerant F1)."""
    if len(probs) != len(trues) or not probs:
        raise ValueError(f"need equally many predictions and truths, got {len(probs)} and {len(trues)}")
    per, total = [], {}
    for p, t in zip(probs, trues):
        c = counts(np.asarray(p) >= threshold, t, tol_px=tol_px)
        per.append(scores(c))
        total = add(total, c)
    best, best_tol = (None, -1.0), (None, -1.0)
    for th in sweep:
        tot = {}
        for p, t in zip(probs, trues):
            tot = add(tot, counts(np.asarray(p) >= th, t, tol_px=tol_px))
        s = scores(tot)
        if s.f1 > best[1]:
            best = (float(th), s.f1)
        if s.f1_tol > best_tol[1]:
            best_tol = (float(th), s.f1_tol)
    return {"threshold": threshold, "tol_px": tol_px, "overall": scores(total), "per_image": per,
            "best_threshold": best[0], "best_f1": best[1], "best_threshold_tol": best_tol[0],
            "best_f1_tol": best_tol[1]}
