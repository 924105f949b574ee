"""Benchmark fusion.vote (and points_from_depth): point-views per second and peak memory.

Scenes: ``wall`` a 6 m x 3 m wall (plane z = 0) seen by V cameras of 480x360 px on an arc 3 m away
(each view sees about half of it); ``long`` a 60 m x 3 m wall with the V cameras spread along it
3 m away (each view sees ~1/10 of it: what a bridge survey looks like). N points uniformly on the
wall with normals +z; exact depth maps and a random probability mask per view. Each N is voted
with the default fast path (Morton order + chunk x view culling) and with ``cull=False`` in the
same run. Mpv/cpu_s = N x V / CPU seconds (point-views offered per CPU second; on the shared
2-core machine wall time is several times CPU time). Peak memory: tracemalloc (numpy
allocations made during the call) and the process's max RSS. ``--repeat k``: best of k runs.

    nice -n 10 .venv/bin/python benchmarks/bench_fusion.py --scene wall --points 1000000 4000000
    nice -n 10 .venv/bin/python benchmarks/bench_fusion.py --synth      # accuracy on toy scenes
"""

import os
import sys

# One BLAS thread, as in the tests: a (N, 3) @ (3, 3) product gains nothing from threads, and on a
# shared 2-core machine OpenBLAS's spinning threads made it 10x slower here.
if "--blas" not in sys.argv:
    for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402

from damagemap.cameras import Camera, look_at  # noqa: E402
from damagemap.fusion import ViewSet, points_from_depth, vote, vote_per_view  # noqa: E402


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


