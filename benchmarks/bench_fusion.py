"""Benchmark fusion.vote (and points_from_depth): point-views per second and peak memory.

A 6 m x 3 m wall (plane z = 0) seen by V cameras of 480x360 px on an arc 3 m away; N points
uniformly on the wall with normals +z; exact depth maps and a random probability mask per view.
Prints one table row per N. Peak memory: tracemalloc (numpy allocations made during the call)
and the process's max RSS.

    nice -n 10 .venv/bin/python benchmarks/bench_fusion.py --points 1000000 4000000 --views 35
"""

from __future__ import annotations

import os

# One BLAS thread, as in the tests: a (N, 3) @ (3, 3) product gains nothing from threads, and on a
# shared 2-core machine OpenBLAS's spinning threads made it 10x slower here.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402

from damagemap.cameras import Camera, look_at  # noqa: E402
from damagemap.fusion import ViewSet, points_from_depth, vote  # noqa: E402


def wall_views(n_views: int, width: int = 480, height: int = 360, seed: int = 0) -> ViewSet:
    rng = np.random.default_rng(seed)
    f = 0.9 * width
    cams, probs, depths = [], [], []
    for k in range(n_views):
        a = math.radians(-50 + 100 * k / max(n_views - 1, 1))
        eye = np.array([3.0 * math.sin(a), 0.3 * math.sin(3 * a), 3.0 * math.cos(a)])
        target = np.array([0.8 * math.sin(a), 0.0, 0.0])
        cam = Camera(width, height, f, f, width / 2, height / 2, look_at(eye, target, (0.0, 1.0, 0.0)))
        o, d = cam.rays(cam.pixel_centers())
        depth = -o[..., 2] / d[..., 2]
        hit = o + depth[..., None] * d
        inside = (np.abs(hit[..., 0]) < 3.0) & (np.abs(hit[..., 1]) < 1.5) & (depth > 0)
        cams.append(cam)
        depths.append(np.where(inside, depth, np.nan).astype(np.float32))
        probs.append(rng.random((height, width), dtype=np.float32))
    return ViewSet(cams, probs, depths, None, [f"v{k}" for k in range(n_views)])


def measure(fn):
    tracemalloc.start()
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return out, dt, peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, nargs="+", default=[1_000_000, 4_000_000])
    ap.add_argument("--views", type=int, default=35)
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--cloud", action="store_true", help="also time points_from_depth (stride 1)")
    args = ap.parse_args()
    views = wall_views(args.views)
    kw = {} if args.chunk is None else {"chunk": args.chunk}
    print(f"{'points':>10} {'views':>5} {'time_s':>8} {'Mpv/s':>7} {'seen/pt':>7} {'peak_MB':>8} {'maxrss_MB':>9}")
    for n in args.points:
        rng = np.random.default_rng(1)
        pts = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-1.5, 1.5, n), np.zeros(n)])
        nrm = np.tile(np.float32([0, 0, 1]), (n, 1))
        res, dt, peak = measure(lambda: vote(pts, nrm, views, **kw))
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"{n:>10} {len(views):>5} {dt:>8.2f} {n * len(views) / dt / 1e6:>7.2f} {res.views.mean():>7.1f} "
              f"{peak / 2**20:>8.0f} {rss:>9.0f}", flush=True)
    if args.cloud:
        cloud, dt, peak = measure(lambda: points_from_depth(views))
        print(f"points_from_depth: {len(cloud)} points from {len(views)} views in {dt:.2f} s, "
              f"spacing {cloud.spacing_m * 1000:.2f} mm, peak {peak / 2**20:.0f} MB")


if __name__ == "__main__":
    main()
