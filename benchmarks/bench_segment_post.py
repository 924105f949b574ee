"""Does post-processing the probability map lift strict F1 on CrackForest? (issue 4; ninth session)

    .venv/bin/python benchmarks/bench_segment_post.py [--weights W.pt] [--scale 1] [--threads 2]

Three rules that reshape the mask without retraining, each with its parameters chosen on the
validation stems 061-080 (best strict F1 over a small grid) and then applied unchanged to the
test stems 081-118:

* ``threshold``: ``p > t`` (the reference);
* ``ridge``: ``p > t`` and ``p >= r x`` the local maximum of ``p`` within a k x k disk, which thins
  every crack by the same fraction of its own peak (a threshold thins faint cracks first);
* ``hysteresis``: ``p > lo`` components that hold a pixel ``p > hi``;
* ``redraw``: the skeleton of ``p > t`` redrawn as disks of radius ``k x`` the mask's own
  half-width ``+ a`` (the net's placement, a label-like width).

A last row is an oracle, not a rule: each image cut at the threshold that maximises its own strict
F1 against its own label (tenth session). It bounds every per-image adaptive threshold (one chosen
from the image's brightness, contrast or the map's statistics).

The labels' strokes are ~3 px wide and the net's ~4 px (bench_segment_val.py), so a rule that
narrows strokes without losing placement would gain; the table says whether one does.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_segment_strict import load_split  # noqa: E402


def strict_f1(masks, trues) -> float:
    """Pooled strict F1 (seed eq. 23). Not metrics.counts: that also computes the 2-px counts
    (two distance transforms per call), which the grids below would pay ~100 times per image."""
    tp = fp = fn = 0
    for p, t in zip(masks, trues):
        tp += int((p & t).sum())
        fp += int((p & ~t).sum())
        fn += int((~p & t).sum())
    return 2 * tp / max(2 * tp + fp + fn, 1)


def threshold(probs, t):
    return [p > t for p in probs]


def ridge(probs, t, r, k):
    import cv2

    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    return [(p > t) & (p >= r * cv2.dilate(p, disk)) for p in probs]


def hysteresis(probs, lo, hi):
    import cv2

    out = []
    for p in probs:
        n, lab = cv2.connectedComponents((p > lo).astype(np.uint8), connectivity=8)
        keep = np.zeros(n, bool)
        keep[np.unique(lab[p > hi])] = True
        keep[0] = False
        out.append(keep[lab])
    return out


def redraw(probs, t, k, a):
    import cv2
    from skimage.morphology import skeletonize

    out = []
    for p in probs:
        m = p > t
        half = cv2.distanceTransform(m.astype(np.uint8), cv2.DIST_L2, 5)
        o = np.zeros(m.shape, np.uint8)
        for y, x in zip(*np.nonzero(skeletonize(m))):
            cv2.circle(o, (int(x), int(y)), int(round(max(k * half[y, x] + a - 0.5, 0))), 1, -1)
        out.append(o.astype(bool))
    return out


RULES = {
    "threshold": (threshold, [(t,) for t in np.round(np.arange(0.2, 0.96, 0.04), 2)]),
    "ridge": (ridge, [(t, r, k) for t in (0.1, 0.2, 0.3, 0.4, 0.5) for r in (0.5, 0.6, 0.7, 0.8, 0.9) for k in (3, 5, 7)]),
    "hysteresis": (hysteresis, [(lo, hi) for lo in (0.2, 0.3, 0.4, 0.5) for hi in (0.5, 0.6, 0.7, 0.8, 0.9) if hi > lo]),
    "redraw": (redraw, [(t, k, a) for t in (0.3, 0.4, 0.5) for k in (0.0, 0.5, 0.8, 1.0) for a in (1.0, 1.5, 2.0)]),
}


def per_image_oracle(probs, trues, grid) -> float:
    """Pooled strict F1 with each image at the cut of ``grid`` that maximises its own F1."""
    best = [max((strict_f1([p > g], [t]), g) for g in grid)[1] for p, t in zip(probs, trues)]
    return strict_f1([p > g for p, g in zip(probs, best)], trues)


def main() -> None:
    import torch

    from damagemap.segment.infer import predict_strnet
    from damagemap.segment.weights import load_model

    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default="damagemap/segment/weights/strnet_crackforest.pt")
    ap.add_argument("--scale", type=float, default=1.0, help="input scale (as segment --upscale)")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    model = load_model(a.weights)
    data = {}
    for split, stems in (("val", "061-080"), ("test", "081-118")):
        pairs = load_split(stems)
        data[split] = ([predict_strnet(model, rgb, tile=4096, upscale=a.scale) for rgb, _ in pairs],
                       [t for _, t in pairs])
    print(f"weights {Path(a.weights).name}, input x{a.scale:g}\n\n"
          "| rule | parameters (chosen on val) | val strict F1 | test strict F1 |\n|---|---|---|---|")
    for name, (rule, grid) in RULES.items():
        val = [(strict_f1(rule(data["val"][0], *g), data["val"][1]), g) for g in grid]
        f1_val, g = max(val)
        f1_test = strict_f1(rule(data["test"][0], *g), data["test"][1])
        print(f"| {name} | {', '.join(f'{x:g}' for x in g)} | {f1_val:.4f} | {f1_test:.4f} |", flush=True)
    cuts = [t for (t,) in RULES["threshold"][1]]
    print(f"| oracle: each image at its own best cut | {cuts[0]:g}..{cuts[-1]:g} | "
          f"{per_image_oracle(*data['val'], cuts):.4f} | {per_image_oracle(*data['test'], cuts):.4f} |")


if __name__ == "__main__":
    main()