def synth_accuracy(kind: str, views: int, size: tuple[int, int], gsd_m: float,
                   widths_mm: tuple[float, float] = (6.0, 12.0)) -> None:
    """Vote the TRUE masks/depth of a damagemap.synth scene on its gt crack polylines (vertices
    whose width is >= half the crack's max) and 20 mm beside them on the same face; then fuse the
    cloud (stride 2) and score its crack points (prob > 0.5) against the polylines."""
    import json
    import tempfile
    from pathlib import Path

    from scipy.spatial import cKDTree

    from damagemap.fusion import load_views
    from damagemap.scene import load_scene
    from damagemap.synth import make_scene

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        root = make_scene(Path(tmp) / kind, kind=kind, seed=0, views=views, size=size, test_views=2, gsd_m=gsd_m,
                          crack_width_mm=widths_mm)
        t_make = time.perf_counter() - t0
        gt = json.loads((root / "gt.json").read_text())
        vs = load_views(load_scene(root), with_colors=False)
    lo, hi = (np.array(b) for b in gt["bounds"])
    on, n_on, beside, n_beside, on_w = [], [], [], [], []
    for crack in gt["cracks"]:
        line, widths = np.array(crack["polyline"]), np.array(crack["widths_m"])
        n = np.zeros_like(line)
        for axis in (0, 1):
            n[np.isclose(line[:, axis], hi[axis], atol=1e-6), axis] = 1.0
            n[np.isclose(line[:, axis], lo[axis], atol=1e-6), axis] = -1.0
        side = np.cross(n, np.gradient(line, axis=0))
        side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-12)
        good = (widths >= 0.5 * widths.max()) & (np.abs(n).sum(1) == 1)
        on.append(line[good])
        n_on.append(n[good])
        on_w.append(widths[good])
        for sgn in (-1, 1):
            beside.append(line[good] + sgn * 0.02 * side[good])
            n_beside.append(n[good])
    lines = np.concatenate([np.array(c["polyline"]) for c in gt["cracks"]])
    tree = cKDTree(lines)
    on, n_on, beside, n_beside, on_w = (np.concatenate(a) for a in (on, n_on, beside, n_beside, on_w))
    keep = (tree.query(beside)[0] > 0.015) & np.all((beside >= lo - 1e-9) & (beside <= hi + 1e-9), axis=1)
    beside, n_beside = beside[keep], n_beside[keep]
    a, b = vote(on, n_on, vs), vote(beside, n_beside, vs)
    sa, sb = a.views > 0, b.views > 0
    _, weights = vote_per_view(on, n_on, vs)
    apparent = on_w * weights.max(axis=0)  # weight = cos / GSD: px per metre, worst-case foreshortening
    bins = [(0.0, 0.6), (0.6, 0.8), (0.8, 1.0), (1.0, 1.5), (1.5, np.inf)]
    by_px = ", ".join(f"{lo:g}-{hi:g} px: {np.mean(a.prob[m] > 0.5):.2f} (n={m.sum()})"
                      for lo, hi in bins if (m := sa & (apparent >= lo) & (apparent < hi)).any())
    t0 = time.perf_counter()
    cloud = points_from_depth(vs, stride=2)
    res = vote(cloud.points, cloud.normals, vs)
    t_fuse = time.perf_counter() - t0
    dist = tree.query(cloud.points)[0]
    crack = res.prob > 0.5
    half = max(c["max_width_m"] for c in gt["cracks"]) / 2
    print(f"{kind}: {views} views {size[0]}x{size[1]}, {gsd_m * 1000:.0f} mm/px, {len(gt['cracks'])} cracks "
          f"{widths_mm[0]:g}-{widths_mm[1]:g} mm wide "
          f"(rendered in {t_make:.1f} s)")
    print(f"  on polylines: {sa.sum()} of {len(on)} seen, prob > 0.5 for {np.mean(a.prob[sa] > 0.5):.3f}, "
          f"median prob {np.median(a.prob[sa]):.3f}, median views {np.median(a.views[sa]):.0f}")
    print(f"  prob > 0.5 by the crack's width in its best view: {by_px}")
    print(f"  20 mm beside: {sb.sum()} of {len(beside)} seen, prob < 0.05 for {np.mean(b.prob[sb] < 0.05):.3f}, "
          f"max prob {b.prob[sb].max():.3f}")
    print(f"  fused cloud (stride 2): {len(cloud)} points, spacing {cloud.spacing_m * 1000:.2f} mm, "
          f"{crack.sum()} crack points, {np.mean(dist[crack] < half + cloud.spacing_m):.3f} of them within "
          f"half the widest crack + one spacing of a polyline; points > 30 mm from any crack with prob < 0.05: "
          f"{np.mean(res.prob[dist > 0.03] < 0.05):.4f}; views 0: {np.mean(res.views == 0):.3f} "
          f"(fused + voted in {t_fuse:.1f} s)")


def blas_threads() -> None:
    """The projection's (n, 3) @ (3, 3) product with BLAS's default threads and with one thread.
    Run without the single-thread environment this script sets for itself."""
    from threadpoolctl import threadpool_info

    from damagemap.fusion.voting import single_blas_thread

    p, m = np.random.default_rng(0).random((250_000, 3)), np.random.default_rng(1).random((4, 4))

    def times_ms() -> np.ndarray:
        times = []
        for _ in range(20):
            t0 = time.perf_counter()
            p @ m[:3, :3].T
            times.append(time.perf_counter() - t0)
        return 1000 * np.array(times)

    threads = [i.get("num_threads") for i in threadpool_info() if i.get("user_api") == "blas"]
    for label, ctx in ((f"BLAS threads {threads}", None), ("one BLAS thread", single_blas_thread)):
        if ctx is None:
            t = times_ms()
        else:
            with ctx():
                t = times_ms()
        print(f"(250000, 3) @ (3, 3), {label}: mean {t.mean():.1f} ms, median {np.median(t):.1f} ms, "
              f"min {t.min():.1f} ms, max {t.max():.1f} ms (20 runs)")


