"""damagemap.export.report: report.html from a box cloud with two crack stripes, checked in chromium.

Inputs are built here (the box cloud of test_mesh plus a cracks.json following DESIGN.md), so
the test does not wait on extract. The browser test renders the page in Debian's headless
chromium, dumps its DOM and takes a screenshot: rows in the crack table equal the cracks, every
image decoded (naturalWidth > 0 written into the DOM by a script run after load), and the
screenshot is not blank.
"""

from __future__ import annotations

import json
import re
import subprocess

import numpy as np
import pytest
from PIL import Image
from test_mesh import BOX, box_cloud

from damagemap.errors import InputError
from damagemap.export.mesh import make_mesh
from damagemap.export.ply import write_ply
from damagemap.export.report import (chromium_args, classify, find_chromium, html_to_pdf, load_inputs,
                                     width_limit, write_report)

STRIPES = [{"start": (-0.2, -0.08), "end": (0.15, 0.02), "width": 0.02},
           {"start": (0.05, 0.12), "end": (0.25, 0.05), "width": 0.012}]
WIDTHS_M = [(0.45e-3, 0.30e-3), (0.12e-3, 0.08e-3)]  # (max, mean): the first exceeds 0.3 mm, the second not


def _crack(i: int, stripe: dict) -> dict:
    z = BOX[2] / 2
    a, b = np.r_[stripe["start"], z], np.r_[stripe["end"], z]
    line = a + np.linspace(0, 1, 15)[:, None] * (b - a)
    wmax, wmean = WIDTHS_M[i]
    profile = wmean + (wmax - wmean) * np.sin(np.linspace(0, np.pi, 15))
    d = b - a
    return {"id": i, "length_m": float(np.linalg.norm(d)), "mean_width_m": wmean, "max_width_m": wmax,
            "width_uncertainty_m": 0.05e-3, "orientation_deg": float(np.degrees(np.arctan2(d[1], d[0]))),
            "centroid": line.mean(axis=0).tolist(), "normal": [0.0, 0.0, 1.0], "polyline": line.tolist(),
            "n_points": 100 + i, "n_views": 7, "width_class": "wide" if wmax > 0.3e-3 else "fine",
            "width_profile_m": profile.tolist(), "mean_width_dt_m": wmean, "max_width_dt_m": wmax}


def make_out_dir(path, *, n_cracks: int = 2, with_mesh: bool = False):
    """An extract-like OUT folder: cloud.ply, cracks.json, summary.json (and mesh.ply)."""
    path.mkdir(parents=True, exist_ok=True)
    pts, nrm, col, sc = box_cloud(12000, seed=3, stripes=STRIPES[:n_cracks])
    write_ply(path / "cloud.ply", pts, normals=nrm, colors=col, scalars=sc, comments=["units m"])
    cracks = [_crack(i, s) for i, s in enumerate(STRIPES[:n_cracks])]
    (path / "cracks.json").write_text(json.dumps({"units": "m", "scene": "toy-box", "params": {"voxel_m": 0.004},
                                                  "cracks": cracks}))
    (path / "summary.json").write_text(json.dumps({
        "scene": "toy-box", "n_images": 35, "units": "m", "scale_source": "given", "n_points": len(pts),
        "spacing_m": 0.004, "settings": {"extract": {"voxel_m": 0.004}}, "timings_s": {"voting": 1.5},
        "n_unsupported": 1, "n_ghosts": 3}))
    if with_mesh:
        make_mesh(path / "cloud.ply", path / "mesh.ply")
    return path


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = make_out_dir(tmp_path_factory.mktemp("report") / "out", with_mesh=True)
    return write_report(out, scene_summary={"scale_source": "markers"})


