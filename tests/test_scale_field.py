"""``extract --run`` under a memory cap: a real (tiny) trained field's depth rendered once per view to a
temporary folder, views streamed and the cloud fused in spatial bins -- the same outputs as the
in-memory run."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from damagemap.export.ply import read_ply
from damagemap.extract import ExtractParams, extract
from damagemap.scene import load_scene, write_probability_png
from test_field_train import TINY, make_plane_scene

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def field_scene(tmp_path_factory):
    """The textured plane of test_field_train (10 views, 40x30 px, ~28 mm/px) with a crack stripe
    in every mask (80 mm wide, 0.6 m long on the plane) and a field trained on it for 100 steps."""
    from damagemap.field import train

    root = make_plane_scene(tmp_path_factory.mktemp("plane_crack"), n_test=0)
    for frame in load_scene(root).frames:
        cam = frame.camera
        o, d = cam.rays(cam.pixel_centers().reshape(-1, 2))
        xy = o[:, :2] + (-o[:, 2] / d[:, 2])[:, None] * d[:, :2]
        crack = (np.abs(xy[:, 1] - 0.05) < 0.04) & (np.abs(xy[:, 0]) < 0.3)
        write_probability_png(root / "masks" / f"{frame.name}.png", crack.reshape(cam.height, cam.width).astype(float))
    run = tmp_path_factory.mktemp("scale_field_run") / "run"  # its own folder: basetemp is shared per worker
    train(root, run, preset="fast", iters=100, overrides=TINY)
    return root, run


def test_field_run_under_a_cap_is_the_in_memory_run(field_scene, tmp_path):
    root, run = field_scene
    a = extract(root, tmp_path / "a", run_dir=run, params=ExtractParams())
    b = extract(root, tmp_path / "b", run_dir=run, params=ExtractParams(max_memory_mb=0.05))
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["settings"]["depth_source"] == "field" and summary["settings"]["run"] == str(run)
    assert summary["spatial_bins"]["bins"] >= 2 and "render depth" in summary["timings_s"]
    assert summary["settings"]["memory_plan"]["view_cache"] == 1  # views streamed one at a time
    assert a.n_points == b.n_points > 1000
    pa, pb = read_ply(tmp_path / "a" / "cloud.ply"), read_ply(tmp_path / "b" / "cloud.ply")
    oa, ob = np.lexsort(pa["points"].T[::-1]), np.lexsort(pb["points"].T[::-1])
    for key in ("points", "normals", "colors"):
        assert np.array_equal(pa[key][oa], pb[key][ob]), key
    for key, values in pa["scalars"].items():
        assert np.array_equal(values[oa], pb["scalars"][key][ob]), key
    assert (pa["scalars"]["crack_prob"] > 0.5).sum() > 20  # the stripe was voted onto the field's surface
    ca = json.loads((tmp_path / "a" / "cracks.json").read_text())["cracks"]
    cb = json.loads((tmp_path / "b" / "cracks.json").read_text())["cracks"]
    assert ca == cb
    assert (tmp_path / "a" / "cracks.ply").read_bytes() == (tmp_path / "b" / "cracks.ply").read_bytes()
    assert not list(tmp_path.glob("damagemap-*"))  # the rendered depth and the bins are removed
    checks = json.loads((tmp_path / "a" / "summary.json").read_text())["input_checks"]
    assert checks == summary["input_checks"] and checks["depth_agreement"]["comparisons"] > 1000
    # 100 steps leave the plane's field semi-transparent: its maps contradict in ~22 %, and the line names the run
    assert len(checks["warnings"]) == 1 and checks["warnings"][0].startswith(f"{run}: the field's depth maps")


def test_depth_rendered_once_is_measured_as_the_field_run(field_scene, tmp_path):
    """`damagemap render --depth --no-rgb` writes the depth extract --run would render (bitwise) and
    a manifest; `extract --depth` on that folder is then the --run extract (same cloud, same cracks,
    the plane sweep on as for a field), without rendering again, in memory or under a cap."""
    from damagemap.field import FIELD_DEPTH_MANIFEST, render, render_depth_maps

    root, run = field_scene
    scene = load_scene(root)
    written = render(run, root / "transforms.json", tmp_path / "fd", depth=True, rgb=False, depth_scale=0.5)
    assert sorted(p.name for p in written) == sorted([f"{f.name}.npy" for f in scene.frames] + [FIELD_DEPTH_MANIFEST])
    depths, _ = render_depth_maps(run, scene.cameras, scale=0.5)
    for frame, z in zip(scene.frames, depths):
        assert np.array_equal(np.load(tmp_path / "fd" / f"{frame.name}.npy"), z, equal_nan=True)
    p = ExtractParams(field_depth_scale=0.5)
    a = extract(root, tmp_path / "a", run_dir=run, params=p)
    b = extract(root, tmp_path / "b", depth_dir=tmp_path / "fd", params=p)
    c = extract(root, tmp_path / "c", depth_dir=tmp_path / "fd", params=ExtractParams(field_depth_scale=0.5, max_memory_mb=0.05))
    settings = json.loads((tmp_path / "b" / "summary.json").read_text())["settings"]
    assert settings["depth_source"] == "field (rendered)" and settings["run"] == str(run.resolve())
    assert settings["measure"]["sweep_rel"] > 0  # measured as a field's depth
    assert "render depth" not in json.loads((tmp_path / "b" / "summary.json").read_text())["timings_s"]
    assert a.n_points == b.n_points == c.n_points > 1000
    ca = json.loads((tmp_path / "a" / "cracks.json").read_text())["cracks"]
    for other in ("b", "c"):
        assert json.loads((tmp_path / other / "cracks.json").read_text())["cracks"] == ca
    assert read_ply(tmp_path / "a" / "cloud.ply")["points"].tobytes() == read_ply(tmp_path / "b" / "cloud.ply")["points"].tobytes()
