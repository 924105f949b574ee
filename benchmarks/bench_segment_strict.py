"""What caps STRNet's strict F1 on CrackForest: error anatomy, 1-px shift sensitivity, input upscaling.

    .venv/bin/python benchmarks/bench_segment_strict.py [--weights W,...] [--val 061-080] [--test 081-118]
        [--scales 1,1.5,2] [--threads 1]

For each weights file (default: the shipped one) it prints three tables:

1. error anatomy at the shipped threshold (0.5 on the calibrated probabilities): strict F1, and
   which errors are *border* errors (a false positive within 1.5 px of a true pixel, a miss within
   1.5 px of a predicted one) and which are *far* (a missed or invented crack piece); the F1 that
   would remain with only the border errors (far ones removed), or only the far ones; the median
   crack width (area / skeleton length) of labels and predictions;
2. strict F1 with the prediction shifted by one pixel (how much a 1-px border placement costs);
3. inference at ``s`` x upsampled input (bicubic), probabilities area-averaged back, and the mean
   of the 1x and 1.5x maps: the threshold is chosen on the *validation* stems (training images),
   then applied to the test stems, never the other way round.

Test images are never used to choose anything here.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CF = ROOT.parent / "shared" / "data" / "crackforest"
THS = tuple(np.round(np.arange(0.2, 0.96, 0.02), 2))


def load_split(stems: str):
    from damagemap.scene import read_image, read_probability_png
    from damagemap.segment import data as D
    from damagemap.segment.infer import as_rgb

    return [(as_rgb(read_image(i)), read_probability_png(m) > 0.5)
            for i, m in D.list_pairs(CF, stems=D.parse_stems(stems))]


def predict(model, rgb: np.ndarray, scale: float) -> np.ndarray:
    import cv2

    from damagemap.segment.infer import predict_strnet

    if scale == 1:
        return predict_strnet(model, rgb, tile=4096)
    h, w = rgb.shape[:2]
    big = cv2.resize(rgb, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_CUBIC).clip(0, 1)
    return cv2.resize(predict_strnet(model, big, tile=4096), (w, h), interpolation=cv2.INTER_AREA)


def anatomy(probs, trues) -> dict:
    import cv2
    from skimage.morphology import skeletonize

    from damagemap.segment.metrics import add, counts, scores

    tot, e, wt, wp = {}, dict(fp_near=0, fp_far=0, fn_near=0, fn_far=0), [], []
    for p, t in zip(probs, trues):
        p = p >= 0.5
        tot = add(tot, counts(p, t))
        dt = cv2.distanceTransform((~t).astype(np.uint8), cv2.DIST_L2, 5)
        dp = cv2.distanceTransform((~p).astype(np.uint8), cv2.DIST_L2, 5)
        fp, fn = p & ~t, t & ~p
        e["fp_near"] += int((fp & (dt <= 1.5)).sum()); e["fp_far"] += int((fp & (dt > 1.5)).sum())
        e["fn_near"] += int((fn & (dp <= 1.5)).sum()); e["fn_far"] += int((fn & (dp > 1.5)).sum())
        for mask, out in ((t, wt), (p, wp)):
            n = skeletonize(mask).sum()
            if n:
                out.append(mask.sum() / n)
    tp = tot["tp"]
    f1 = lambda fp, fn: 2 * tp / (2 * tp + fp + fn)  # noqa: E731
    return dict(f1=scores(tot).f1, **e, only_border=f1(e["fp_near"], e["fn_near"]),
                only_far=f1(e["fp_far"], e["fn_far"]), w_true=float(np.median(wt)), w_pred=float(np.median(wp)))


def sweep(probs, trues) -> dict:
    from damagemap.segment.metrics import _near, add, counts, scores

    tot = {t: {} for t in THS}
    for p, t in zip(probs, trues):
        near = _near(t, 2.0)
        for th in THS:
            tot[th] = add(tot[th], counts(p >= th, t, near_true=near))
    return {th: scores(c) for th, c in tot.items()}


def shifted_f1(probs, trues) -> dict:
    from damagemap.segment.metrics import add, counts, scores

    out = {}
    for d in ((0, 0), (0, 1), (0, -1), (1, 0), (-1, 0)):
        tot = {}
        for p, t in zip(probs, trues):
            q = np.roll(p >= 0.5, d, axis=(0, 1))
            tot = add(tot, counts(q[2:-2, 2:-2], t[2:-2, 2:-2]))
        out[d] = scores(tot).f1
    return out


def main() -> None:
    import torch

    from damagemap.segment.infer import fuse_batchnorm
    from damagemap.segment.weights import DEFAULT_WEIGHTS, load_model

    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default=str(DEFAULT_WEIGHTS))
    ap.add_argument("--val", default="061-080")
    ap.add_argument("--test", default="081-118")
    ap.add_argument("--scales", default="1,1.5,2")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    val, test = load_split(a.val), load_split(a.test)
    scales = [float(s) for s in a.scales.split(",")]
    for w in a.weights.split(","):
        t0, c0 = time.time(), time.process_time()
        model = fuse_batchnorm(load_model(w))
        print(f"\n### {w}\n")
        maps = {name: {s: [predict(model, rgb, s) for rgb, _ in split] for s in scales}
                for name, split in (("val", val), ("test", test))}
        truth = {"val": [t for _, t in val], "test": [t for _, t in test]}
        print("| set | F1 | FP border | FP far | FN border | FN far | F1 w/o far errors | F1 w/o border errors "
              "| median width true / pred px |\n|---|---|---|---|---|---|---|---|---|")
        for name in ("val", "test"):
            r = anatomy(maps[name][1.0], truth[name])
            print(f"| {name} {getattr(a, name)} | {r['f1']:.3f} | {r['fp_near']} | {r['fp_far']} | {r['fn_near']} | "
                  f"{r['fn_far']} | {r['only_border']:.3f} | {r['only_far']:.3f} | {r['w_true']:.2f} / {r['w_pred']:.2f} |")
        print("\n| set | F1 as predicted | shifted 1 px right / left / down / up |\n|---|---|---|")
        for name in ("val", "test"):
            r = shifted_f1(maps[name][1.0], truth[name])
            print(f"| {name} | {r[(0, 0)]:.3f} | " + " / ".join(f"{r[d]:.3f}" for d in list(r)[1:]) + " |")
        print("\n| input | threshold (best F1 on val) | val F1 | val F1@2px | test F1 | test F1@2px | test P | test R |"
              "\n|---|---|---|---|---|---|---|---|")
        variants = {f"x{s:g}": s for s in scales}
        if 1.0 in scales and 1.5 in scales:
            variants["mean of x1, x1.5"] = "mean"
        for label, s in variants.items():
            get = (lambda n: [0.5 * (p + q) for p, q in zip(maps[n][1.0], maps[n][1.5])]) if s == "mean" \
                else (lambda n, s=s: maps[n][s])
            sv, st = sweep(get("val"), truth["val"]), sweep(get("test"), truth["test"])
            th = max(THS, key=lambda t: sv[t].f1)
            print(f"| {label} | {th:.2f} | {sv[th].f1:.3f} | {sv[th].f1_tol:.3f} | {st[th].f1:.3f} | {st[th].f1_tol:.3f} "
                  f"| {st[th].precision:.3f} | {st[th].recall:.3f} |")
        with open("/proc/loadavg") as f:
            load = f.read().split()[0]
        print(f"\n{time.time() - t0:.0f} s wall, {time.process_time() - c0:.0f} CPU-s, load average {load}")


if __name__ == "__main__":
    main()
