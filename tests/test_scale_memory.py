"""A memory cap held: banded back-projection (bitwise, bounded), the plan's sizes, and the peak RSS of
the binned fusion measured in a child process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import tracemalloc
from itertools import islice
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.cameras import Camera, look_at
from damagemap.fusion.budget import (BAND_SHARE, BIN_SHARE, BYTES_PER_POINT, VIEW_SHARE, WRITE_BYTES_PER_ROW,
                                     WRITE_SHARE, plan_memory)
from damagemap.fusion.points import BAND_BYTES_PER_PIXEL, iter_view_samples, local_offset, points_from_depth
from damagemap.fusion.stream import BYTES_PER_PIXEL
from damagemap.fusion.views import ViewSet

ROOT = Path(__file__).resolve().parents[1]


def plane_views(n: int, w: int, h: int, *, seed: int = 0) -> ViewSet:
    """``n`` views of the plane z = 0 from ~1 m, exact z-depth, a crack stripe in the masks."""
    rng = np.random.default_rng(seed)
    cams, probs, depths, colors = [], [], [], []
    for i in range(n):
        a = 2 * np.pi * i / max(n, 1)
        eye = np.array([0.2 * np.cos(a), 0.2 * np.sin(a), 1.0])
        cam = Camera(w, h, 0.9 * w, 0.9 * w, w / 2, h / 2, look_at(eye, [0.0, 0.0, 0.0], up=(0.0, 1.0, 0.0)))
        o, d = cam.rays(cam.pixel_centers().reshape(-1, 2))
        t = -o[:, 2] / d[:, 2]
        xy = o[:, :2] + t[:, None] * d[:, :2]
        depths.append(t.reshape(h, w).astype(np.float32))
        probs.append((np.abs(xy[:, 1] - 0.05) < 0.004).reshape(h, w).astype(np.float32))
        colors.append(rng.integers(0, 256, (h, w, 3)).astype(np.uint8))
        cams.append(cam)
    return ViewSet(cameras=cams, probs=probs, depths=depths, colors=colors, names=[f"{i:03d}" for i in range(n)])


def test_banded_back_projection_is_the_whole_view_bitwise():
    views = plane_views(3, 97, 61)
    views.depths[1][20:23, 10:50] = np.nan  # a hole: normals at its rim use one-sided steps
    views.depths[1][40:, 60:] *= 1.3  # a depth edge
    offset = local_offset(views)
    for stride in (1, 2, 3):
        (whole,) = list(iter_view_samples(views, 1, offset, stride, 0.1))
        for band in (1, 2, 5, 64):
            parts = list(iter_view_samples(views, 1, offset, stride, 0.1, band_rows=band))
            assert len(parts) == -(-(-(-61 // stride)) // band)
            for k in range(3):
                assert np.array_equal(np.concatenate([p[k] for p in parts]), whole[k])
    a = points_from_depth(views, stride=1)
    b = points_from_depth(views, stride=1, band_rows=3)
    for key in ("points", "normals", "colors", "support"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key


@pytest.mark.parametrize("band", [8, 64, 200])
def test_a_band_holds_at_most_its_planned_bytes(band):
    """tracemalloc's peak (numpy buffers) while back-projecting bands of a 960x720 view."""
    views = plane_views(1, 960, 720)
    offset = local_offset(views)
    tracemalloc.start()
    try:
        base, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for _ in islice(iter_view_samples(views, 0, offset, 1, 0.1, band_rows=band), 3):
            pass
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    planned = (band + 2) * 960 * BAND_BYTES_PER_PIXEL  # the band and its two halo rows
    assert 0.3 * planned < peak - base <= planned  # the constant is an upper bound, not a wild one


@settings(max_examples=60, deadline=None)
@given(cap=st.floats(0.5, 4000.0), w=st.integers(16, 8000), h=st.integers(16, 6000), n=st.integers(1, 400),
       stride=st.integers(1, 4))
