"""extract at the extremes, end to end on tiny toy scenes (true masks and depth): no NaN, no
crash, and the accuracy each extreme allows. Full-size cases (0.5 mm/px, 200 views): see
benchmarks/bench_extremes.py and docs/benchmarks/trade.md."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from damagemap.evaluate import evaluate_files, polyline_distance
from damagemap.export.ply import read_ply
from damagemap.extract import ExtractParams, extract

TINY = dict(kind="pier", seed=0, views=8, size=(240, 180), test_views=0)


def _run(scene, out, **params):
    res = extract(scene, out, params=ExtractParams(**params))
    cloud = read_ply(out / "cloud.ply")
    assert np.isfinite(cloud["points"]).all()
    for name, values in cloud["scalars"].items():
        assert np.isfinite(values).all(), name
    for c in res.cracks:
        assert all(np.isfinite(c[k]) for k in ("length_m", "mean_width_m", "max_width_m", "width_uncertainty_m"))
        assert np.isfinite(np.asarray(c["polyline"])).all()
    return res, evaluate_files(out / "cracks.json", scene / "gt.json"), cloud


def _on_true_cracks(res, scene, tol_m):
    gt = json.loads((scene / "gt.json").read_text())["cracks"]
    return all(min(polyline_distance(np.asarray(c["polyline"]), np.asarray(g["polyline"])) for g in gt) <= tol_m
               for c in res.cracks)


@pytest.fixture(scope="module")
def at_origin(tiny_pier, tmp_path_factory):
    return _run(tiny_pier, tmp_path_factory.mktemp("origin") / "out", stride=2)


@pytest.mark.parametrize("frame", ["1000 m", "ECEF"])
def test_far_and_geo_referenced_frames_measure_as_at_the_origin(frame, tiny_pier, at_origin, tmp_path):
    from damagemap.synth import enu_to_ecef, move_scene

    scene = tmp_path / "scene"
    shutil.copytree(tiny_pier, scene)
    if frame == "1000 m":
        move_scene(scene, offset_m=(1000.0, -600.0, 80.0))
    else:
        rotation, offset = enu_to_ecef(47.37, 8.54, 400.0)  # ~6.37e6 m from the origin, z no longer up
        move_scene(scene, rotation=rotation, offset_m=offset)
    res, ev, cloud = _run(scene, tmp_path / "out", stride=2)
    ref_res, ref_ev, _ = at_origin
    assert cloud["points"].dtype == np.float64  # large coordinates keep float64 in the PLY
    assert np.linalg.norm(cloud["points"].mean(axis=0)) > (900 if frame == "1000 m" else 6.3e6)
    assert ev.found == ref_ev.found == 6 and len(ev.false_ids) == len(ref_ev.false_ids) == 0
    for m, r in zip(ev.matches, ref_ev.matches):
        if frame == "1000 m":  # a translation: the same voxel grid relative to the cameras
            assert m.length_m == pytest.approx(r.length_m, rel=1e-6)
            assert m.mean_width_m == pytest.approx(r.mean_width_m, abs=1e-7)
        else:  # rotated: the voxel grid is aligned differently, so points differ a little
            assert m.length_m == pytest.approx(r.length_m, rel=0.02)
            assert m.mean_width_m == pytest.approx(r.mean_width_m, abs=3e-4)


def test_one_pixel_wide_cracks(tmp_path):
    from damagemap.synth import make_scene

    scene = make_scene(tmp_path / "s", gsd_m=0.004, crack_width_mm=(4.0, 4.0), **TINY)  # 4 mm at 4 mm/px
    res, ev, _ = _run(scene, tmp_path / "out")
    assert ev.found == 6 and len(ev.false_ids) == 0
    assert ev.median_abs_length_error_rel() < 0.04  # measured 2.3 %
    assert ev.median_abs_mean_width_error_m() < 5e-4  # measured 0.03 mm (an eighth of a pixel is 0.5 mm)


@pytest.mark.parametrize("widths,found", [((20.0, 40.0), 6), ((3.0, 9.0), 3)])
def test_ten_mm_per_pixel(widths, found, tmp_path):
    """At 10 mm/px, 20-40 mm cracks (2-4 px) are all found; 3-9 mm cracks are under a pixel wide
    (their coverage rarely reaches 0.5): fewer are found, never a false one, never a NaN."""
    from damagemap.synth import make_scene

    scene = make_scene(tmp_path / "s", gsd_m=0.01, crack_width_mm=widths, **TINY)
    res, ev, _ = _run(scene, tmp_path / "out")
    assert ev.found >= found and len(ev.false_ids) == 0 and _on_true_cracks(res, scene, 0.02)
    if widths[0] >= 20:
        assert ev.median_abs_length_error_rel() < 0.05  # measured 2.5 %
        assert ev.median_abs_mean_width_error_m() < 2e-3  # measured 0.96 mm (0.1 px)


def test_half_mm_per_pixel_small_views(tmp_path):
    """0.5 mm/px with 240x180 views: each view sees 12 x 9 cm, so cracks are seen in pieces; no
    crash, no NaN, and nothing measured off a true crack."""
    from damagemap.synth import make_scene

    scene = make_scene(tmp_path / "s", gsd_m=0.0005, **TINY)
    res, ev, cloud = _run(scene, tmp_path / "out")
    assert len(cloud["points"]) > 50_000
    assert _on_true_cracks(res, scene, 0.005)
