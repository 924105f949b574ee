"""Compare STRNet weight files on CrackForest's validation stems (strict and 2-px metrics, widths).

    .venv/bin/python benchmarks/bench_segment_val.py --weights A.pt,B.pt [--stems 061-080] [--scales 1,1.5]

One row per (weights, input scale): precision, recall, strict F1 and 2-px F1 at each file's own
calibrated cut (0.5 on its probabilities; at x1.5 the file's ``upscale_bias`` when it has one),
the median crack width (area / skeleton length) of labels and predictions, the error anatomy
(border vs far errors, see bench_segment_strict.py), and the best strict F1 over thresholds on
these very stems (reference only). Meant for choosing between candidates on *validation* stems:
pass the test stems only once, at the end, for the chosen file.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_segment_strict import THS, anatomy, load_split, sweep  # noqa: E402


def predict(model, rgb, scale: float):
    from damagemap.segment.infer import predict_strnet

    return predict_strnet(model, rgb, tile=4096, upscale=scale)


def main() -> None:
    import torch

    from damagemap.segment.infer import fuse_batchnorm
    from damagemap.segment.metrics import add, counts, scores, _near
    from damagemap.segment.weights import load_model

    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", required=True, help="comma-separated weight files")
    ap.add_argument("--stems", default="061-080")
    ap.add_argument("--scales", default="1")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    split = load_split(a.stems)
    trues = [t for _, t in split]
    print(f"CrackForest stems {a.stems} ({len(split)} images)\n")
    print("| weights | input | P | R | F1 | F1@2px | width true / pred px | FP border / far | FN border / far "
          "| best F1 (th) | CPU-s |\n|---|---|---|---|---|---|---|---|---|---|---|")
    for w in a.weights.split(","):
        model = fuse_batchnorm(load_model(w))
        for s in (float(v) for v in a.scales.split(",")):
            c0 = time.process_time()
            probs = [predict(model, rgb, s) for rgb, _ in split]
            cpu = time.process_time() - c0
            tot = {}
            for p, t in zip(probs, trues):
                tot = add(tot, counts(p >= 0.5, t, near_true=_near(t, 2.0)))
            sc, an, sw = scores(tot), anatomy(probs, trues), sweep(probs, trues)
            th = max(THS, key=lambda t: sw[t].f1)
            print(f"| {Path(w).name} | x{s:g} | {sc.precision:.3f} | {sc.recall:.3f} | {sc.f1:.3f} | {sc.f1_tol:.3f} | "
                  f"{an['w_true']:.2f} / {an['w_pred']:.2f} | {an['fp_near']} / {an['fp_far']} | "
                  f"{an['fn_near']} / {an['fn_far']} | {sw[th].f1:.3f} ({th:.2f}) | {cpu:.0f} |", flush=True)
    print(f"\nload average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
