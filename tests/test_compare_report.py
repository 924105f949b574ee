"""compare.html (damagemap.export.compare_report): rows, renders in the status colours, each change's figure.

The before folder is test_report's box (cloud.ply, two crack stripes); the after cracks.json is
built from it here: crack 0 grown 130 mm at one tip and 30 % wider, crack 1 gone, one new crack.
"""

from __future__ import annotations

import base64
import copy
import io
import json
import re

import numpy as np
import pytest
from conftest import run_cli
from PIL import Image
from test_report import make_out_dir

from damagemap.compare import compare_files
from damagemap.export.compare_report import STATUS_COLORS, write_compare_report
from damagemap.export.report_figures import _along, _plane, change_png


def _pngs(text: str) -> list[np.ndarray]:
    return [np.asarray(Image.open(io.BytesIO(base64.b64decode(b))).convert("RGB"))
            for b in re.findall(r'src="data:image/png;base64,([^"]+)"', text)]


def _has(img: np.ndarray, hex_color: str, tol: int = 40) -> float:
    rgb = np.array([int(hex_color[i:i + 2], 16) for i in (1, 3, 5)])
    return float((np.abs(img.astype(int) - rgb).max(axis=2) < tol).mean())


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    root = tmp_path_factory.mktemp("cmp_report")
    before = make_out_dir(root / "before")
    doc = json.loads((before / "cracks.json").read_text())
    grown = copy.deepcopy(doc["cracks"][0])
    p = np.asarray(grown["polyline"])
    step = p[-1] - p[-2]
    grown["polyline"] = np.vstack([p, p[-1] + np.arange(1, 6)[:, None] * step]).tolist()
    grown["width_profile_m"] = (np.r_[grown["width_profile_m"], [0.25e-3] * 5] * 1.3).tolist()
    grown.update(id=5, length_m=grown["length_m"] + 5 * float(np.linalg.norm(step)),
                 mean_width_m=grown["mean_width_m"] * 2.0, gsd_m=0.002)
    new = {**copy.deepcopy(doc["cracks"][1]), "id": 9, "gsd_m": 0.002}
    new["polyline"] = (np.asarray(new["polyline"]) + [0.0, -0.15, 0.0]).tolist()
    for c in doc["cracks"]:
        c["gsd_m"] = 0.002
    (before / "cracks.json").write_text(json.dumps(doc))
    after = root / "after"
    after.mkdir()
    (after / "cracks.json").write_text(json.dumps({**doc, "cracks": [grown, new]}))
    return before, after, root


def test_the_page_has_every_row_its_colours_and_a_figure_per_row(pair):
    before, after, root = pair
    cmp = compare_files(before, after)
    assert sorted(c.status for c in cmp.changes) == ["longer, wider", "new", "not found again"]
    text = write_compare_report(root / "out", cmp).read_text()
    assert len(re.findall(r"<tbody>.*?</tbody>", text, re.S)) == 1
    rows = re.findall(r"<tr><td class=\"status\">.*?</tr>", text)
    assert len(rows) == 3 and "+130.0" in rows[0] and ">5<" in rows[0]  # the change, mm, and the after id
    assert 'id="change-5"' in text and 'id="change-9"' in text and 'id="lost-1"' in text
    assert "None: the two files were compared in the frame they share" in text
    images = _pngs(text)
    assert len(images) == 2 + 3  # two overviews, one figure per row
    overview = images[0]
    for status in ("longer, wider", "new", "not found again"):  # each line drawn in its status's colour
        assert _has(overview, STATUS_COLORS[status]) > 2e-5, status
    assert _has(overview, STATUS_COLORS["unchanged"]) == 0.0
    grown_fig = images[2]  # the changed rows first, the longest first
    assert _has(grown_fig, STATUS_COLORS["longer, wider"]) > 1e-3 and _has(grown_fig, "#000000", 60) > 1e-3


def test_cli_writes_the_page_with_the_registration(pair, tmp_path, capsys):
    before, after, _ = pair
    code, out, _ = run_cli(["compare", str(before), str(after), "--out", str(tmp_path / "c")], capsys)
    assert code == 0 and "compare.html" in out
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["compare.csv", "compare.html", "compare.json"]
    cmp = compare_files(before, after)
    cmp.registration = {"transform": np.eye(4).tolist(), "rotation_deg": 30.0, "centre_shift_m": 0.3,
                        "fitness": 0.2, "rmse_m": 0.002, "colour_corr": 0.5, "score": 0.1, "voxel_m": 0.004,
                        "slide_m": 0.0}
    text = write_compare_report(tmp_path / "r", cmp).read_text()
    assert "Registration doubtful" in text and "30.000°" in text and "300.0 mm" in text
    assert text.count(" 1.000000") == 4  # the matrix's diagonal


def test_without_geometry_or_cracks_the_page_still_reads(tmp_path):
    empty = tmp_path / "e" / "cracks.json"
    empty.parent.mkdir()
    empty.write_text(json.dumps({"units": "scene units", "cracks": []}))
    with pytest.warns(UserWarning, match="not metric"):
        cmp = compare_files(empty, empty)
    text = write_compare_report(tmp_path / "o", cmp).read_text()
    assert "no mesh.ply or cloud.ply beside the before cracks.json" in text
    assert "No cracks in either inspection" in text and "Not metric" in text
    assert not list((tmp_path / "o").glob("*.tmp*"))


def test_before_widths_sit_where_the_before_course_lies_on_the_after_one():
    after = np.c_[np.linspace(0, 0.5, 11), np.zeros(11), np.zeros(11)] + [4.0e6, 1.0e5, 4.9e6]  # ECEF-sized
    before = after[3:8] + [0.0, 0.001, 0.0]  # its middle, 1 mm aside
    assert _along(after, before) == pytest.approx(np.linspace(0.15, 0.35, 5), abs=1e-4)
    centre, axes = _plane(np.vstack([after, before]))
    assert abs(axes[0] @ [1.0, 0.0, 0.0]) == pytest.approx(1.0, abs=1e-9)
    assert np.allclose(axes @ axes.T, np.eye(2), atol=1e-9)


def test_one_vertex_cracks_and_missing_profiles_draw():
    dot = {"id": 2, "polyline": [[0.1, 0.2, 0.3]], "centroid": [0.1, 0.2, 0.3]}
    for before, after in (([dot], None), ([], dot), ([dot], dot)):
        img = Image.open(io.BytesIO(change_png(before, after, color="#d62020", units="m")))
        assert img.size[0] > 400
    assert _plane(np.zeros((1, 3)))[1].shape == (2, 3)
