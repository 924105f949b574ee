"""Passers-by in a toy scene (damagemap.synth.occluders): what they change, exactly, and that the
validity masks they come with keep them out of the cloud."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from damagemap.errors import InputError
from damagemap.scene import load_scene, read_depth, read_probability_png
from damagemap.synth.occluders import add_occluders

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_distortion import surface_distance  # noqa: E402


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_a_box_changes_exactly_the_pixels_its_mask_hides(tiny_pier, tmp_path):
    scene = _copy(tiny_pier, tmp_path / "s")
    views = add_occluders(scene, share=0.5, seed=3)
    assert len(views) == 4
    record = json.loads((scene / "occluders.json").read_text())
    assert [b["view"] for b in record["boxes"]] == views and record["with_masks"]
    frames = {f.name: f for f in load_scene(scene).frames}
    for name in frames:
        before = np.asarray(Image.open(tiny_pier / "images" / f"{name}.png")).astype(int)
        after = np.asarray(Image.open(scene / "images" / f"{name}.png")).astype(int)
        if name not in views:
            assert np.array_equal(before, after) and frames[name].valid_path is None
            continue
        hidden = np.asarray(Image.open(frames[name].valid_path)) == 0
        changed = np.any(before != after, axis=-1)
        assert 0.02 < hidden.mean() < 0.3 and not changed[~hidden].any() and changed[hidden].mean() > 0.9
        z0 = read_depth(tiny_pier / "depth" / f"{name}.npy")
        z1 = read_depth(scene / "depth" / f"{name}.npy")
        assert np.array_equal(z0[~hidden], z1[~hidden], equal_nan=True)
        assert np.all((z1[hidden] < z0[hidden]) | np.isnan(z0[hidden]))  # in front of the structure
        assert read_probability_png(scene / "masks" / f"{name}.png")[hidden].max() == 0.0
    again = add_occluders(_copy(tiny_pier, tmp_path / "t"), share=0.5, seed=3)
    assert again == views and all((scene / "images" / f"{n}.png").read_bytes()
                                  == (tmp_path / "t" / "images" / f"{n}.png").read_bytes() for n in views)


def test_a_box_standing_for_several_views_is_the_same_box(tiny_pier, tmp_path):
    scene = _copy(tiny_pier, tmp_path / "s")
    add_occluders(scene, share=0.5, seed=1, persist=2, with_masks=False)
    boxes = json.loads((scene / "occluders.json").read_text())["boxes"]
    frames = json.loads((scene / "transforms.json").read_text())["frames"]
    assert len(boxes) >= 2 and all("mask_path" not in fr for fr in frames)
    runs = {}
    for b in boxes:
        runs.setdefault((tuple(b["lo"]), tuple(b["hi"])), []).append(int(b["view"]))
    assert any(len(v) == 2 and v[1] == v[0] + 1 for v in runs.values())  # consecutive views, one box


def test_bad_occluder_requests(tiny_pier, tmp_path):
    scene = _copy(tiny_pier, tmp_path / "s")
    with pytest.raises(InputError, match="share of the views"):
        add_occluders(scene, share=1.5)
    with pytest.raises(InputError, match="at least 1 view"):
        add_occluders(scene, persist=0)
    assert add_occluders(scene, share=0.0) == []
    with pytest.raises(InputError, match="already has occluders"):
        add_occluders(scene, share=0.3)


@pytest.mark.parametrize("with_masks", [False, True])
def test_the_masks_keep_the_boxes_out_of_the_cloud(tiny_pier, tmp_path, with_masks):
    """True crack masks and the depth maps (which see the boxes): without validity masks the
    boxes' surfaces join the cloud; with them no point lies off the true surface."""
    from damagemap.export.ply import read_ply
    from damagemap.extract import extract

    scene = _copy(tiny_pier, tmp_path / "s")
    add_occluders(scene, share=0.5, seed=3, persist=2, with_masks=with_masks)
    extract(scene, tmp_path / "out")
    pts = read_ply(tmp_path / "out" / "cloud.ply")["points"]
    off = float(np.mean(surface_distance(pts, json.loads((tiny_pier / "gt.json").read_text())) > 0.005))
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["n_masked_images"] == (4 if with_masks else 0)
    assert (off == 0.0) if with_masks else (off > 0.01), off


def test_synth_cli_adds_passers_by_and_a_rerun_starts_afresh(tmp_path, capsys):
    from conftest import run_cli

    out = tmp_path / "s"
    argv = ["synth", str(out), "--views", "4", "--test-views", "0", "--size", "160x120", "--gsd-mm", "6",
            "--occluders", "0.5"]
    for _ in range(2):  # the second run renders the views anew and puts the boxes in again
        code, stdout, err = run_cli(argv, capsys)
        assert code == 0, err
        assert "passers-by in 2 view(s)" in stdout
    assert len(list((out / "valid").glob("*.png"))) == 2
    assert sum("mask_path" in fr for fr in json.loads((out / "transforms.json").read_text())["frames"]) == 2
