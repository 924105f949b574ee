"""Quality presets, the 3D crack IoU, view selection, and streamed (chunked) views."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from damagemap.evaluate import crack_iou
from damagemap.fusion.stream import evenly_spaced, view_chunk_for


# ---- settings and presets ------------------------------------------------------------------
def test_presets_map_to_extract_params():
    from damagemap.quality import PRESETS, extract_params, preset

    assert set(PRESETS) == {"draft", "standard", "survey"}
    for name in PRESETS:
        p = extract_params(name)
        assert p.stride == preset(name)["stride"] and p.max_views == preset(name)["max_views"]
    p = extract_params({"stride": 3, "voxel_mm": 5.0}, max_memory_mb=100.0)
    assert (p.stride, p.voxel_m, p.max_memory_mb) == (3, 0.005, 100.0)
    # draft is cheaper than standard on both axes the presets use
    assert preset("draft")["stride"] >= preset("standard")["stride"]
    assert (preset("draft")["max_views"] or 10**9) <= (preset("standard")["max_views"] or 10**9)


@pytest.mark.parametrize("masks, options", [("strnet", {"tta": False, "upscale": "auto"}),
                                            ("strnet_fine", {"tta": False, "upscale": "fine"}),
                                            ("strnet_tta", {"tta": True, "upscale": "auto"}),
                                            ("strnet_tta_fine", {"tta": True, "upscale": "fine"})])
def test_strnet_mask_sources_name_their_segment_options(masks, options):
    from damagemap.quality import MASK_SOURCES, check_setting, strnet_options

    assert masks in MASK_SOURCES and check_setting({"masks": masks})["masks"] == masks
    assert strnet_options(masks) == options


@pytest.mark.parametrize("bad", [{"strid": 2}, {"stride": 0}, {"masks": "oracle"}, {"max_views": 0},
                                 {"voxel_mm": -1.0}, {"depth": "lidar"}])
def test_bad_settings_are_refused(bad):
    from damagemap.quality import check_setting

    with pytest.raises(ValueError):
        check_setting(bad)


def test_unknown_quality_is_refused():
    from damagemap.quality import preset

    with pytest.raises(ValueError, match="draft"):
        preset("ultra")


@given(st.integers(1, 400), st.integers(1, 400))
def test_evenly_spaced_picks_distinct_sorted_indices(n, k):
    ids = evenly_spaced(n, k)
    assert len(ids) == min(n, k)
    assert np.all(np.diff(ids) > 0) and ids[0] == 0 and ids[-1] <= n - 1
    if k >= 2:
        assert ids[-1] == n - 1  # both ends of the survey are kept
    assert np.array_equal(evenly_spaced(n, None), np.arange(n))


def test_view_chunk_for_fits_the_cap():
    from damagemap.cameras import Camera

    cams = [Camera(1000, 500, 500.0, 500.0, 500.0, 250.0, np.eye(4))] * 10
    assert view_chunk_for(cams, 12.0) == 2  # 1000 x 500 x 12 bytes = 6 MB a view (BYTES_PER_PIXEL)
    assert view_chunk_for(cams, 1.0) == 1  # never less than one view


# ---- 3D crack IoU, by hand -----------------------------------------------------------------
def _plane_and_crack():
    """Points every 1 mm on z = 0, x, y in [0, 100) mm; one crack along y = 50.5 mm, 4 mm wide
    (so no point sits on the band's edge: distances are 0.5, 1.5, 2.5, ... mm)."""
    g = np.arange(100) / 1000.0
    x, y = np.meshgrid(g, g)
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    crack = {"polyline": [[0.0, 0.0505, 0.0], [0.1, 0.0505, 0.0]], "widths_m": [0.004, 0.004]}
    return points, crack


def test_crack_iou_by_hand():
    points, crack = _plane_and_crack()
    d = np.abs(points[:, 1] - 0.0505)
    band = d < 0.002  # rows y = 49..52 mm: 4 rows of 100 points
    r = crack_iou(points, band, [crack], tol_m=0.001)
    assert r["n_true"] == 400 and r["iou"] == 1.0
    # one row too wide on each side is within the tolerance; two rows are not
    assert crack_iou(points, d < 0.003, [crack], tol_m=0.001)["iou"] == 1.0
    r = crack_iou(points, d < 0.004, [crack], tol_m=0.001)
    assert r["false"] == 200 and r["hits"] == 600 and r["iou"] == pytest.approx(600 / 800)
    # the left half of the crack only (x < 50 mm): the true points at x >= 51 mm are missed (the
    # tolerance forgives the column x = 50 mm next to the predicted half)
    r = crack_iou(points, band & (points[:, 0] < 0.0495), [crack], tol_m=0.001)
    assert r["missed"] == 196 and r["iou"] == pytest.approx(200 / 396)
    assert crack_iou(points, np.zeros(len(points), bool), [crack], tol_m=0.001)["iou"] == 0.0
    assert crack_iou(points, np.zeros(len(points), bool), [], tol_m=0.001)["iou"] == 1.0


# ---- streamed views: the same result as in memory --------------------------------------------
def test_streamed_vote_is_bitwise_the_in_memory_vote(tiny_pier):
    from damagemap.fusion import load_views, points_from_depth, vote
    from damagemap.fusion.stream import stream_views
    from damagemap.scene import load_scene

    scene = load_scene(tiny_pier)
    views = load_views(scene)
    lazy = stream_views(scene, view_chunk=3)
    cloud = points_from_depth(views, stride=2)
    cloud_lazy = points_from_depth(lazy, stride=2)
    assert np.array_equal(cloud.points, cloud_lazy.points) and np.array_equal(cloud.colors, cloud_lazy.colors)
    loads = lazy.probs.loads
    a = vote(cloud.points, cloud.normals, views, chunk=4096)
    b = vote(cloud.points, cloud.normals, lazy, chunk=4096)  # 3 views at a time, ~13 point chunks
    for key in ("prob", "views", "weight", "confidence", "spread"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert lazy.probs.loads - loads == len(views)  # each mask read once, not once per point chunk
    assert a.prob.max() > 0.9 and (a.views > 0).mean() > 0.9  # a real vote, not an empty one


def test_extract_under_a_memory_cap_gives_the_same_outputs(tiny_pier, tmp_path):
    from damagemap.export.ply import read_ply
    from damagemap.extract import ExtractParams, extract

    a = extract(tiny_pier, tmp_path / "a", params=ExtractParams(stride=2))
    b = extract(tiny_pier, tmp_path / "b", params=ExtractParams(stride=2, max_memory_mb=0.6))  # one view at a time
    pa, pb = read_ply(tmp_path / "a" / "cloud.ply"), read_ply(tmp_path / "b" / "cloud.ply")
    # the cloud too is over the cap: it is fused in spatial bins, written bin by bin (another order)
    oa, ob = np.lexsort(pa["points"].T[::-1]), np.lexsort(pb["points"].T[::-1])
    assert np.array_equal(pa["points"][oa], pb["points"][ob])
    for key, values in pa["scalars"].items():
        assert np.array_equal(values[oa], pb["scalars"][key][ob]), key
    ca = json.loads((tmp_path / "a" / "cracks.json").read_text())["cracks"]
    cb = json.loads((tmp_path / "b" / "cracks.json").read_text())["cracks"]
    assert ca == cb and len(ca) >= 5
    for res, name in ((a, "a"), (b, "b")):  # in memory and binned report the same dropped traces
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert res.dropped == (summary["n_unsupported"], summary["n_ghosts"]) == a.dropped


def test_max_views_needs_masks_only_for_the_views_used(tiny_pier, tmp_path):
    from damagemap.extract import ExtractParams, extract

    scene = tmp_path / "scene"
    shutil.copytree(tiny_pier, scene)
    used = {f"{i:04d}" for i in evenly_spaced(8, 4)}
    for mask in (scene / "masks").glob("*.png"):
        if mask.stem not in used:
            mask.unlink()
    res = extract(scene, tmp_path / "out", params=ExtractParams(stride=2, max_views=4))
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["n_images"] == 4 and summary["settings"]["extract"]["max_views"] == 4
    assert res.n_points > 10_000 and len(res.cracks) >= 1
