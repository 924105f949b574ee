"""Toy-scene generator: time per scene and mask accuracy (integral width) per supersampling.

Run:  nice -n 10 .venv/bin/python benchmarks/bench_synth.py [--quick]
Prints three tables: (1) make_scene CPU and wall seconds for the default pier and wall and the
test fixtures; (2) width recovered from the mask (coverage summed across a straight crack x pixel
size) against the true width, for widths of 1.2-5.4 px and supersample 1/3/5; (3) SIFT keypoints
and two-view inliers on the default pier (is the texture good enough for SfM).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def time_scenes(quick: bool) -> None:
    from damagemap.synth import make_scene

    cases = [("tiny_pier fixture", dict(kind="pier", views=8, size=(240, 180), test_views=2, gsd_m=0.004,
                                         crack_width_mm=(6.0, 12.0))),
             ("tiny_wall fixture", dict(kind="wall", views=8, size=(240, 180), test_views=2, gsd_m=0.004,
                                         crack_width_mm=(6.0, 12.0)))]
    if not quick:
        cases += [("pier 35+5 views 480x360 S=3", dict(kind="pier")),
                  ("pier 35+5 views 480x360 S=3 markers", dict(kind="pier", markers=True)),
                  ("pier 35+5 views 480x360 S=1", dict(kind="pier", supersample=1)),
                  ("wall 35+5 views 480x360 S=3", dict(kind="wall"))]
    print(f"{'scene':<38} {'cpu s':>7} {'wall s':>7} {'cpu ms/view':>12}")
    for name, kw in cases:
        with tempfile.TemporaryDirectory() as tmp:
            c0, w0 = time.process_time(), time.perf_counter()
            make_scene(Path(tmp) / "s", **kw)
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        n = kw.get("views", 35) + kw.get("test_views", 5)
        print(f"{name:<38} {cpu:7.2f} {wall:7.2f} {1000 * cpu / n:12.0f}")


def width_accuracy() -> None:
    from damagemap.cameras import Camera, look_at
    from damagemap.synth import render_view
    from damagemap.synth.cracks import Crack, CrackField
    from damagemap.synth.geometry import Box
    from damagemap.synth.render import World

    box = Box((-1.0, 0.0, 0.0), (1.0, 0.15, 1.2))
    cam = Camera(200, 150, 500.0, 500.0, 100.0, 75.0, look_at(np.array([0.0, -1.0, 0.6]), np.array([0.0, 0.0, 0.6])))
    px_mm = 2.0  # 1 m / 500 px
    print(f"\n{'width px':>8} {'S':>3} {'mean err %':>11} {'max |err| px':>13} {'rows':>5}")
    for width_px in (1.2, 1.5, 2.3, 3.7, 5.4):  # non-integer: any sampling counts integers exactly
        for s in (1, 3, 5):
            z = np.linspace(0.3, 0.9, 601)
            pts = np.stack([0.01 + 0.03 * (z - 0.3), np.zeros_like(z), z], axis=-1)
            w_m = width_px * px_mm / 1000.0
            crack = Crack(0, pts, np.full(len(z), w_m), ("-y",))
            world = World(box=box, ground_half_m=4.0, cracks=CrackField([crack]))
            mask = render_view(world, cam, supersample=s).mask[20:130]
            est = mask.sum(axis=1)
            err = (est.mean() - width_px) / width_px * 100
            print(f"{width_px:8.1f} {s:3d} {err:11.2f} {np.abs(est - width_px).max():13.2f} {len(est):5d}")


def texture_features() -> None:
    """SIFT keypoints per image and RANSAC fundamental-matrix inliers between view pairs of the
    default pier rig (0-1: neighbours on the low ring, 0-12: low and mid ring, 12-24: mid and top)."""
    import cv2
    from threadpoolctl import threadpool_limits

    from damagemap.synth import build, cameras_for, render_view

    spec = build("pier", seed=0, gsd_m=0.002, markers=False, crack_width_mm=(3.0, 9.0), n_cracks=None)
    cams = cameras_for("pier", 35, size=(480, 360), gsd_m=0.002, seed=0, test=False)
    sift, bf = cv2.SIFT_create(), cv2.BFMatcher()
    with threadpool_limits(1):
        feats = {i: sift.detectAndCompute(cv2.cvtColor(render_view(spec.world, cams[i]).rgb, cv2.COLOR_RGB2GRAY), None)
                 for i in (0, 1, 12, 24)}
    print(f"\n{'pair':>6} {'kp a':>5} {'kp b':>5} {'ratio matches':>14} {'F inliers':>10}")
    for a, b in ((0, 1), (0, 12), (12, 24)):
        (ka, da), (kb, db) = feats[a], feats[b]
        good = [m for m, n in bf.knnMatch(da, db, k=2) if m.distance < 0.75 * n.distance]
        pa = np.float32([ka[m.queryIdx].pt for m in good])
        pb = np.float32([kb[m.trainIdx].pt for m in good])
        _, inl = cv2.findFundamentalMat(pa, pb, cv2.FM_RANSAC, 1.0) if len(good) >= 8 else (None, None)
        print(f"{a:>2}-{b:<3} {len(ka):5d} {len(kb):5d} {len(good):14d} {0 if inl is None else int(inl.sum()):10d}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="only the fixtures and the accuracy table")
    args = ap.parse_args()
    time_scenes(args.quick)
    width_accuracy()
    texture_features()
