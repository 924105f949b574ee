"""Photometric shifts: how much the segmentation loses when images look unlike the training set.

    .venv/bin/python benchmarks/bench_segment_shift.py [--stems 081-118] [--weights W.pt] [--threads 2]

An unseen public dataset differs from CrackForest in scale (bench_segment_scale.py) and in how
the photos look. Each image of the CrackForest test split (never trained on) is altered one way at
a time and predicted with the default options; every row is at the file's own 0.5 cut:

* jpeg q=30 / q=10: strong compression (blocking, ringing);
* gamma 0.5 / 2.0: brighter / darker mid-tones; contrast x0.5 about the mean;
* dim x0.4: an under-exposed photo (every value x0.4);
* blur sigma 1.5 px: defocus or motion; noise sigma 0.05: a high-ISO sensor;
* grey: colour dropped (the grey value in all three channels);
* uneven light: a left-to-right gain ramp 0.4 -> 1.3.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_segment_strict import load_split  # noqa: E402


def _jpeg(rgb: np.ndarray, q: int) -> np.ndarray:
    import cv2

    ok, buf = cv2.imencode(".jpg", (rgb * 255).round().astype(np.uint8)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, q])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32) / 255


def _blur(rgb: np.ndarray, sigma: float) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(rgb, (0, 0), sigma)


def _ramp(rgb: np.ndarray) -> np.ndarray:
    gain = np.linspace(0.4, 1.3, rgb.shape[1], dtype=np.float32)
    return np.clip(rgb * gain[None, :, None], 0, 1)


SHIFTS = {
    "none": lambda x, r: x,
    "jpeg q=30": lambda x, r: _jpeg(x, 30),
    "jpeg q=10": lambda x, r: _jpeg(x, 10),
    "gamma 0.5": lambda x, r: x ** 0.5,
    "gamma 2.0": lambda x, r: x ** 2.0,
    "contrast x0.5": lambda x, r: np.clip((x - x.mean()) * 0.5 + x.mean(), 0, 1),
    "dim x0.4": lambda x, r: x * 0.4,
    "blur sigma 1.5": lambda x, r: _blur(x, 1.5),
    "noise sigma 0.05": lambda x, r: np.clip(x + r.normal(0, 0.05, x.shape).astype(np.float32), 0, 1),
    "grey": lambda x, r: np.repeat(x.mean(axis=2, keepdims=True), 3, axis=2),
    "uneven light": lambda x, r: _ramp(x),
}


def main() -> None:
    import torch

    from damagemap.segment import segment_images
    from damagemap.segment.metrics import evaluate

    ap = argparse.ArgumentParser()
    ap.add_argument("--stems", default="081-118")
    ap.add_argument("--weights", default=None)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    pairs = load_split(a.stems)
    print("| shift | P | R | F1 | P@2px | R@2px | F1@2px | best threshold (F1@2px) | s |\n|---|---|---|---|---|---|---|---|---|")
    for name, fn in SHIFTS.items():
        rng = np.random.default_rng(0)
        imgs = [np.asarray(fn(rgb, rng), np.float32) for rgb, _ in pairs]
        t0 = time.perf_counter()
        probs = segment_images(imgs, weights=a.weights)
        dt = time.perf_counter() - t0
        r = evaluate(probs, [lab for _, lab in pairs], threshold=0.5)
        s = r["overall"]
        print(f"| {name} | {s.precision:.3f} | {s.recall:.3f} | {s.f1:.3f} | {s.precision_tol:.3f} | "
              f"{s.recall_tol:.3f} | {s.f1_tol:.3f} | {r['best_threshold_tol']:.2f} ({r['best_f1_tol']:.3f}) | {dt:.0f} |",
              flush=True)


if __name__ == "__main__":
    main()
