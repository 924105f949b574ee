"""``damagemap extract`` end to end on the tiny toy pier: outputs, accuracy, and bad input."""

import json
import shutil
import warnings

import numpy as np
import pytest
from conftest import cloudcompare_fields, run_cli
from PIL import Image

from damagemap.cli import main
from damagemap.evaluate import evaluate_files
from damagemap.export.ply import load_polydata, read_ply
from damagemap.export.tables import read_cracks_csv

OUTPUTS = ("cloud.ply", "cracks.ply", "cracks.json", "cracks.csv", "summary.json")


@pytest.fixture(scope="module")
def extracted(tiny_pier, tmp_path_factory):
    out = tmp_path_factory.mktemp("extract") / "out"
    with pytest.raises(SystemExit) as exit_info:
        main(["extract", str(tiny_pier), "--out", str(out)])
    assert exit_info.value.code == 0
    return out


def test_outputs_follow_the_contract(extracted, tmp_path):
    assert all((extracted / f).is_file() for f in OUTPUTS)
    assert not list(extracted.glob(".staging-*")), "staging folder left behind"
    cloud = read_ply(extracted / "cloud.ply")
    sc = cloud["scalars"]
    assert {"crack_prob", "views", "crack_id"} <= set(sc)
    assert cloud["normals"] is not None and cloud["colors"] is not None
    assert np.all((sc["crack_prob"] >= 0) & (sc["crack_prob"] <= 1)) and np.all(np.isfinite(cloud["points"]))
    cracks = json.loads((extracted / "cracks.json").read_text())
    assert cracks["units"] == "m" and len(cracks["cracks"]) >= 1
    keys = {"id", "length_m", "mean_width_m", "max_width_m", "width_uncertainty_m", "orientation_deg",
            "centroid", "normal", "polyline", "n_points", "n_views", "width_class"}
    assert keys <= set(cracks["cracks"][0])
    ids = {c["id"] for c in cracks["cracks"]}
    assert set(np.unique(sc["crack_id"])) - {-1} == ids
    crack_pts = read_ply(extracted / "cracks.ply")
    assert len(crack_pts["points"]) == int((sc["crack_id"] >= 0).sum())
    assert len(read_cracks_csv(extracted / "cracks.csv")) == len(cracks["cracks"])
    assert "crack_prob" in load_polydata(extracted / "cloud.ply").point_data
    header = cloudcompare_fields(extracted / "cloud.ply", tmp_path)
    if header is not None:  # CloudCompare is installed by make sysdeps; absent only outside it
        assert {"crack_prob", "views", "crack_id"} <= set(header)


def test_every_crack_found_and_measured(extracted, tiny_pier):
    ev = evaluate_files(extracted / "cracks.json", tiny_pier / "gt.json")
    assert ev.missed == 0 and ev.false_ids == []
    # tiny scene: 4 mm per pixel, 8 views at 240x180; the full-size figures are in docs/benchmarks.md
    assert ev.median_abs_length_error_rel() < 0.04
    assert ev.median_abs_mean_width_error_m() < 0.0004
    # each crack says the resolution it was measured at: the views' GSD, near the scene's nominal one
    gsd = json.loads((tiny_pier / "gt.json").read_text())["gsd_m"]
    cracks = json.loads((extracted / "cracks.json").read_text())["cracks"]
    assert all(0.7 * gsd < c["gsd_m"] < 1.5 * gsd for c in cracks), ([c["gsd_m"] for c in cracks], gsd)
    rows = read_cracks_csv(extracted / "cracks.csv")
    assert [float(r["gsd_m"]) for r in rows] == pytest.approx([c["gsd_m"] for c in cracks])


def _copy(scene, tmp_path):
    dst = tmp_path / "scene"
    shutil.copytree(scene, dst)
    return dst


def _assert_clean_failure(code, err, out, needle):
    assert code == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert needle in lines[0], lines[0]
    assert not any((out / f).exists() for f in OUTPUTS), "partial outputs written"


def _break_mask_size(s):
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(s / "masks" / "0003.png")
    return "0003.png"


