"""Benchmark fusion.vote (and points_from_depth): point-views per second and peak memory.

Scenes: ``wall`` a 6 m x 3 m wall (plane z = 0) seen by V cameras of 480x360 px on an arc 3 m away
(each view sees about half of it); ``long`` a 60 m x 3 m wall with the V cameras spread along it
3 m away (each view sees ~1/10 of it: what a bridge survey looks like). N points uniformly on the
wall with normals +z; exact depth maps and a random probability mask per view. Each N is voted
with the default fast path (Morton order + chunk x view culling) and with ``cull=False`` in the
same run. Mpv/s = N x V / time (point-views offered per second). Peak memory: tracemalloc (numpy
allocations made during the call) and the process's max RSS. ``--repeat k``: best of k runs.

    nice -n 10 .venv/bin/python benchmarks/bench_fusion.py --scene wall --points 1000000 4000000
"""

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


def wall_views(n_views: int, *, scene: str = "wall", width: int = 480, height: int = 360, seed: int = 0):
    """(ViewSet, half_length_m) of a wall z = 0, |y| < 1.5 m (see the module docstring)."""
    rng = np.random.default_rng(seed)
    f = 0.9 * width
    half = 3.0 if scene == "wall" else 30.0
    cams, probs, depths = [], [], []
    for k in range(n_views):
        s = -1 + 2 * k / max(n_views - 1, 1)
        if scene == "wall":
            a = math.radians(50 * s)
            eye = np.array([3.0 * math.sin(a), 0.3 * math.sin(3 * a), 3.0 * math.cos(a)])
            target = np.array([0.8 * math.sin(a), 0.0, 0.0])
        elif scene == "long":
            eye = np.array([0.95 * half * s, 0.3 * math.sin(7 * k), 3.0])
            target = eye * [1, 1, 0] + [0.5 * math.sin(k), 0.0, 0.0]
        else:
            raise ValueError(f"unknown scene {scene!r}")
        cam = Camera(width, height, f, f, width / 2, height / 2, look_at(eye, target, (0.0, 1.0, 0.0)))
        o, d = cam.rays(cam.pixel_centers())
        depth = -o[..., 2] / d[..., 2]
        hit = o + depth[..., None] * d
        inside = (np.abs(hit[..., 0]) < half) & (np.abs(hit[..., 1]) < 1.5) & (depth > 0)
        cams.append(cam)
        depths.append(np.where(inside, depth, np.nan).astype(np.float32))
        probs.append(rng.random((height, width), dtype=np.float32))
    return ViewSet(cams, probs, depths, None, [f"v{k}" for k in range(n_views)]), half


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
    ap.add_argument("--scene", choices=["wall", "long"], default="wall")
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--no-reference", action="store_true", help="skip the cull=False run")
    ap.add_argument("--repeat", type=int, default=1, help="best time of this many runs per mode")
    ap.add_argument("--cloud", action="store_true", help="also time points_from_depth (stride 1)")
    args = ap.parse_args()
    views, half = wall_views(args.views, scene=args.scene)
    kw = {} if args.chunk is None else {"chunk": args.chunk}
    print(f"scene {args.scene}, {len(views)} views of 480x360, chunk {kw.get('chunk', 'default')}")
    print(f"{'points':>10} {'mode':>8} {'time_s':>8} {'Mpv/s':>7} {'seen/pt':>7} {'peak_MB':>8} {'maxrss_MB':>9}")
    for n in args.points:
        rng = np.random.default_rng(1)
        pts = np.column_stack([rng.uniform(-half, half, n), rng.uniform(-1.5, 1.5, n), np.zeros(n)])
        nrm = np.tile(np.float32([0, 0, 1]), (n, 1))
        modes = [("fast", True)] + ([] if args.no_reference else [("no-cull", False)])
        results = {}
        best: dict[str, float] = {}
        for _ in range(args.repeat - 1):  # alternate the modes; report the best time of each
            for mode, cull in modes:
                best[mode] = min(best.get(mode, math.inf), measure(lambda: vote(pts, nrm, views, cull=cull, **kw))[1])
        for mode, cull in modes:
            res, dt, peak = measure(lambda: vote(pts, nrm, views, cull=cull, **kw))
            dt = min(dt, best.get(mode, math.inf))
            results[mode] = (res, dt)
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            print(f"{n:>10} {mode:>8} {dt:>8.2f} {n * len(views) / dt / 1e6:>7.2f} {res.views.mean():>7.1f} "
                  f"{peak / 2**20:>8.0f} {rss:>9.0f}", flush=True)
        if len(results) == 2:
            (a, ta), (b, tb) = results["fast"], results["no-cull"]
            same = np.array_equal(a.views, b.views) and np.allclose(a.prob, b.prob, atol=1e-6)
            print(f"{'':>10} speed-up of the fast path: {tb / ta:.2f}x, identical result: {same}")
    if args.cloud:
        cloud, dt, peak = measure(lambda: points_from_depth(views))
        print(f"points_from_depth: {len(cloud)} points from {len(views)} views in {dt:.2f} s, "
              f"spacing {cloud.spacing_m * 1000:.2f} mm, peak {peak / 2**20:.0f} MB")


if __name__ == "__main__":
    main()