def test_report_html_is_self_contained_with_one_row_per_crack(report):
    text = report.read_text()
    assert len(re.findall(r'<tr class="crack-row"', text)) == 2
    assert not re.search(r'src="(?!data:)', text), "every image must be embedded"
    # two overviews + histogram + per crack close-up and profile
    assert len(re.findall(r'src="data:image/png;base64,', text)) == 3 + 2 * 2
    assert "markers" in text and "35" in text  # scene summary, with the override applied
    assert "1 off their own points or seen by too few views, 3 ghosts of a longer crack" in text
    row0 = re.search(r'<tr class="crack-row" id="row-0">(.*?)</tr>', text).group(1)
    cells = re.findall(r"<td[^>]*>(.*?)</td>", row0)
    assert cells[1] == f"{np.hypot(0.35, 0.10) * 1000:.1f}"  # length in mm
    assert cells[2] == "0.45 ± 0.05" and cells[3] == "0.30 ± 0.05"
    assert cells[6] == "exceeds"  # EN 1992 XC2-XC4: 0.30 mm
    assert float(cells[8]) == pytest.approx(np.hypot(0.35, 0.10) * 0.02 * 1e6, rel=0.3)  # area on mesh, mm²
    row1 = re.search(r'<tr class="crack-row" id="row-1">(.*?)</tr>', text).group(1)
    assert re.findall(r"<td[^>]*>(.*?)</td>", row1)[6] == "within"


def test_a_linked_crack_says_so_and_its_profile_breaks_at_the_gap():
    from damagemap.export.report import _crack_rows
    from damagemap.export.report_figures import width_profile_png

    c = {**_crack(0, STRIPES[0]), "pieces": 2, "bridged_m": 0.0251, "gap_starts": [6]}
    row = _crack_rows([c], units="m", limit=0.3e-3, mesh_area={})
    assert "2 pieces, 25.1 bridged" in row
    png = width_profile_png(c, units="m")
    assert png is not None and png[:4] == b"\x89PNG"
    # out-of-range gap indices (a hand-edited file) are ignored, not an error
    assert width_profile_png({**c, "gap_starts": [-1, 99]}, units="m")[:4] == b"\x89PNG"


def test_the_gsd_column_and_a_note_on_cracks_narrower_than_a_pixel():
    from damagemap.export.report import _crack_rows

    wide, thin = {**_crack(0, STRIPES[0]), "gsd_m": 0.4e-3}, {**_crack(1, STRIPES[1]), "gsd_m": 2.0e-3}
    html_rows = _crack_rows([wide, thin, {**_crack(1, STRIPES[1]), "id": 5}], units="m", limit=0.3e-3, mesh_area={})
    assert "GSD (mm/px)" in html_rows
    cells = re.findall(r"<td[^>]*>(.*?)</td>", re.search(r'id="row-1">(.*?)</tr>', html_rows).group(1))
    assert cells[-1] == "2.00"
    assert re.findall(r"<td[^>]*>(.*?)</td>", re.search(r'id="row-5">(.*?)</tr>', html_rows).group(1))[-1] == "–"
    # 0.12 mm at 2 mm per pixel is flagged; 0.45 mm at 0.4 mm is not; no GSD (an older file): nothing said
    assert "Crack 1: narrower than one pixel" in html_rows


def test_a_crack_away_from_every_point_gets_no_closeup():
    """A crack whose box holds no point of the cloud (a swept trace off the toy wall's half-transparent
    field) gets no close-up picture; cropping to an empty box gives an empty part, not pyvista's
    error on empty data arrays (which stopped ``damagemap demo --scene wall`` in session 13)."""
    import pyvista as pv

    from damagemap.export.report_figures import closeup_png, crop

    poly = pv.PolyData(np.random.default_rng(0).uniform(0, 1, (200, 3)))
    poly.point_data["Normals"] = np.tile([0.0, 0.0, 1.0], (200, 1))
    poly.point_data["crack_prob"] = np.zeros(200)
    assert crop(poly, np.full(3, 5.0), np.full(3, 6.0)).n_points == 0
    assert crop(poly, np.zeros(3), np.ones(3)).n_points == 200
    far = {"polyline": [[5.0, 5.0, 5.0], [5.1, 5.0, 5.0]], "centroid": [5.05, 5.0, 5.0], "normal": [0, 0, 1]}
    assert closeup_png(poly, far, spacing=0.01) is None


