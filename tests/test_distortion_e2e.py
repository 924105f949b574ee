"""A scene seen through a distorting lens (k1, k3, tangential) measures like the pinhole scene it
was re-imaged from: fusion's rays and projections carry the distortion end to end
(``benchmarks/bench_distortion.py`` warps the views; exact masks and depth). The cloud shows
what a camera without the lens's k3 would cost: crack figures hardly move, the 3-D map does."""

import importlib.util
import json
from pathlib import Path

import numpy as np

from damagemap.evaluate import evaluate_files
from damagemap.export.ply import read_ply
from damagemap.extract import extract
from damagemap.scene import load_scene

_spec = importlib.util.spec_from_file_location(
    "bench_distortion", Path(__file__).resolve().parents[1] / "benchmarks" / "bench_distortion.py")
bench_distortion = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_distortion)

DIST = (0.05, 0.0, 0.001, -0.001, 0.5)


def _off_surface_p90(out: Path, scene: Path) -> float:
    pts = read_ply(out / "cloud.ply")["points"]
    return float(np.percentile(bench_distortion.surface_distance(pts, json.loads((scene / "gt.json").read_text())), 90))


def test_a_distorted_scene_measures_like_its_pinhole_original(tiny_pier, tmp_path):
    true_cam = bench_distortion.distort_scene(tiny_pier, tmp_path / "dis", DIST)
    no_k3 = bench_distortion.distort_scene(tiny_pier, tmp_path / "no_k3", DIST, camera_k3=0.0)
    assert load_scene(true_cam).cameras[0].distortion == DIST and load_scene(no_k3).cameras[0].distortion[4] == 0.0
    evs, off = {}, {}
    for name, scene in (("pin", tiny_pier), ("dis", true_cam), ("no_k3", no_k3)):
        extract(scene, tmp_path / f"{name}_out")
        evs[name] = evaluate_files(tmp_path / f"{name}_out" / "cracks.json", scene / "gt.json")
        off[name] = _off_surface_p90(tmp_path / f"{name}_out", scene)
    a, b = evs["pin"], evs["dis"]
    assert b.found == a.found == len(a.matches) and b.false_ids == []
    assert abs(b.median_abs_length_error_rel() - a.median_abs_length_error_rel()) < 0.01
    assert abs(b.median_abs_mean_width_error_m() - a.median_abs_mean_width_error_m()) < 2e-4
    # 90 % of the cloud within 2.5 mm of the true surface (the warp's nearest-pixel depth; 4 mm GSD)
    # with the lens's own camera; a third further off without k3 (1.8 against 2.4 mm when written)
    assert off["pin"] < 1e-6 and off["dis"] < 2.5e-3 and off["no_k3"] > 1.2 * off["dis"], off
