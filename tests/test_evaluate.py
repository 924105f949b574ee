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