def _break_mask_png(s):
    (s / "masks" / "0002.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    return "0002.png"


def _break_depth_size(s):
    np.save(s / "depth" / "0001.npy", np.ones((5, 5), np.float32))
    return "0001.npy"


def _break_pose(s):
    data = json.loads((s / "transforms.json").read_text())
    data["frames"][2]["transform_matrix"][0][0] = float("nan")
    (s / "transforms.json").write_text(json.dumps(data))
    return "transforms.json"


def _break_model(s):
    data = json.loads((s / "transforms.json").read_text())
    data["camera_model"] = "EQUIRECTANGULAR"
    (s / "transforms.json").write_text(json.dumps(data))
    return "transforms.json"


def _remove_transforms(s):
    (s / "transforms.json").unlink()
    return "transforms.json"


def _remove_mask(s):
    (s / "masks" / "0004.png").unlink()
    return "0004.png"


@pytest.mark.parametrize("breaker", [_break_mask_size, _break_mask_png, _break_depth_size, _break_pose,
                                     _break_model, _remove_transforms, _remove_mask])
def test_bad_input_fails_cleanly(breaker, tiny_pier, tmp_path, capsys):
    scene = _copy(tiny_pier, tmp_path)
    needle = breaker(scene)
    out = tmp_path / "out"
    code, _, err = run_cli(["extract", str(scene), "--out", str(out)], capsys)
    _assert_clean_failure(code, err, out, needle)


def test_missing_image_is_skipped_not_fatal(tiny_pier, tmp_path, capsys):
    scene = _copy(tiny_pier, tmp_path)
    (scene / "images" / "0005.png").unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code, _, err = run_cli(["extract", str(scene), "--out", str(tmp_path / "out")], capsys)
    assert code == 0, err
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["n_images"] == 7


def test_empty_masks_give_zero_cracks_and_valid_outputs(tiny_pier, tmp_path, capsys):
    scene = _copy(tiny_pier, tmp_path)
    for m in (scene / "masks").glob("*.png"):
        Image.fromarray(np.zeros_like(np.asarray(Image.open(m)))).save(m)
    out = tmp_path / "out"
    code, stdout, err = run_cli(["extract", str(scene), "--out", str(out)], capsys)
    assert code == 0, err
    assert json.loads((out / "cracks.json").read_text())["cracks"] == []
    assert read_ply(out / "cracks.ply")["points"].shape == (0, 3)
    assert read_ply(out / "cloud.ply")["scalars"]["crack_prob"].max() == 0.0
    assert read_cracks_csv(out / "cracks.csv") == []
    assert "0 cracks" in stdout


def test_a_missing_masks_or_depth_folder_is_named_with_the_right_hint(tiny_pier, tmp_path, capsys):
    """Given and missing: the folder named, no hint to give the option just given; defaulted: the hint."""
    scene = _copy(tiny_pier, tmp_path)
    cases = {("--depth", "truth"): "truth: depth folder not found\n",
             ("--masks", "nope"): "nope: masks folder not found\n"}
    for extra, said in cases.items():
        code, _, err = run_cli(["extract", str(scene), "--out", str(tmp_path / "o"), *extra], capsys)
        assert code == 2 and err == f"damagemap: error: {said}"  # one line: no empty progress block before it
    shutil.rmtree(scene / "depth")
    code, _, err = run_cli(["extract", str(scene), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "no depth/ folder in the scene (give --depth, or --run" in err
    assert not (tmp_path / "o").exists()


def test_failed_run_keeps_previous_outputs(extracted, tiny_pier, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(extracted, out)
    before = (out / "cracks.json").read_bytes()
    scene = _copy(tiny_pier, tmp_path)
    _break_mask_size(scene)
    code, _, _ = run_cli(["extract", str(scene), "--out", str(out)], capsys)
    assert code == 2 and (out / "cracks.json").read_bytes() == before
    assert not list(out.glob(".staging-*"))


def test_doubtful_sfm_poses_are_carried_to_the_summary_and_report(tiny_pier, tmp_path, capsys):
    """transforms.json from `damagemap sfm` whose checks found contradicted hinges (sfm.checks):
    extract warns, summary.json says how the poses were made, report.html shows the doubt."""
    scene = _copy(tiny_pier, tmp_path)
    data = json.loads((scene / "transforms.json").read_text())
    data["sfm"] = {"registered": 8, "total": 8, "mapper": "global", "mean_reprojection_px": 0.2,
                   "checks": {"rigid_pieces": [5, 4], "loose_images": [], "verified_pairs": 20,
                              "contradicted_pairs": 1, "contradicted_crossing": [["0001.png", "0006.png", 40, 120.0]]}}
    (scene / "transforms.json").write_text(json.dumps(data))
    out = tmp_path / "out"
    with pytest.warns(UserWarning, match="contradict how the poses' pieces are tied"):
        code, _, err = run_cli(["extract", str(scene), "--out", str(out)], capsys)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["poses"].startswith("damagemap sfm: 8/8 images registered (global mapper)")
    assert "2 rigid pieces [5, 4]" in summary["poses"] and "likely wrong" in summary["pose_warning"]
    code, _, err = run_cli(["report", str(out)], capsys)
    assert code == 0, err
    page = (out / "report.html").read_text()
    assert "Camera poses doubtful" in page and "2 rigid pieces [5, 4]" in page
