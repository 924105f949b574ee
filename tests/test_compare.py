"""``damagemap compare``: matching two inspections' cracks, the status rules, files and bad input."""

from __future__ import annotations

import csv
import json
import warnings

import numpy as np
import pytest
from conftest import run_cli
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.compare import compare_cracks, compare_files
from damagemap.errors import InputError


def crack(id_, start, end, *, width=0.001, u=0.0001, gsd=0.002, n=None):
    """A straight cracks.json entry from ``start`` to ``end`` (metres)."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    n = n or max(2, int(np.linalg.norm(end - start) / 0.002) + 1)
    poly = start + np.linspace(0, 1, n)[:, None] * (end - start)
    return {"id": id_, "polyline": poly.tolist(), "length_m": float(np.linalg.norm(end - start)),
            "mean_width_m": width, "max_width_m": 1.3 * width, "width_uncertainty_m": u, "gsd_m": gsd}


def test_a_grown_crack_is_longer_and_wider():
    before = [crack(3, [0, 0, 0], [0.3, 0, 0])]
    after = [crack(7, [-0.05, 0, 0], [0.35, 0, 0.0], width=0.0015)]
    (row,) = compare_cracks(before, after)
    assert (row.status, row.after_id, row.before_ids) == ("longer, wider", 7, [3])
    assert row.length_change == pytest.approx(0.1) and row.mean_width_change == pytest.approx(0.0005)
    assert row.length_tol == pytest.approx(0.008) and row.width_change_uncertainty == pytest.approx(0.0001 * 2 ** 0.5)
    assert row.max_width_change == pytest.approx(1.3 * 0.0005)


def test_changes_inside_the_tolerances_are_unchanged():
    before = [crack(0, [0, 0, 0], [0.3, 0, 0])]
    after = [crack(0, [0, 0, 0], [0.307, 0, 0], width=0.00125)]  # 7 mm < 4 x 2 mm; 0.25 mm < 2 x 0.14 mm
    assert compare_cracks(before, after)[0].status == "unchanged"
    after = [crack(0, [0, 0, 0], [0.309, 0, 0], width=0.00129)]
    assert compare_cracks(before, after)[0].status == "longer, wider"
    after = [crack(0, [0, 0, 0], [0.29, 0, 0], width=0.0007)]
    assert compare_cracks(before, after)[0].status == "shorter, narrower"


def test_new_cracks_and_cracks_not_found_again():
    before = [crack(0, [0, 0, 0], [0.3, 0, 0]), crack(1, [0, 0.5, 0], [0.3, 0.5, 0])]
    after = [crack(0, [0, 0, 0], [0.3, 0, 0]), crack(1, [0, 1.0, 0], [0.2, 1.0, 0])]
    rows = compare_cracks(before, after)
    assert [(r.status, r.after_id, r.before_ids) for r in rows] == [
        ("unchanged", 0, [0]), ("new", 1, []), ("not found again", None, [1])]
    assert rows[1].length_after == pytest.approx(0.2) and rows[2].length_before == pytest.approx(0.3)
    assert compare_cracks([], []) == [] and [r.status for r in compare_cracks([], after)] == ["new", "new"]


def test_pieces_that_joined_are_one_row():
    before = [crack(0, [0, 0, 0], [0.2, 0, 0], width=0.001), crack(1, [0.25, 0, 0], [0.4, 0, 0], width=0.002)]
    (row,) = compare_cracks(before, [crack(5, [0, 0, 0], [0.4, 0, 0], width=0.0015)])
    assert row.before_ids == [0, 1] and row.length_before == pytest.approx(0.35)
    assert row.mean_width_before == pytest.approx((0.2 * 0.001 + 0.15 * 0.002) / 0.35)
    assert row.status == "longer" and row.max_width_before == pytest.approx(1.3 * 0.002)  # 1.43 -> 1.5 mm: within 2 u


def test_a_one_vertex_crack_keeps_its_width():
    dot = {"id": 0, "polyline": [[0, 0, 0]], "length_m": 0.0, "mean_width_m": 0.001, "max_width_m": 0.001}
    assert [r.status for r in compare_cracks([dot], [dot])] == ["unchanged"]
    (row,) = compare_cracks([dot], [crack(1, [0, 0, 0], [0.1, 0, 0])])
    assert row.status == "longer" and row.mean_width_change == 0.0


def test_a_crack_beyond_the_distance_is_not_matched():
    before = [crack(0, [0, 0, 0], [0.3, 0, 0])]
    after = [crack(0, [0, 0.011, 0], [0.3, 0.011, 0])]
    assert [r.status for r in compare_cracks(before, after)] == ["new", "not found again"]
    assert [r.status for r in compare_cracks(before, after, max_distance=0.012)] == ["unchanged"]


@settings(max_examples=25, deadline=None)
@given(offset=st.tuples(*[st.floats(-6.4e6, 6.4e6, allow_nan=False)] * 3),
       grow=st.floats(0.0, 0.2), widen=st.floats(0.5, 2.0))
def test_rows_do_not_depend_on_where_the_frame_is(offset, grow, widen):
    """Geo-referenced (ECEF) coordinates give the rows of the same cracks near the origin."""
    def pair(o):
        o = np.asarray(o)
        before = [crack(0, o, o + [0.3, 0.1, 0]), crack(1, o + [0, 0, 0.5], o + [0, 0.4, 0.5])]
        after = [crack(0, o, o + np.array([0.3, 0.1, 0]) * (1 + grow), width=0.001 * widen),
                 crack(1, o + [0, 0, 0.5], o + [0, 0.4, 0.5])]
        return compare_cracks(before, after)

    near, far = pair((0.0, 0.0, 0.0)), pair(offset)
    assert [r.status for r in near] == [r.status for r in far]
    for a, b in zip(near, far):
        assert b.length_change == pytest.approx(a.length_change, abs=1e-6)
        assert b.distance == pytest.approx(a.distance, abs=1e-6)


def _write(path, cracks, units="m"):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"units": units, "scene": "x", "params": {}, "cracks": cracks}))
    return path


def test_files_and_bad_input(tmp_path, capsys):
    good = _write(tmp_path / "a" / "cracks.json", [crack(0, [0, 0, 0], [0.3, 0, 0])])
    cases = {
        "missing": (tmp_path / "none" / "cracks.json", "cracks.json not found"),
        "not json": (tmp_path / "bad.json", "not valid JSON"),
        "no list": (tmp_path / "nolist.json", "no 'cracks' list"),
        "no polyline": (tmp_path / "nopoly.json", "crack 0 lacks a numeric id, polyline"),
        "bad polyline": (tmp_path / "badpoly.json", "crack 0: polyline must be a list of finite"),
        "units": (tmp_path / "units.json", "the files' units differ"),
        "gsd text": (tmp_path / "gsdtext.json", "crack 0: gsd_m must be a number or null"),
    }
    _write(tmp_path / "gsdtext.json", [{**crack(0, [0, 0, 0], [0.3, 0, 0]), "gsd_m": "2 mm"}])
    (tmp_path / "bad.json").write_text("{nope")
    (tmp_path / "nolist.json").write_text(json.dumps({"units": "m"}))
    _write(tmp_path / "nopoly.json", [{"id": 0, "length_m": 1.0, "mean_width_m": 0.001}])
    _write(tmp_path / "badpoly.json", [{**crack(0, [0, 0, 0], [0.3, 0, 0]), "polyline": [[0, 0, float("nan")]]}])
    _write(tmp_path / "units.json", [], units="scene units")
    for name, (path, msg) in cases.items():
        with pytest.raises(InputError, match=msg):
            compare_files(good, path)
        code, out, err = run_cli(["compare", str(good), str(path)], capsys)
        assert code == 2 and msg.split(" (")[0] in err and len(err.strip().splitlines()) == 1, name
    code, _, err = run_cli(["compare", str(good), str(good), "--max-distance-mm", "0"], capsys)
    assert code == 2 and "--max-distance-mm must be > 0" in err
    other = _write(tmp_path / "b" / "cracks.json", [crack(0, [5, 0, 0], [5.3, 0, 0])])
    with pytest.warns(UserWarning, match="are both in one frame"):
        compare_files(good, other)
    old = _write(tmp_path / "old.json", [{k: v for k, v in crack(0, [0, 0, 0], [0.3, 0, 0]).items() if k != "gsd_m"}])
    with pytest.warns(UserWarning, match="1 crack.s. carry no gsd_m"):
        assert compare_files(good, old).changes[0].length_tol == 0.008  # the before crack's GSD
    su = _write(tmp_path / "su.json", [crack(0, [0, 0, 0], [0.3, 0, 0])], units="scene units")
    with pytest.warns(UserWarning, match="not metric"):
        assert compare_files(su, su).changes[0].status == "unchanged"


def test_cli_writes_json_and_csv(tmp_path, capsys):
    before = _write(tmp_path / "b" / "cracks.json", [crack(0, [0, 0, 0], [0.3, 0, 0]), crack(1, [0, 1, 0], [0.2, 1, 0])])
    after = _write(tmp_path / "a" / "cracks.json", [crack(4, [0, 0, 0], [0.4, 0, 0], width=0.002)])
    code, out, _ = run_cli(["compare", str(before.parent), str(after.parent), "--out", str(tmp_path / "cmp")], capsys)
    assert code == 0 and "compare: 2 rows (1 longer, 1 wider, 1 not found again)" in out
    assert "longer, wider" in out and "100.0" in out  # the change, mm
    data = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert data["counts"]["longer"] == 1 and data["changes"][0]["length_change"] == pytest.approx(0.1)
    lines = (tmp_path / "cmp" / "compare.csv").read_text().splitlines()
    assert lines[0] == "# units: m"
    rows = list(csv.DictReader(lines[1:]))
    assert [r["status"] for r in rows] == ["longer, wider", "not found again"]
    assert float(rows[0]["length_change"]) == pytest.approx(0.1) and rows[1]["after_id"] == ""
    assert not list((tmp_path / "cmp").glob("*.tmp*")) and sorted(p.name for p in (tmp_path / "cmp").iterdir()) == [
        "compare.csv", "compare.html", "compare.json"]


def test_growth_between_two_toy_inspections(tiny_pier, tmp_path):
    """Stage 0.8 of the tiny pier against the pier itself, both extracted with true masks and depth."""
    from damagemap.evaluate import polyline_distance
    from damagemap.extract import extract
    from damagemap.synth import make_scene
    from conftest import TINY_SCENE

    early = make_scene(tmp_path / "early", kind="pier", seed=0, stage=0.8, **TINY_SCENE)
    assert (early / "transforms.json").read_bytes() == (tiny_pier / "transforms.json").read_bytes()  # same cameras
    assert json.loads((early / "gt.json").read_text())["params"]["stage"] == 0.8
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        extract(early, tmp_path / "out_early")
        extract(tiny_pier, tmp_path / "out_late")
    cmp = compare_files(tmp_path / "out_early", tmp_path / "out_late")
    gt_b = {c["id"]: c for c in json.loads((early / "gt.json").read_text())["cracks"]}
    gt_a = json.loads((tiny_pier / "gt.json").read_text())["cracks"]
    late = {c["id"]: c for c in json.loads((tmp_path / "out_late" / "cracks.json").read_text())["cracks"]}
    assert len(cmp.changes) == len(gt_a) == 6
    for row in cmp.changes:
        poly = np.asarray(late[row.after_id]["polyline"])
        true = min(gt_a, key=lambda c: polyline_distance(poly, np.asarray(c["polyline"])))
        true_dl = true["length_m"] - gt_b[true["id"]]["length_m"]
        true_dw = true["mean_width_m"] - gt_b[true["id"]]["mean_width_m"]
        assert row.status == "longer, wider" and len(row.before_ids) == 1
        assert abs(row.length_change - true_dl) < 0.1 * true_dl, (row, true_dl)
        assert abs(row.mean_width_change - true_dw) < 0.5e-3, (row, true_dw)
