"""Segmentation benchmark: accuracy on CrackForest's test split and unseen toy scenes, CPU speed.

    .venv/bin/python benchmarks/bench_segment.py [--weights W] [--threads 2] [--methods strnet,tta,classical]
        [--toy-seeds 100-101] [--toy-cache DIR] [--toy-small] [--tta-toy] [--skip-speed] [--skip-accuracy]
        [--speed-weights OLD.pt,NEW.pt] [--speed-threads 1,2]

Accuracy at threshold 0.5 (the shipped default; the best threshold is printed for reference,
never used to pick the reported row). Toy scenes are rendered with seeds the training never used.
Speed: images/s at 1280x720, untiled (tile=1280) and at the default tile of 512, and one tiled
2992x2000 image; peak resident memory sampled every 10 ms.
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


def toy_set(seeds: list[int], tmp: Path, *, size=(480, 360), kinds=("pier", "wall"), views: int = 6,
            min_crack_px: int = 20):
    """Toy views and their true masks (coverage >= 0.5); views with < ``min_crack_px`` crack pixels
    are left out (``min_crack_px=0`` keeps every view: edges without cracks count as negatives)."""
    from damagemap.scene import read_probability_png
    from damagemap.synth import make_scene

    images, trues = [], []
    for seed in seeds:
        for kind in kinds:
            d = tmp / (f"{kind}{seed}" if tuple(size) == (480, 360) else f"{kind}{seed}-{size[0]}x{size[1]}")
            if not (d / "gt.json").exists():
                make_scene(d, kind=kind, seed=seed, views=views, size=tuple(size), test_views=0)
            for p in sorted((d / "images").glob("*.png")):
                t = read_probability_png(d / "masks" / p.name) >= 0.5
                if t.sum() >= min_crack_px:  # views that show a crack
                    images.append(p)
                    trues.append(t)
    return images, trues


def speed(weights, threads: int, *, label: str = "", tiled: bool = True, classical: bool = True,
          workers: int = 1, upscale="auto") -> None:
    import torch

    from damagemap.segment import segment_images

    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    hd = rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    big = rng.integers(0, 255, (2000, 2992, 3), dtype=np.uint8)
    segment_images([hd], weights=weights, upscale=upscale, tile=1280)  # warm-up, model load
    n = 5
    with PeakRSS() as mem:
        t0, c0 = time.perf_counter(), time.process_time()
        segment_images([hd] * n, weights=weights, upscale=upscale, tile=1280)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    # CPU seconds per image bound what an unshared machine could do: threads / (cpu / n) images/s
    print(f"| {label}1280x720 untiled | {threads} | {n / dt:.2f} images/s ({dt / n:.3f} s/image; {cpu / n:.3f} CPU-s/image, "
          f"i.e. <= {threads * n / cpu:.2f} images/s on {threads} idle cores) | {mem.peak:.0f} MiB | "
          f"{os.getloadavg()[0]:.1f} |", flush=True)
    with PeakRSS() as mem:  # what `damagemap segment` does by default: tile 512 (2 x 3 windows of 400 x 480)
        t0, c0 = time.perf_counter(), time.process_time()
        segment_images([hd] * n, weights=weights, upscale=upscale)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"| {label}1280x720 default tile (512) | {threads} | {n / dt:.2f} images/s ({dt / n:.3f} s/image; "
          f"{cpu / n:.3f} CPU-s/image) | {mem.peak:.0f} MiB | {os.getloadavg()[0]:.1f} |", flush=True)
    if threads == 1 and workers > 1:  # the same images, one per core
        with PeakRSS() as mem:
            t0, c0 = time.perf_counter(), time.process_time()
            segment_images([hd] * (2 * n), weights=weights, upscale=upscale, tile=1280, workers=workers)
            dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"| {label}1280x720 untiled, {workers} workers | 1 each | {2 * n / dt:.2f} images/s ({dt / (2 * n):.3f} s/image; "
              f"{cpu / (2 * n):.3f} CPU-s/image) | {mem.peak:.0f} MiB | {os.getloadavg()[0]:.1f} |", flush=True)
    if tiled:
        with PeakRSS() as mem:
            t0, c0 = time.perf_counter(), time.process_time()
            segment_images([big], weights=weights, upscale=upscale, tile=512, overlap=64, batch=4)
            dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"| {label}2992x2000 tiled 512/64 | {threads} | {1 / dt:.3f} images/s ({dt:.2f} s/image; {cpu:.2f} CPU-s) | "
              f"{mem.peak:.0f} MiB | {os.getloadavg()[0]:.1f} |", flush=True)
    if classical:
        with PeakRSS() as mem:
            t0 = time.perf_counter()
            segment_images([hd], method="classical")
            dt = time.perf_counter() - t0
        print(f"| 1280x720 classical | 1 | {1 / dt:.2f} images/s | {mem.peak:.0f} MiB | {os.getloadavg()[0]:.1f} |")


def ablation(rounds: int = 5) -> None:
    """CPU-s per 1280x720 image (1 thread, BatchNorm folded, min of interleaved rounds) of the
    shipped STRNet, the first session's, and the shipped one with each speed departure undone."""
    import torch

    import damagemap.segment.model as M
    from damagemap.segment.infer import fuse_batchnorm
    from damagemap.segment.legacy import STRNetV1

    torch.set_num_threads(1)
    base = M.ENCODER_TABLE
    wide = tuple((c, {48: 108, 72: 132}.get(e, e) if i in (1, 2) else e, k, s, a) for i, (c, e, k, s, a) in enumerate(base))
    swish = tuple((c, e, k, s, "swish" if a == "hswish" else a) for c, e, k, s, a in base)

    def build(table, pool2=16):
        M.ENCODER_TABLE = table
        try:
            m = M.STRNet()
        finally:
            M.ENCODER_TABLE = base
        m.att2.pool = pool2
        return fuse_batchnorm(m.eval()).to(memory_format=torch.channels_last)

    variants = {"first session's STRNet (full-resolution stem and head)": fuse_batchnorm(STRNetV1().eval()),
                "octave-shifted STRNet (shipped)": build(base),
                "+ widths 108/132 for modules 2-3": build(wide),
                "+ learnable Swish in modules 4-9 (1/8)": build(swish),
                "+ attention-2 K/V pooled 8x, not 16x": build(base, 8)}
    x = torch.rand(1, 3, 720, 1280).contiguous(memory_format=torch.channels_last)
    best = {k: float("inf") for k in variants}
    with torch.inference_mode():
        for m in variants.values():
            m.to(memory_format=torch.channels_last)(x)
        for r in range(rounds):
            for k, m in variants.items():
                if k.startswith("first") and r >= 2:  # 10x slower: two rounds suffice
                    continue
                c0 = time.process_time()
                m(x)
                best[k] = min(best[k], time.process_time() - c0)
    print(f"\nAblation (1 thread, load average {os.getloadavg()[0]:.1f})\n| variant | CPU-s per 1280x720 image |\n|---|---|")
    for k in variants:
        print(f"| {k} | {best[k]:.3f} |")


