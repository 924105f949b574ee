"""Ground-truth matching and crack tables, on hand-made cracks."""

import json

import numpy as np
import pytest

from damagemap.evaluate import evaluate_cracks, format_table, polyline_distance
from damagemap.export.tables import read_cracks_csv, write_cracks_csv, write_cracks_json


def _crack(i, y, length=0.3, width=0.004):
    x = np.linspace(0, length, 31)
    poly = np.stack([x, np.full_like(x, y), np.zeros_like(x)], axis=1)
    return {"id": i, "polyline": poly.tolist(), "length_m": length, "mean_width_m": width, "max_width_m": width * 1.5,
            "width_uncertainty_m": 1e-4, "orientation_deg": 0.0, "centroid": poly.mean(0).tolist(),
            "normal": [0, 0, 1.0], "n_points": 100, "n_views": 5, "width_class": ">0.4 mm"}


def test_polyline_distance_by_hand():
    true = np.array([[0, 0, 0], [1, 0, 0]], float)
    assert polyline_distance(np.array([[0.5, 0.003, 0]]), true) == pytest.approx(0.003, abs=1e-6)
    assert polyline_distance(np.zeros((0, 3)), true) == float("inf")


def test_matching_errors_false_and_missed():
    truth = [_crack(0, 0.0), _crack(1, 0.1), _crack(2, 0.2)]
    measured = [_crack(7, 0.001, length=0.294, width=0.0042), _crack(8, 0.1005), _crack(9, 0.5)]
    ev = evaluate_cracks(measured, truth, max_distance_m=0.01)
    assert [m.measured_id for m in ev.matches] == [7, 8, None]
    assert ev.false_ids == [9] and ev.found == 2 and ev.missed == 1
    assert ev.matches[0].length_error_rel == pytest.approx(-0.02)
    assert ev.matches[0].mean_width_error_m == pytest.approx(0.0002)
    assert ev.median_abs_length_error_rel() == pytest.approx(0.01)
    text = format_table(ev)
    assert "MISSED" in text and "found 2/3, false 1" in text


def test_an_evaluation_that_found_nothing_is_written_as_json(tmp_path):
    from damagemap.atomic import write_json

    ev = evaluate_cracks([], [_crack(0, 0.0)])
    assert ev.found == 0 and np.isnan(ev.median_abs_length_error_rel())
    d = ev.to_dict()
    assert d["median_abs_length_error_rel"] is None and d["median_abs_mean_width_error_m"] is None
    write_json(tmp_path / "evaluation.json", d)  # strict JSON: a NaN would raise
    assert json.loads((tmp_path / "evaluation.json").read_text())["missed"] == 1


def test_tables_round_trip(tmp_path):
    cracks = [_crack(0, 0.0), _crack(1, 0.1)]
    cracks[1]["max_width_m"] = float("nan")  # non-finite -> null in JSON, empty in CSV
    write_cracks_json(tmp_path / "c.json", cracks, units="m", scene="s", params={"a": np.float32(1.5)})
    data = json.loads((tmp_path / "c.json").read_text())
    assert data["units"] == "m" and data["params"]["a"] == 1.5 and data["cracks"][1]["max_width_m"] is None
    write_cracks_csv(tmp_path / "c.csv", cracks, units="m")
    rows = read_cracks_csv(tmp_path / "c.csv")
    assert len(rows) == 2 and float(rows[0]["length_m"]) == 0.3 and rows[1]["max_width_m"] == ""
    assert (tmp_path / "c.csv").read_text().startswith("# units: m")


# ---- the length a measurement at a given resolution can reach -------------------------------------

from hypothesis import given, settings, strategies as st  # noqa: E402

from damagemap.evaluate import length_at_scale, resolved_scale  # noqa: E402


def _wiggle(amplitude, wavelength, length=1.0, step=1e-4):
    x = np.arange(0.0, length + step / 2, step)
    return np.stack([x, amplitude * np.sin(2 * np.pi * x / wavelength), np.zeros_like(x)], axis=1)


def _sine_length(amplitude, wavelength, length=1.0):
    """Arc length of ``amplitude * sin(2 pi x / wavelength)`` over ``length``, by dense quadrature."""
    x = np.linspace(0.0, length, 2_000_001)
    slope = 2 * np.pi * amplitude / wavelength * np.cos(2 * np.pi * x / wavelength)
    return float(np.trapezoid(np.sqrt(1.0 + slope**2), x))


