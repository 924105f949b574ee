"""Wide cracks: segmentation accuracy when the cracks are several times wider in pixels than in training.

    .venv/bin/python benchmarks/bench_segment_scale.py [--weights A.pt,B.pt] [--zooms 1,2,3,4]
        [--classical] [--toy-cache DIR] [--sets crackforest,toywide] [--threads 2] [--upscale S]

Public crack datasets differ from CrackForest mostly in scale: CrackForest's cracks are ~3 px wide
at 480x320, close-up photos (and other datasets) show cracks 5-30 px wide. Two stand-ins, both
never trained on:

* ``crackforest``: the test split 081-118 resized xZ (image bicubic, label bilinear >= 0.5), scored
  at the resized grid. Z = 3 turns the ~3 px cracks into ~9 px ones; the hand-drawn borders scale
  with them, so strict F1 is comparable across Z and the 2-px tolerance gets stricter as Z grows.
* ``toywide``: toy piers and walls (seeds 100-101, 4 views each) rendered at 1440x1080 with 6-18 mm
  cracks on a 1 mm texture: true masks 10-15 px wide, exact labels.

Every row is at each file's own 0.5 cut (no threshold is chosen on these images). The width
column is area / skeleton length over the whole set (true / predicted), px. ``--upscale S`` runs
STRNet as ``segment --upscale S`` (0.5 halves the image first: wider cracks than the net saw).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_segment_strict import load_split  # noqa: E402

TOY_WIDE = dict(size=(1440, 1080), crack_width_mm=(6.0, 18.0), gsd_m=0.001, views=4, test_views=0)


def zoomed(pairs, z: float):
    """CrackForest pairs resized ``z`` x: (images, labels)."""
    import cv2

    imgs, labs = [], []
    for rgb, lab in pairs:
        size = (int(round(rgb.shape[1] * z)), int(round(rgb.shape[0] * z)))
        imgs.append(rgb if z == 1 else cv2.resize(rgb, size, interpolation=cv2.INTER_CUBIC if z > 1 else cv2.INTER_AREA))
        labs.append(lab if z == 1 else cv2.resize(lab.astype(np.float32), size, interpolation=cv2.INTER_LINEAR) >= 0.5)
    return imgs, labs


def toy_wide(cache: Path, seeds=(100, 101)):
    """Close-up toy views with wide cracks: (images, labels), views showing >= 200 crack pixels."""
    from damagemap.scene import read_image, read_probability_png
    from damagemap.synth import make_scene

    imgs, labs = [], []
    for seed in seeds:
        for kind in ("pier", "wall"):
            d = cache / f"{kind}{seed}-wide"
            if not (d / "gt.json").exists():
                make_scene(d, kind=kind, seed=seed, **TOY_WIDE)
            for p in sorted((d / "images").glob("*.png")):
                t = read_probability_png(d / "masks" / p.name) >= 0.5
                if t.sum() >= 200:
                    imgs.append(read_image(p))
                    labs.append(t)
    return imgs, labs


def width(masks) -> float:
    from skimage.morphology import skeletonize

    area = sum(int(m.sum()) for m in masks)
    length = sum(int(skeletonize(m).sum()) for m in masks)
    return area / max(length, 1)


def row(set_name: str, zoom: float, name: str, probs, labs, dt: float) -> None:
    from damagemap.segment.metrics import evaluate

    s = evaluate(probs, labs, threshold=0.5)["overall"]
    print(f"| {set_name} | x{zoom:g} | {name} | {s.precision:.3f} | {s.recall:.3f} | {s.f1:.3f} | "
          f"{s.precision_tol:.3f} | {s.recall_tol:.3f} | {s.f1_tol:.3f} | {width(labs):.1f} / "
          f"{width([p >= 0.5 for p in probs]):.1f} | {dt:.0f} |", flush=True)


def main() -> None:
    import torch

    from damagemap.segment import segment_images

    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default="damagemap/segment/weights/strnet.pt", help="comma-separated weight files")
    ap.add_argument("--zooms", default="1,2,3,4")
    ap.add_argument("--sets", default="crackforest,toywide")
    ap.add_argument("--classical", action="store_true", help="also the black-top-hat baseline")
    ap.add_argument("--toy-cache", default=None, help="keep the rendered close-up toy views here")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--upscale", type=float, default=1.0, help="STRNet rows as `segment --upscale S`")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    tag = f" --upscale {a.upscale:g}" if a.upscale != 1 else ""
    methods = [(Path(w).stem + tag, dict(weights=w, upscale=a.upscale)) for w in a.weights.split(",")]
    if a.classical:
        methods.append(("classical", dict(method="classical")))
    print("| set | zoom | method | P | R | F1 | P@2px | R@2px | F1@2px | width true / pred px | s |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|")
    sets = []
    if "crackforest" in a.sets:
        pairs = load_split("081-118")
        sets += [("CrackForest test", float(z), lambda z=float(z): zoomed(pairs, z)) for z in a.zooms.split(",")]
    if "toywide" in a.sets:
        with tempfile.TemporaryDirectory() as tmp:
            cache = Path(a.toy_cache or tmp)
            data = toy_wide(cache)
        sets.append(("toy close-up 1440x1080", 1.0, lambda data=data: data))
    for set_name, zoom, load in sets:
        imgs, labs = load()
        for name, kw in methods:
            t0 = time.perf_counter()
            probs = segment_images(imgs, tile=1024, **kw)
            row(set_name, zoom, name, probs, labs, time.perf_counter() - t0)


if __name__ == "__main__":
    main()