def rows(imgs, trues, a, *, tta: bool) -> None:
    from damagemap.segment.scale import parse_upscale

    if "strnet" in a.methods:
        accuracy("STRNet", imgs, trues, weights=a.weights)
    for m in (m for m in a.methods.split(",") if m.startswith("up")):  # e.g. up1.5: --upscale 1.5
        u = parse_upscale(m[2:])
        accuracy(f"STRNet, input {u if isinstance(u, str) else f'x{u:g}'}", imgs, trues, weights=a.weights, upscale=u)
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
    ap.add_argument("--methods", default="strnet,tta,classical", help="rows to run: strnet (default: --upscale auto), tta, classical, upS (input upscaled S x, e.g. up1.5, up1; upauto)")
    ap.add_argument("--tta-toy", action="store_true", help="also run TTA on the toy scenes (8x the time)")
    ap.add_argument("--tta-every", type=int, default=1,
                    help="TTA rows on every N-th image only (with a plain STRNet row on the same subset)")
    ap.add_argument("--sets", default="crackforest,toy", help="accuracy sets: crackforest, toy")
    ap.add_argument("--toy-small", action="store_true",
                    help="also the 320x240 toy piers (6 views each, all views: structure edges, ground line)")
    ap.add_argument("--speed-weights", default=None,
                    help="comma-separated weight files timed one after the other in this run (before/after)")
    ap.add_argument("--speed-threads", default=None, help="comma-separated thread counts for the speed rows")
    ap.add_argument("--ablation", action="store_true", help="only the CPU cost of each speed departure")
    ap.add_argument("--workers", type=int, default=1, help="also time N images at once, one thread each")
    ap.add_argument("--no-tiled", action="store_true", help="skip the tiled 2992x2000 speed rows")
    ap.add_argument("--speed-upscale", default="auto", help="comma-separated --upscale values for the speed rows (e.g. 1,auto)")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--skip-accuracy", action="store_true")
    a = ap.parse_args()
    if a.ablation:
        return ablation()
    import torch

    from damagemap.scene import read_probability_png
    from damagemap.segment.data import list_pairs, parse_stems
    from damagemap.segment.scale import parse_upscale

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
            if a.toy_small:
                imgs, trues = toy_set(seeds, Path(a.toy_cache or tmp), size=(320, 240), kinds=("pier",),
                                      min_crack_px=0)
                print(f"\nToy piers, seeds {a.toy_seeds}, 320x240, all 6 views each (edges, ground line)\n{head}")
                rows(imgs, trues, a, tta="tta" in a.methods and a.tta_toy)
    if not a.skip_speed:
        print("\n| input | threads | speed | peak RSS | load |\n|---|---|---|---|---|")
        threads = [int(t) for t in a.speed_threads.split(",")] if a.speed_threads else [a.threads]
        weights = a.speed_weights.split(",") if a.speed_weights else [a.weights]
        ups = [parse_upscale(u) for u in a.speed_upscale.split(",")]
        for i, w in enumerate(weights):
            for k, t in enumerate(threads):
                for j, u in enumerate(ups):
                    label = (f"{Path(w).name}: " if len(weights) > 1 else "") + (f"upscale {u}: " if len(ups) > 1 else "")
                    last = i == len(weights) - 1 and k == len(threads) - 1 and j == len(ups) - 1
                    speed(w, t, label=label, classical=last, workers=a.workers, tiled=not a.no_tiled, upscale=u)


if __name__ == "__main__":
    main()