@settings(max_examples=25, deadline=None)
@given(st.floats(0.0, 5.0), st.floats(-3.0, 3.0), st.floats(-6.0, 6.0))
def test_a_straight_line_keeps_its_length_at_any_scale(sigma_rel, angle, log_scale):
    scale = 10.0 ** log_scale  # micrometres to geo-referenced kilometres
    t = np.linspace(0.0, 1.0, 41)[:, None]
    line = scale * (np.array([[1.0, 2.0, 3.0]]) + t * np.array([[np.cos(angle), np.sin(angle), 0.5]]))
    true = scale * np.sqrt(1.25)
    assert length_at_scale(line, sigma_rel * scale) == pytest.approx(true, rel=1e-9)


def test_smoothing_a_wiggle_follows_the_gaussian_transfer_function():
    # a Gaussian of sigma damps a sine of wavelength lambda by exp(-2 pi^2 sigma^2 / lambda^2)
    # (smoothing runs along the arc, not x: exact in the limit of small slopes, here <= 0.16)
    a, lam = 0.0005, 0.02
    p = _wiggle(a, lam)
    assert length_at_scale(p, 0.0) - 1.0 == pytest.approx(_sine_length(a, lam) - 1.0, rel=1e-3)
    for sigma in (0.001, 0.003, 0.006):  # the excess over the chord falls from 0.56 % to 0.018 %
        damped = a * np.exp(-2 * np.pi**2 * sigma**2 / lam**2)
        assert length_at_scale(p, sigma) - 1.0 == pytest.approx(_sine_length(damped, lam) - 1.0, rel=0.03)
    assert length_at_scale(p, 0.05) == pytest.approx(1.0, abs=1e-6)  # far coarser: the chord


@settings(max_examples=20, deadline=None)
@given(st.floats(-4.0, 4.0), st.floats(0.0005, 0.01))
def test_length_at_scale_is_scale_equivariant(log_k, sigma):
    k = 10.0 ** log_k
    p = _wiggle(0.002, 0.02, length=0.2)
    assert length_at_scale(k * p, k * sigma) == pytest.approx(k * length_at_scale(p, sigma), rel=1e-9)


def test_resolved_scale_inverts_length_at_scale():
    p = _wiggle(0.0005, 0.02)
    for sigma in (0.0015, 0.004):
        assert resolved_scale(p, length_at_scale(p, sigma), sigma_max=0.05) == pytest.approx(sigma, rel=1e-3)
    raw = length_at_scale(p, 0.0)
    assert resolved_scale(p, raw * 1.01, sigma_max=0.05) is None  # longer than the truth: no scale
    assert resolved_scale(p, 0.9, sigma_max=0.05) is None  # shorter than the chord: not resolution
    assert length_at_scale(np.zeros((1, 3)), 0.01) == 0.0 and length_at_scale(np.zeros((0, 3)), 0.01) == 0.0


def test_evaluation_at_the_photos_resolution(tmp_path):
    from damagemap.atomic import write_json
    from damagemap.evaluate import evaluate_files

    p = _wiggle(0.0005, 0.02, length=0.3)
    true_len = length_at_scale(p, 0.0)
    at_px = length_at_scale(p, 0.002)
    truth = {"id": 0, "polyline": p.tolist(), "length_m": true_len, "mean_width_m": 0.004, "max_width_m": 0.006}
    measured = {**_crack(3, 0.0, length=at_px), "polyline": p[::10].tolist()}
    write_json(tmp_path / "gt.json", {"gsd_m": 0.002, "cracks": [truth]})
    write_json(tmp_path / "cracks.json", {"cracks": [measured]})
    ev = evaluate_files(tmp_path / "cracks.json", tmp_path / "gt.json")
    m = ev.matches[0]
    assert ev.resolution_m == 0.002 and m.resolved_true_length_m == pytest.approx(at_px)
    assert m.length_error_rel == pytest.approx(at_px / true_len - 1.0) and m.length_error_rel < -1e-3
    assert m.resolved_length_error_rel == pytest.approx(0.0, abs=1e-12)
    d = ev.to_dict()
    assert d["resolution_m"] == 0.002 and d["median_abs_resolved_length_error_rel"] == pytest.approx(0.0, abs=1e-12)
    text = format_table(ev)
    assert "err@px %" in text and "at one pixel (2 mm" in text
    plain = evaluate_files(tmp_path / "cracks.json", tmp_path / "gt.json", resolution_m=None)
    assert plain.matches[0].resolved_length_error_rel is None and "err@px" not in format_table(plain)
