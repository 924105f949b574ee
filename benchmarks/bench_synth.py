"""Toy-scene generator: time per scene and mask accuracy (integral width) per supersampling.

Run:  nice -n 10 .venv/bin/python benchmarks/bench_synth.py [--quick]
Prints two tables: (1) make_scene CPU and wall seconds for the default pier and wall and the test
fixtures; (2) width recovered from the mask (coverage summed across a straight crack x pixel
size) against the true width, for widths of 1-5 px and supersample 1/3/5.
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


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="only the fixtures and the accuracy table")
    args = ap.parse_args()
    time_scenes(args.quick)
    width_accuracy()
