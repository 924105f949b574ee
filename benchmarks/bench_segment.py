"""Segmentation benchmark: accuracy on CrackForest's test split and unseen toy scenes, CPU speed.

    .venv/bin/python benchmarks/bench_segment.py [--weights W] [--threads 2] [--methods strnet,tta,classical]
        [--toy-seeds 100-101] [--toy-cache DIR] [--tta-toy] [--skip-speed] [--skip-accuracy]

Accuracy at threshold 0.5 (the shipped default; the best threshold is printed for reference,
never used to pick the reported row). Toy scenes are rendered with seeds the training never used.
Speed: images/s at 1280x720 (untiled, the default tile of 512 would tile it: here tile=1280) and
one tiled 2992x2000 image; peak resident memory sampled every 10 ms.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CF = ROOT.parent / "shared" / "data" / "crackforest"


class PeakRSS:
    """Peak resident set size (MiB) of this process while the block runs."""

    def __enter__(self):
        self.peak, self._stop = 0.0, False
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self):
        page = os.sysconf("SC_PAGE_SIZE")
        while not self._stop:
            with open("/proc/self/statm") as f:
                self.peak = max(self.peak, int(f.read().split()[1]) * page / 2**20)
            time.sleep(0.01)

    def __exit__(self, *exc):
        self._stop = True
        self._t.join()


def accuracy(name: str, images: list, trues: list, **kw) -> dict:
    from damagemap.segment import segment_images
    from damagemap.segment.metrics import evaluate

    t0 = time.perf_counter()
    probs = segment_images(images, **kw)
    dt = time.perf_counter() - t0
    r = evaluate(probs, trues, threshold=0.5)
    s = r["overall"]
    print(f"| {name:<28} | {len(images):3d} | {s.precision:.3f} | {s.recall:.3f} | {s.f1:.3f} | {s.miou:.3f} | "
          f"{s.precision_tol:.3f} | {s.recall_tol:.3f} | {s.f1_tol:.3f} | {r['best_threshold']:.2f} / "
          f"{r['best_threshold_tol']:.2f} | {dt:6.1f} |", flush=True)
    return r


def toy_set(seeds: list[int], tmp: Path):
    from damagemap.scene import read_probability_png
    from damagemap.synth import make_scene

    images, trues = [], []
    for seed in seeds:
        for kind in ("pier", "wall"):
            d = tmp / f"{kind}{seed}"
            if not (d / "gt.json").exists():
                make_scene(d, kind=kind, seed=seed, views=6, size=(480, 360), test_views=0)
            for p in sorted((d / "images").glob("*.png")):
                t = read_probability_png(d / "masks" / p.name) >= 0.5
                if t.sum() >= 20:  # views that show a crack
                    images.append(p)
                    trues.append(t)
    return images, trues


def speed(weights, threads: int) -> None:
    import torch

    from damagemap.segment import segment_images

    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    hd = rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    big = rng.integers(0, 255, (2000, 2992, 3), dtype=np.uint8)
    segment_images([hd], weights=weights, tile=1280)  # warm-up, model load
    n = 5
    with PeakRSS() as mem:
        t0, c0 = time.perf_counter(), time.process_time()
        segment_images([hd] * n, weights=weights, tile=1280)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    # CPU seconds per image bound what an unshared machine could do: threads / (cpu / n) images/s
    print(f"| 1280x720 untiled | {threads} | {n / dt:.2f} images/s ({dt / n:.2f} s/image; {cpu / n:.2f} CPU-s/image, "
          f"i.e. <= {threads * n / cpu:.2f} images/s on {threads} idle cores) | {mem.peak:.0f} MiB |")
    with PeakRSS() as mem:
        t0 = time.perf_counter()
        segment_images([big], weights=weights, tile=512, overlap=64, batch=4)
        dt = time.perf_counter() - t0
    print(f"| 2992x2000 tiled 512/64 | {threads} | {1 / dt:.3f} images/s ({dt:.1f} s/image) | {mem.peak:.0f} MiB |")
    with PeakRSS() as mem:
        t0 = time.perf_counter()
        segment_images([hd], method="classical")
        dt = time.perf_counter() - t0
    print(f"| 1280x720 classical | 1 | {1 / dt:.2f} images/s | {mem.peak:.0f} MiB |")


def rows(imgs, trues, a, *, tta: bool) -> None:
    if "strnet" in a.methods:
        accuracy("STRNet", imgs, trues, weights=a.weights)
    if tta:
        sub, subt = imgs[::a.tta_every], trues[::a.tta_every]
        if a.tta_every > 1:
            accuracy(f"STRNet, every {a.tta_every}th image", sub, subt, weights=a.weights)
        accuracy("STRNet + TTA (8)" + (f", every {a.tta_every}th" if a.tta_every > 1 else ""), sub, subt,
                 weights=a.weights, tta=True)
    if "classical" in a.methods:
        accuracy("classical (black-top-hat)", imgs, trues, method="classical")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--stems", default="081-118")
    ap.add_argument("--toy-seeds", default="100-101")
    ap.add_argument("--toy-cache", default=None, help="keep the rendered toy scenes here (reused when present)")
    ap.add_argument("--methods", default="strnet,tta,classical", help="rows to run: strnet, tta, classical")
    ap.add_argument("--tta-toy", action="store_true", help="also run TTA on the toy scenes (8x the time)")
    ap.add_argument("--tta-every", type=int, default=1,
                    help="TTA rows on every N-th image only (with a plain STRNet row on the same subset)")
    ap.add_argument("--sets", default="crackforest,toy", help="accuracy sets: crackforest, toy")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--skip-accuracy", action="store_true")
    a = ap.parse_args()
    import torch

    from damagemap.scene import read_probability_png
    from damagemap.segment.data import list_pairs, parse_stems

    torch.set_num_threads(a.threads)
    print(f"weights: {a.weights or 'shipped'}; torch threads {a.threads}; load average {os.getloadavg()[0]:.1f}")
    if not a.skip_accuracy:
        head = ("| method | n | P | R | F1 | mIoU | P@2px | R@2px | F1@2px | best th (F1 / F1@2px) | s |\n"
                "|---|---|---|---|---|---|---|---|---|---|---|")
        if CF.is_dir() and "crackforest" in a.sets:
            pairs = list_pairs(CF, stems=parse_stems(a.stems))
            imgs, trues = [p for p, _ in pairs], [read_probability_png(m) > 0.5 for _, m in pairs]
            print(f"\nCrackForest {a.stems} (never trained on)\n{head}")
            rows(imgs, trues, a, tta="tta" in a.methods)
        with tempfile.TemporaryDirectory() as tmp:
            if "toy" not in a.sets:
                return
            seeds = sorted(int(s) for s in parse_stems(a.toy_seeds))
            imgs, trues = toy_set(seeds, Path(a.toy_cache or tmp))
            print(f"\nToy scenes, seeds {a.toy_seeds} (pier + wall, 480x360, views showing a crack)\n{head}")
            rows(imgs, trues, a, tta="tta" in a.methods and a.tta_toy)
    if not a.skip_speed:
        print("\n| input | threads | speed | peak RSS |\n|---|---|---|---|")
        speed(a.weights, a.threads)


if __name__ == "__main__":
    main()
