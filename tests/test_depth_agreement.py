"""damagemap.fusion.agreement: depth maps that disagree between views (units, scale, inverse depth,
pose convention) are measured and warned of; consistent ones are not, at any scale or offset."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.fusion.agreement import WARN_AGREE_CLOSE, WARN_CONTRADICTED, depth_agreement
from damagemap.scene import load_scene, read_depth
from tests.conftest import run_cli


def _views(scene_dir):
    scene = load_scene(scene_dir)
    cams = [f.camera for f in scene.frames]
    return cams, [read_depth(scene.depth_path(f), (f.camera.height, f.camera.width)) for f in scene.frames]


def test_exact_depth_agrees_and_a_wrong_depth_does_not(tiny_pier, tiny_wall):
    for scene in (tiny_pier, tiny_wall):
        cams, depths = _views(scene)
        good = depth_agreement(depths, cams)
        assert good.contradicted < 0.001 and good.agree > 0.4 and good.agree_close > 0.4 and good.warning("d") is None
        assert good.comparisons > 10_000
        scales = (1.02, 0.98, 0.5, 1000.0) if scene == tiny_pier else (1.5, 1000.0)  # a wall hides 2 % (the module)
        for wrong in [[d * k for d in depths] for k in scales] + [[1.0 / d for d in depths]]:
            bad = depth_agreement(wrong, cams)
            assert bad.contradicted > WARN_CONTRADICTED or bad.agree_close < WARN_AGREE_CLOSE
            assert bad.warning("run/depth").startswith("run/depth: the views' depth maps")


def test_depth_halved_in_a_sparse_capture_reads_as_occlusion_but_views_that_look_alike_disagree(tiny_pier):
    """Each point pulled halfway to its camera lies in front of the other views' surfaces: hardly a
    contradiction, but between views within 50 degrees hardly an agreement either."""
    from damagemap.fusion.agreement import DepthAgreement

    cams, depths = _views(tiny_pier)
    half = depth_agreement([d * 0.5 for d in depths], cams)
    assert half.agree_close < 0.01 < depth_agreement(depths, cams).agree_close - 0.4 and half.warning("d")
    # the 12-view pier at 240x180 (bench_input_checks.py): only 1.2 % contradict there, none of 806 agree
    s1 = DepthAgreement(agree=0.005, contradicted=0.012, comparisons=3106, sampled=56363, agree_close=0.0,
                        close_comparisons=806)
    assert "of 806 comparisons between views that look the same way (axes within 50°), 0.0% agree" in s1.warning("d")


def test_a_sparse_capture_is_not_called_inconsistent(tiny_pier):
    """2 of 8 views, 90 degrees apart: they see different faces (occlusions), never through each other."""
    cams, depths = _views(tiny_pier)
    out = depth_agreement(depths[::4], cams[::4])
    assert out.comparisons > 1000 and out.contradicted < 0.001 and out.warning("d") is None


def test_poses_in_opencv_axes_disagree(tiny_pier):
    cams, depths = _views(tiny_pier)
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    out = depth_agreement(depths, [c.with_pose(c.world_from_camera @ flip) for c in cams])
    assert out.comparisons < 200 < out.sampled and "poses in another axis convention" in out.warning("d")


@settings(max_examples=12, deadline=None)
@given(scale=st.floats(1e-3, 1e3), offset=st.floats(-1e6, 1e6), seed=st.integers(0, 3))
def test_a_similarity_of_the_world_changes_nothing(tiny_pier, scale, offset, seed):
    """Metres or kilometres, geo-referenced or not: the same steps and shares."""
    cams, depths = _views(tiny_pier)
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.linalg.det(q))
    moved = []
    for c in cams:
        pose = c.world_from_camera.copy()
        pose[:3, :3] = rot @ pose[:3, :3]
        pose[:3, 3] = scale * (rot @ pose[:3, 3]) + offset
        moved.append(c.with_pose(pose))
    a, b = depth_agreement(depths, cams), depth_agreement([d * scale for d in depths], moved)
    assert b.comparisons == pytest.approx(a.comparisons, rel=0.01)
    assert b.agree == pytest.approx(a.agree, abs=0.01) and b.contradicted < 0.001


def test_a_field_s_contradicting_depth_is_blamed_on_the_field():
    from damagemap.fusion.agreement import DepthAgreement

    a = DepthAgreement(agree=0.38, contradicted=0.21, comparisons=138_960, sampled=81_449)
    assert a.warning("run", field=True).startswith("run: the field's depth maps contradict each other")
    assert "train it longer" in a.warning("run", field=True) and "units" not in a.warning("run", field=True)
    assert "units" in a.warning("depth") and a.warning("depth").startswith("depth: the views' depth maps")
    assert DepthAgreement(0.8, 0.025, 149_392, 89_575).warning("run", field=True) is None
    middling = DepthAgreement(0.77, 0.07, 144_526, 87_172)  # a field's cut is higher: 920 steps read 4.8 %
    assert middling.warning("run", field=True) is None and middling.warning("depth") is not None


def test_too_little_overlap_says_nothing(tiny_pier):
    cams, depths = _views(tiny_pier)
    for args in (([], []), (depths[:1], cams[:1]), ([np.full_like(d, np.nan) for d in depths], cams)):
        out = depth_agreement(*args)
        assert out.contradicted is None and out.warning("d") is None
    with pytest.raises(ValueError, match="2 depth maps for 1 cameras"):
        depth_agreement(depths[:2], cams[:1])


def test_extract_warns_of_depth_in_millimetres_and_keeps_the_figures(tiny_pier, tmp_path, capsys, warnings_shown):
    mm = tmp_path / "depth_mm"
    mm.mkdir()
    for p in sorted((tiny_pier / "depth").glob("*.npy")):
        np.save(mm / p.name, (np.load(p) * 1000).astype(np.float32))
    said = {}
    runs = {"true": [], "mm": ["--depth", str(mm)], "mm capped": ["--depth", str(mm), "--max-memory-mb", "20"]}
    for key, extra in runs.items():
        out = tmp_path / key.replace(" ", "_")
        status, _, err = run_cli(["extract", str(tiny_pier), "--out", str(out), "--quality", "draft", *extra], capsys)
        assert status == 0, err
        said[key] = [line for line in err.splitlines() if line.startswith("damagemap: warning:")]
        checks = json.loads((out / "summary.json").read_text())["input_checks"]
        assert checks["warnings"] == [line.removeprefix("damagemap: warning: ") for line in said[key]]
        said[key + " contradicted"] = checks["depth_agreement"]["contradicted"]
    assert said["true"] == [] and said["true contradicted"] < 0.001
    for key in ("mm", "mm capped"):
        assert len(said[key]) == 1
        assert said[key][0].startswith(f"damagemap: warning: {mm}: the views' depth maps contradict")
        assert said[key + " contradicted"] > 0.2
    status, _, err = run_cli(["report", str(tmp_path / "mm")], capsys)
    assert status == 0, err
    page = (tmp_path / "mm" / "report.html").read_text()
    assert "Inputs doubtful: " in page and "depth between views" in page