def test_classes_and_limits():
    limit, label = width_limit("aci224r", "deicing")
    assert limit == pytest.approx(0.18e-3) and "ACI 224R" in label
    assert classify(0.25e-3, 0.02e-3, 0.3e-3) == "within"
    assert classify(0.29e-3, 0.02e-3, 0.3e-3) == "borderline"
    assert classify(0.33e-3, 0.02e-3, 0.3e-3) == "exceeds"
    with pytest.raises(InputError, match="unknown exposure"):
        width_limit("en1992", "marine")


def test_bad_and_empty_inputs(tmp_path):
    with pytest.raises(InputError, match="no cracks.json"):
        write_report(tmp_path)
    (tmp_path / "cracks.json").write_text("{not json")
    with pytest.raises(InputError, match="cracks.json: not valid JSON"):
        load_inputs(tmp_path)
    assert not (tmp_path / "report.html").exists()
    out = make_out_dir(tmp_path / "zero", n_cracks=0)
    text = write_report(out).read_text()
    assert "No cracks were found" in text and 'class="crack-row"' not in text
    assert len(re.findall(r'src="data:image/png;base64,', text)) == 3  # overviews and (empty) histogram


def test_non_metric_scene_says_so(tmp_path):
    out = make_out_dir(tmp_path / "nm", n_cracks=1)
    text = write_report(out, scene_summary={"units": "scene units"}, max_closeups=0).read_text()
    assert "The scene is not metric" in text
    cells = re.findall(r"<td[^>]*>(.*?)</td>", re.search(r'id="row-0">(.*?)</tr>', text).group(1))
    assert cells[1] == f"{np.hypot(0.35, 0.10):.4g}" and cells[2] == "0.00045 ± 5e-05"
    assert cells[6] == "n/a (not metric)"


def test_report_renders_in_headless_chromium(report, tmp_path):
    exe = find_chromium()
    if exe is None:
        pytest.skip("chromium not found (make sysdeps installs Debian's chromium)")
    # a copy of the page that writes, after load, how many images decoded and how many table rows exist
    probe = tmp_path / "probe.html"
    script = ("<script>window.addEventListener('load',()=>{const im=[...document.images];"
              "document.body.setAttribute('data-decoded',im.filter(i=>i.complete&&i.naturalWidth>0).length);"
              "document.body.setAttribute('data-images',im.length);"
              "document.body.setAttribute('data-rows',document.querySelectorAll('table.cracks tbody tr').length);});"
              "</script></body>")
    probe.write_text(report.read_text().replace("</body>", script))
    base = chromium_args(exe, str(tmp_path / "profile"))
    dom = subprocess.run(base + ["--virtual-time-budget=5000", "--dump-dom", probe.as_uri()],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    body = re.search(r"<body([^>]*)>", dom).group(1)
    attrs = dict(re.findall(r'data-(\w+)="(\d+)"', body))
    assert attrs == {"decoded": "7", "images": "7", "rows": "2"}, body
    shot = tmp_path / "report.png"
    subprocess.run(base + ["--window-size=1200,1600", "--hide-scrollbars", f"--screenshot={shot}", report.as_uri()],
                   capture_output=True, timeout=120, check=True)
    img = np.asarray(Image.open(shot).convert("RGB"), dtype=np.float64)
    assert img.shape[:2] == (1600, 1200)
    assert img.std() > 20  # text, table and renders, not a blank page
    red = (img[..., 0] > 150) & (img[..., 1] < 90) & (img[..., 2] < 90)
    assert red.mean() > 1e-4  # the crack-probability colours (and the red headings) are on screen
    keep = report.parent / "report_screenshot.png"
    keep.write_bytes(shot.read_bytes())
    pdf = html_to_pdf(report, tmp_path / "report.pdf")  # printable CSS -> A4 pages
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF") and len(data) > 50_000
    assert len(re.findall(rb"/Type\s*/Page(?!s)", data)) >= 2  # page objects, not the /Pages tree