def test_plan_memory_splits_the_cap(cap, w, h, n, stride):
    cams = [Camera(w, h, float(w), float(w), w / 2, h / 2, np.eye(4))] * n
    plan = plan_memory(cap, cams, stride=stride)
    cap_b = cap * 1e6
    one_view = w * h * BYTES_PER_PIXEL  # probability, depth, RGB and the validity mask
    assert 1 <= plan.view_cache <= n
    assert plan.view_cache == 1 or plan.view_cache * one_view <= VIEW_SHARE * cap_b
    width = -(-w // stride)
    assert 1 <= plan.band_rows <= -(-h // stride)
    assert plan.band_rows == 1 or (plan.band_rows + 2) * width * BAND_BYTES_PER_PIXEL <= BAND_SHARE * cap_b
    assert plan.bin_points == 1000 or plan.bin_points * BYTES_PER_POINT <= BIN_SHARE * cap_b
    assert plan.write_rows == 1000 or plan.write_rows * WRITE_BYTES_PER_ROW <= WRITE_SHARE * cap_b
    assert VIEW_SHARE + max(BAND_SHARE, BIN_SHARE, WRITE_SHARE) <= 0.9  # the stages after each other, views beside
    # measuring: every view cached only when they fit beside the measure stage's working set
    assert plan.measure_cache(0.0) == (n if n * one_view <= cap_b else 1)
    assert plan.measure_cache(2 * cap_b) == 1


CHILD = textwrap.dedent("""
    import json, sys
    import numpy as np
    sys.path.insert(0, sys.argv[1]); sys.path.insert(0, sys.argv[2])
    from test_scale_memory import plane_views
    from damagemap.fusion import points_from_depth, vote
    from damagemap.fusion.bins import fuse_binned, plan_bins
    from damagemap.fusion.budget import hold_allocator, plan_memory, release_memory

    def mb(key):
        text = open("/proc/self/status").read()
        return int(text.split(key + ":")[1].split()[0]) / 1024.0

    def peak_of(run):
        release_memory()
        before = mb("VmRSS")
        open("/proc/self/clear_refs", "w").write("5")  # VmHWM := VmRSS
        out = run()
        return mb("VmHWM") - before, out

    hold_allocator()
    cap = float(sys.argv[3])
    views = plane_views(2, 400, 300)
    mem = plan_memory(cap, views.cameras)
    plan = plan_bins(views, voxel_m=0.0028, max_points=mem.bin_points)
    binned, b = peak_of(lambda: fuse_binned(views, plan, work_dir=sys.argv[4], batch=mem.merge_batch,
                                            band_rows=mem.band_rows))
    n_binned = b.n_points
    b.remove()
    def in_memory():
        cloud = points_from_depth(views, voxel_m=0.0028)
        return len(cloud.points), vote(cloud.points, cloud.normals, views)
    whole, (n, _) = peak_of(in_memory)
    print(json.dumps({"binned_mb": binned, "whole_mb": whole, "n": n, "n_binned": n_binned,
                      "bins": len(plan.boxes)}))
""")


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="needs Linux /proc (VmHWM reset)")
def test_binned_fusion_peak_rss_stays_under_the_cap(tmp_path):
    """A child process fuses and votes 2 views of 400x300 (~0.14 M points) in memory and in bins
    under an 8 MB cap: the binned stages' peak RSS above what was held before stays under the
    share of the cap planned for them, while the in-memory run needs several times the cap."""
    cap = 8.0
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", CHILD, str(ROOT), str(Path(__file__).parent), str(cap), str(tmp_path)],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["n_binned"] == r["n"] > 100_000 and r["bins"] >= 3
    assert r["whole_mb"] > 3 * cap  # the in-memory fusion really is over the cap
    assert r["binned_mb"] <= (1.0 - VIEW_SHARE) * cap  # the views were loaded before: their share is not used here
