"""The field rows of ``damagemap bench trade``: exact-step training child, the render cache, tables."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st


def _row(seed, iters, masks, psnr, cpu, length, width, found=6, false=0):
    return {"name": f"f{iters} {masks}", "seed": seed, "found": found, "n_true": 6, "false": false,
            "setting": {"depth": "field", "field_preset": "auto", "field_iters": iters, "masks": masks, "stride": 1},
            "field_psnr": psnr, "field_steps": iters, "field_depth_rel_err": 0.013, "train_cpu_s": cpu,
            "train_s": 2 * cpu, "render_cpu_s": 100.0, "extract_cpu_s": 50.0, "cpu_total_s": cpu + 150.0,
            "iou": 0.9, "len_err_pct": length, "width_err_mm": width, "load": 3.0}


def test_field_summary_gives_mean_sd_range_and_cpu_per_step_over_seeds():
    from damagemap.bench_field import field_summary, field_tables

    rows = [_row(50, 1000, "truth", 25.0, 380.0, 4.0, 0.2), _row(51, 1000, "truth", 26.0, 400.0, 6.0, 0.4, false=1),
            _row(52, 1000, "truth", 27.0, 420.0, 5.0, 0.3), _row(50, 500, "strnet", 24.0, 190.0, 9.0, 0.9),
            {"name": "s1 vall truth", "seed": 50, "setting": {"depth": "truth", "masks": "truth"}}]
    s1000, s500 = field_summary(rows)
    assert (s1000["iters"], s1000["masks"], s1000["seeds"]) == (1000, "truth", [50, 51, 52])
    assert s1000["field_psnr"]["mean"] == pytest.approx(26.0) and s1000["field_psnr"]["sd"] == pytest.approx(1.0)
    assert (s1000["field_psnr"]["min"], s1000["field_psnr"]["max"]) == (25.0, 27.0)
    assert s1000["cpu_per_step"]["mean"] == pytest.approx(0.4)  # 400 CPU s / 1000 steps
    assert (s1000["found"], s1000["n_true"], s1000["false"]) == (18, 18, 1)
    assert s500["field_psnr"]["sd"] == 0.0 and s500["len_err_pct"]["n"] == 1
    md = field_tables(rows)
    assert "| auto 1000 it | truth | 3 | 1000 | 400 ± 20 (380–420) | 0.400 ± 0.020 (0.380–0.420) | 26.00 ± 1.00 (25.00–27.00) |" in md
    assert "| 52 | auto 1000 it | truth | 1000 | 27.00 |" in md and "s1 vall truth" not in md  # true-depth rows left out


def test_failed_run_is_a_row_of_the_table_with_its_reason():
    from damagemap.bench import COLUMNS, table

    failed = [{"name": "s2 vall truth depth field auto 300 it", "seed": 3, "reason": "InputError: no depth map"}]
    md = table([], failed=failed).splitlines()
    assert len(md) == 3 and md[2].count("|") == len(COLUMNS) + 1
    assert "seed 3: **failed** (InputError: no depth map)" in md[2]


@settings(max_examples=50, deadline=None)
@given(st.lists(st.one_of(st.floats(-1e6, 1e6), st.just(float("nan")), st.none()), max_size=8))
def test_stats_ignore_missing_values_and_bracket_the_mean(values):
    from damagemap.bench_field import _stats

    out = _stats(values)
    finite = [v for v in values if v is not None and math.isfinite(v)]
    assert out["n"] == len(finite)
    if finite:
        assert out["min"] - 1e-6 <= out["mean"] <= out["max"] + 1e-6 and out["sd"] >= 0.0
        assert out["mean"] == pytest.approx(float(np.mean(finite)), abs=1e-6)
    else:
        assert math.isnan(out["mean"])


@pytest.fixture(scope="module")
def micro_scene(tmp_path_factory):
    from damagemap.synth import make_scene

    return make_scene(tmp_path_factory.mktemp("micro") / "pier", kind="pier", seed=5, views=4, size=(120, 90),
                      test_views=1, gsd_m=0.008, crack_width_mm=(12.0, 20.0))


def test_train_child_runs_exact_steps_and_the_render_cache_is_the_render(micro_scene, tmp_path):
    from damagemap.bench import child_train
    from damagemap.bench_field import child_render
    from damagemap.extract import select_frames
    from damagemap.field import field_depth_source
    from damagemap.field.inference import render_depth_maps
    from damagemap.scene import load_scene

    info = child_train(str(micro_scene), str(tmp_path / "run"), "auto", "6")
    assert info["steps"] == 6 and info["eval_views"] == 1 and math.isfinite(info["psnr"])
    assert 0 < info["cpu_s"] and 0 <= info["eval_cpu_s"] and info["wall_s"] > 0
    assert json.loads((tmp_path / "run" / "config.json").read_text())["max_time_s"] == 0  # steps, not a clock
    setting = {"stride": 1, "masks": "truth", "depth": "field", "field_preset": "auto", "field_iters": 6,
               "max_views": 2, "_params": {"field_depth_scale": 0.5, "min_accumulation": 0.0}}
    meta = child_render(str(micro_scene), str(tmp_path / "run"), str(tmp_path / "d"), json.dumps(setting))
    assert meta["views"] == 2 and meta["cpu_s"] > 0 and 0.0 <= meta["valid_frac"] <= 1.0
    frames = select_frames(load_scene(micro_scene), 2).frames  # the 2 views extract would use
    assert len(frames) == 2
    assert sorted(p.name for p in (tmp_path / "d").glob("*.npy")) == sorted(f"{f.name}.npy" for f in frames)
    assert field_depth_source(tmp_path / "d")["depth_scale"] == 0.5  # extract --depth reads it as a field's
    direct, _ = render_depth_maps(tmp_path / "run", [f.camera for f in frames], min_accumulation=0.0, scale=0.5)
    for frame, z in zip(frames, direct):
        np.testing.assert_array_equal(np.load(tmp_path / "d" / f"{frame.name}.npy"), z)
    # the extract child reads that folder as the field's depth (extract --depth), not the scene's true
    # depth: 6 steps leave no surface in it, which the true depth has
    from damagemap.bench import child_extract
    from damagemap.errors import InputError

    with pytest.raises(InputError, match="no depth map of the 2 view"):
        child_extract(str(micro_scene), str(micro_scene / "masks"), str(tmp_path / "x"), json.dumps(setting),
                      str(tmp_path / "run"), str(tmp_path / "d"))


def test_plot_of_runs_without_any_finite_error_is_written(tmp_path):
    """A table whose rows found no crack (NaN length and width errors: e.g. a field that never
    converged) still gets its Pareto plot; the empty panels say so instead of crashing the log scale."""
    from damagemap.bench import plot

    row = {"cpu_s": 700.0, "iou": 0.0, "len_err_pct": float("nan"), "width_err_mm": float("nan"), "false": 10,
           "scenes": 3, "label": "x", "psnr": 14.8,
           "setting": {"depth": "field", "masks": "truth", "field_iters": 2000, "field_preset": "fast"}}
    plot([row, {**row, "setting": {**row["setting"], "masks": "strnet"}}], tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 1000