def measure(fn):
    """(result, wall s, CPU s of this process, tracemalloc peak bytes) of fn()."""
    tracemalloc.start()
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return out, dt, cpu, peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, nargs="+", default=[1_000_000, 4_000_000])
    ap.add_argument("--views", type=int, default=35)
    ap.add_argument("--scene", choices=["wall", "long"], default="wall")
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--no-reference", action="store_true", help="skip the cull=False run")
    ap.add_argument("--repeat", type=int, default=1, help="best time of this many runs per mode")
    ap.add_argument("--cloud", action="store_true", help="also time points_from_depth (stride 1)")
    ap.add_argument("--synth", action="store_true",
                    help="only the accuracy check on damagemap.synth's pier and wall (8 views, 240x180, 4 mm/px)")
    ap.add_argument("--synth-full", action="store_true",
                    help="the accuracy check on make_scene's default pier (35 views, 480x360, 2 mm/px, 3-9 mm)")
    ap.add_argument("--blas", action="store_true",
                    help="only time a (250000, 3) @ (3, 3) product with the default BLAS threads and with one")
    args = ap.parse_args()
    if args.blas:
        blas_threads()
        return
    if args.synth:
        for kind in ("pier", "wall"):
            synth_accuracy(kind, 8, (240, 180), 0.004)
        return
    if args.synth_full:
        synth_accuracy("pier", 35, (480, 360), 0.002, (3.0, 9.0))
        return
    views, half = wall_views(args.views, scene=args.scene)
    kw = {} if args.chunk is None else {"chunk": args.chunk}
    print(f"scene {args.scene}, {len(views)} views of 480x360, chunk {kw.get('chunk', 'default')}")
    print(f"{'points':>10} {'mode':>8} {'wall_s':>7} {'cpu_s':>7} {'Mpv/cpu_s':>9} {'seen/pt':>7} {'peak_MB':>8} "
          f"{'maxrss_MB':>9}")
    for n in args.points:
        rng = np.random.default_rng(1)
        pts = np.column_stack([rng.uniform(-half, half, n), rng.uniform(-1.5, 1.5, n), np.zeros(n)])
        nrm = np.tile(np.float32([0, 0, 1]), (n, 1))
        modes = [("fast", True)] + ([] if args.no_reference else [("no-cull", False)])
        results = {}
        best: dict[str, tuple[float, float]] = {}
        for _ in range(args.repeat - 1):  # alternate the modes; report the best CPU time of each
            for mode, cull in modes:
                _, dt, cpu, _ = measure(lambda: vote(pts, nrm, views, cull=cull, **kw))
                best[mode] = min(best.get(mode, (math.inf, math.inf)), (cpu, dt))
        for mode, cull in modes:
            res, dt, cpu, peak = measure(lambda: vote(pts, nrm, views, cull=cull, **kw))
            cpu, dt = min((cpu, dt), best.get(mode, (math.inf, math.inf)))
            results[mode] = (res, cpu)
            rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            print(f"{n:>10} {mode:>8} {dt:>7.2f} {cpu:>7.2f} {n * len(views) / cpu / 1e6:>9.2f} "
                  f"{res.views.mean():>7.1f} {peak / 2**20:>8.0f} {rss:>9.0f}", flush=True)
        if len(results) == 2:
            (a, ta), (b, tb) = results["fast"], results["no-cull"]
            same = np.array_equal(a.views, b.views) and np.allclose(a.prob, b.prob, atol=1e-6)
            print(f"{'':>10} CPU-time speed-up of the fast path: {tb / ta:.2f}x, identical result: {same}")
    if args.cloud:
        cloud, dt, cpu, peak = measure(lambda: points_from_depth(views))
        print(f"points_from_depth: {len(cloud)} points from {len(views)} views in {dt:.2f} s wall, {cpu:.2f} s CPU, "
              f"spacing {cloud.spacing_m * 1000:.2f} mm, peak {peak / 2**20:.0f} MB")


if __name__ == "__main__":
    main()
