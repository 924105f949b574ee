"""Field training end to end on a tiny analytic scene (a textured plane seen from above).

The scene is rendered exactly through :meth:`Camera.rays` (ray-plane intersection), so the true
z-depth is known. Training is tiny (a few seconds): we assert that PSNR rises above a floor on
held-out views, that rendered depth lands on the plane, that resume continues the step count, and
that bad input is refused with InputError before anything is written.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from damagemap.cameras import Camera, look_at
from damagemap.errors import InputError
from damagemap.scene import write_image, write_transforms

torch.set_num_threads(1)
W, H, F = 40, 30, 36.0
TINY = {"rays_per_batch": 512, "levels": 6, "log2_table": 13, "max_res": 256, "hidden": 32, "hidden_color": 32,
        "proposal_samples_1": 24, "proposal_samples_2": 12, "nerf_samples": 8, "proposal_levels": 3,
        "proposal_log2_table": 11, "checkpoint_every": 50, "lr_final": 3e-3}


def plane_rgb(xy: np.ndarray) -> np.ndarray:
    x, y = xy[:, 0], xy[:, 1]
    r = 0.5 + 0.35 * np.sin(2 * math.pi * x / 0.5)
    g = 0.5 + 0.35 * np.cos(2 * math.pi * y / 0.4)
    b = 0.4 + 0.3 * np.sin(2 * math.pi * (x + y) / 0.7)
    return np.stack([r, g, b], -1)


def render_plane(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    o, d = cam.rays(cam.pixel_centers().reshape(-1, 2))  # d has unit z-depth component
    t = -o[:, 2] / d[:, 2]  # z-depth to the plane z = 0
    rgb = plane_rgb(o[:, :2] + t[:, None] * d[:, :2])
    return (np.clip(rgb, 0, 1) * 255).round().astype(np.uint8).reshape(H, W, 3), t.reshape(H, W).astype(np.float32)


def make_plane_scene(root, *, n: int = 10, n_test: int = 2, depth: bool = True, identical: bool = False):
    def rig(k, phase):
        cams = []
        for i in range(k):
            a = 2 * math.pi * (i + phase) / k
            eye = np.array([0.35 * math.cos(a), 0.35 * math.sin(a), 1.0])
            cams.append(Camera(W, H, F, F, W / 2, H / 2, look_at(eye, [0.0, 0.0, 0.0], up=(0.0, 1.0, 0.0))))
        return cams

    for sub, cams in (("", rig(n, 0.0)), ("test", rig(n_test, 0.5) if n_test else [])):
        if not cams:
            continue
        folder = root / sub if sub else root
        names = []
        for i, cam in enumerate(cams):
            rgb, z = render_plane(cams[0] if identical else cam)
            write_image(folder / "images" / f"{i:03d}.png", rgb)
            if depth:
                (folder / "depth").mkdir(parents=True, exist_ok=True)
                np.save(folder / "depth" / f"{i:03d}.npy", z)
            names.append(f"images/{i:03d}.png")
        write_transforms(folder / "transforms.json", cams, names, units="m", scale_source="given")
    return root


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from damagemap.field import train

    root = make_plane_scene(tmp_path_factory.mktemp("plane"))
    run = root.parent / "run"
    seen = []
    metrics = train(root, run, preset="fast", iters=150, overrides={**TINY, "eval_every": 75, "eval_scale": 0.5},
                    progress=lambda s, t, i: seen.append(i))
    return root, run, metrics, seen


def test_training_raises_psnr_on_held_out_views(trained):
    root, run, metrics, seen = trained
    assert metrics["step"] == 150 and seen and seen[-1]["rays_per_s"] > 0
    assert metrics["history"][-1]["train_psnr"] > metrics["history"][0]["train_psnr"] + 3.0
    assert metrics["eval"]["views"] == 2 and metrics["eval"]["psnr"] > 20.0
    saved = json.loads((run / "metrics.json").read_text())
    assert saved["eval"]["psnr"] == pytest.approx(metrics["eval"]["psnr"])
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["nerf_samples"] == 8 and cfg["preset"] == "fast"
    frame = json.loads((run / "frame.json").read_text())
    assert np.asarray(frame["field_from_scene"]).shape == (4, 4)


def test_periodic_and_final_evaluation_report_depth_errors(trained):
    _, _, metrics, _ = trained
    periodic = metrics["periodic_eval"]
    # the first held-out view at half size, every 75 steps; the plane scene has true depth maps
    assert [p["step"] for p in periodic] == [75, 150] and all(p["views"] == 1 and p["scale"] == 0.5 for p in periodic)
    assert periodic[-1]["psnr"] > 18.0 and periodic[-1]["depth_rel_err"] < 0.15
    assert periodic[-1]["accumulation"] > 0.5
    final = metrics["eval"]
    assert final["scale"] == 1.0 and final["time_s"] > 0 and final["depth_rel_err"] < 0.15
    # evaluation time is not training time: the periodic entries' clock never runs ahead of the total
    assert periodic[-1]["elapsed_s"] <= metrics["train_time_s"] + 1e-6


def test_render_writes_images_and_scene_unit_depth(trained, tmp_path):
    from damagemap.field import render
    from damagemap.scene import read_image

    root, run, _, _ = trained
    written = render(run, root / "test" / "transforms.json", tmp_path / "r", depth=True)
    assert sorted(p.name for p in written) == ["000.npy", "000.png", "001.npy", "001.png", "field_depth.json"]
    assert read_image(tmp_path / "r" / "000.png").shape == (H, W, 3)
    z = np.load(tmp_path / "r" / "000.npy")
    z_true = np.load(root / "test" / "depth" / "000.npy")
    ok = np.isfinite(z)
    assert ok.mean() > 0.3  # consistent, opaque pixels after 150 tiny steps
    # 150 tiny steps: the surface is found within 15 % of the true z-depth (3 % after 400 steps)
    assert np.median(np.abs(z[ok] - z_true[ok]) / z_true[ok]) < 0.15


def test_render_depth_maps_contract(trained):
    from damagemap.field import render_depth_maps
    from damagemap.scene import load_scene

    root, run, _, _ = trained
    cams = load_scene(root / "test").cameras
    small = [cams[0].scaled(0.5), cams[1]]
    calls = []
    depths, accs = render_depth_maps(run, small, chunk=333, progress=lambda k, n: calls.append((k, n)))
    assert [d.shape for d in depths] == [(15, 20), (H, W)] and [a.shape for a in accs] == [(15, 20), (H, W)]
    assert all(d.dtype == np.float32 and a.dtype == np.float32 for d, a in zip(depths, accs))
    assert calls[-1] == (2, 2)
    assert np.all(np.isnan(depths[1][accs[1] < 0.5]))
    _, z_true = render_plane(cams[1])
    ok = np.isfinite(depths[1])
    assert ok.mean() > 0.3 and np.median(np.abs(depths[1][ok] - z_true[ok])) < 0.15 * np.median(z_true)
    # a strict accumulation threshold only removes pixels
    strict, _ = render_depth_maps(run, [cams[1]], min_accumulation=0.999)
    assert np.isfinite(strict[0]).sum() <= ok.sum()


def test_resume_continues_the_step_count(tmp_path):
    from damagemap.field import train
    from damagemap.field.checkpoint import load_checkpoint

    root = make_plane_scene(tmp_path / "s", n_test=0)
    run = tmp_path / "run"
    train(root, run, preset="fast", iters=6, overrides={**TINY, "checkpoint_every": 3})
    assert load_checkpoint(run)["step"] == 6
    with pytest.raises(InputError, match="--resume"):
        train(root, run, preset="fast", iters=6, overrides=TINY)
    m = train(root, run, preset="fast", iters=10, resume=True, overrides=TINY)
    assert m["step"] == 10 and load_checkpoint(run)["step"] == 10
    with pytest.raises(InputError, match="another configuration"):
        train(root, run, preset="nerfacto", iters=12, resume=True)


def test_bad_checkpoints_are_refused(tmp_path, trained):
    import shutil

    from damagemap.field.inference import load_run

    _, run, _, _ = trained
    bad = tmp_path / "bad"
    shutil.copytree(run, bad)
    data = (bad / "checkpoint.pt").read_bytes()
    (bad / "checkpoint.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="corrupt or truncated"):
        load_run(bad)
    payload = torch.load(run / "checkpoint.pt", weights_only=True)
    payload["config"]["version"] = 999
    torch.save(payload, bad / "checkpoint.pt")
    with pytest.raises(InputError, match="another version"):
        load_run(bad)
    (bad / "checkpoint.pt").unlink()
    with pytest.raises(InputError, match="train first"):
        load_run(bad)


def test_bad_scenes_are_refused_and_nothing_written(tmp_path):
    from damagemap.field import train

    one = make_plane_scene(tmp_path / "one", n=1, n_test=0)
    with pytest.raises(InputError, match="at least 2 images"):
        train(one, tmp_path / "run1", iters=1)
    same = make_plane_scene(tmp_path / "same", n=3, n_test=0, identical=True)
    with pytest.raises(InputError, match="identical"):
        train(same, tmp_path / "run2", iters=1)
    ok = make_plane_scene(tmp_path / "ok", n=3, n_test=0)
    tj = json.loads((ok / "transforms.json").read_text())
    tj["frames"][1]["transform_matrix"][0][3] = float("nan")
    (ok / "transforms.json").write_text(json.dumps(tj).replace("NaN", "NaN"))
    with pytest.raises(InputError, match="NaN"):
        train(ok, tmp_path / "run3", iters=1)
    if not torch.cuda.is_available():
        ok2 = make_plane_scene(tmp_path / "ok2", n=3, n_test=0)
        with pytest.raises(InputError, match="no CUDA"):
            train(ok2, tmp_path / "run4", iters=1, device="cuda")
    with pytest.raises(InputError, match="unknown preset"):
        train(make_plane_scene(tmp_path / "ok3", n=3, n_test=0), tmp_path / "run5", preset="nope", iters=1)
    assert not any((tmp_path / f"run{i}").exists() for i in range(1, 6))


def test_cli_exit_status_2_on_bad_input(tmp_path):
    from damagemap.cli import main

    one = make_plane_scene(tmp_path / "one", n=1, n_test=0)
    with pytest.raises(SystemExit) as err:
        main(["train", str(one), "--out", str(tmp_path / "run"), "--iters", "1"])
    assert err.value.code == 2 and not (tmp_path / "run").exists()
    with pytest.raises(SystemExit) as err:
        main(["render", str(tmp_path / "nowhere"), "--cameras", str(one / "transforms.json"), "--out", str(tmp_path / "o")])
    assert err.value.code == 2


def test_render_refuses_nothing_to_render_and_a_bad_scale(trained, tmp_path, capsys):
    from damagemap.cli import main

    root, run, _, _ = trained
    cams = str(root / "test" / "transforms.json")
    for extra, says in ((["--no-rgb"], "nothing to render"), (["--depth", "--depth-scale", "1.5"], "scale")):
        with pytest.raises(SystemExit) as err:
            main(["render", str(run), "--cameras", cams, "--out", str(tmp_path / "o"), *extra])
        assert err.value.code == 2 and says in capsys.readouterr().err
        assert not (tmp_path / "o").exists()  # nothing half-written


def test_auto_preset_sizes_from_the_scene(tmp_path):
    from damagemap.field.trainer import _load_images, resolve_config
    from damagemap.scene import load_scene

    with_depth = make_plane_scene(tmp_path / "d", n=6, n_test=0)
    scene = load_scene(with_depth)
    cfg, stats = resolve_config(scene, _load_images(scene)[0], preset="auto", iters=None, overrides={})
    assert stats.source == "depth maps" and stats.bounded and not cfg.contract and cfg.spacing == "uniform"
    assert cfg.appearance_dim == 0 and not stats.exposure_varies
    # the surface (GSD ~ 1 m / 36 px over a ~1 m region) needs a few hundred cells
    assert 128 <= cfg.max_res <= 2048
    no_depth = make_plane_scene(tmp_path / "n", n=6, n_test=0, depth=False)
    scene = load_scene(no_depth)
    cfg2, stats2 = resolve_config(scene, _load_images(scene)[0], preset="auto", iters=None,
                                  overrides={"nerf_samples": "20"})
    assert stats2.source == "cameras" and cfg2.contract and cfg2.nerf_samples == 20
    # unbounded: no samples closer than 0.8x the nearest surface (floaters in front of the cameras),
    # a grid no finer than AUTO_MAX_RES, proposal samples 2x / 1x the (auto) NeRF samples
    from damagemap.field.config import AUTO_MAX_RES, AUTO_NEAR_FRACTION

    assert cfg2.near == pytest.approx(max(0.02, AUTO_NEAR_FRACTION * stats2.depth_range_field[0]))
    assert cfg2.max_res <= AUTO_MAX_RES and cfg2.proposal_samples_2 < cfg2.proposal_samples_1 <= 64
    with pytest.raises(InputError, match="unknown field option"):
        resolve_config(scene, _load_images(scene)[0], preset="auto", iters=None, overrides={"nope": 1})


def test_depth_only_rendering_matches_full_rendering(trained):
    from damagemap.field.inference import load_run, render_camera
    from damagemap.scene import load_scene

    _, run_dir, _, _ = trained
    run = load_run(run_dir)
    cam = load_scene(trained[0] / "test").cameras[0].scaled(0.5)
    full, fast = render_camera(run, cam), render_camera(run, cam, depth_only=True)
    assert "rgb" in full and "rgb" not in fast
    for k in ("accumulation", "depth", "median_depth"):
        assert np.allclose(full[k], fast[k], atol=1e-5)


def test_render_chunk_changes_no_pixel(trained):
    """The CPU render chunk went 4,096 -> 2,048 rays for speed (session 10): each ray is rendered on
    its own, so any chunk gives bitwise the same maps, including a last, partial chunk."""
    from damagemap.field.inference import RENDER_CHUNK_CPU, default_chunk, load_run, render_camera
    from damagemap.scene import load_scene

    _, run_dir, _, _ = trained
    run = load_run(run_dir)
    cam = load_scene(trained[0] / "test").cameras[0].scaled(0.5)
    assert default_chunk("cpu") == RENDER_CHUNK_CPU and default_chunk("cuda:0") > RENDER_CHUNK_CPU
    ref = render_camera(run, cam, chunk=4096)
    for chunk in (None, 1000):
        other = render_camera(run, cam, chunk=chunk)
        for k in ref:
            assert np.array_equal(ref[k], other[k], equal_nan=True), (chunk, k)


def test_depth_rendered_at_half_scale_is_resized_to_the_camera(trained):
    from damagemap.field import render_depth_maps
    from damagemap.field.inference import upsample_depth
    from damagemap.scene import load_scene

    _, run, _, _ = trained
    cam = load_scene(trained[0] / "test").cameras[1]
    (half,), (acc,) = render_depth_maps(run, [cam], scale=0.5)
    (full,), _ = render_depth_maps(run, [cam])
    assert half.shape == acc.shape == (H, W)
    both = np.isfinite(half) & np.isfinite(full)
    assert both.mean() > 0.3 and np.median(np.abs(half[both] - full[both]) / full[both]) < 0.03
    # a NaN hole never gets filled by interpolation; a linear ramp is kept exactly
    ramp = np.add.outer(np.arange(6.0), np.arange(8.0)).astype(np.float32) + 1.0
    ramp[2, 3] = np.nan
    up = upsample_depth(ramp, (12, 16))
    assert up.shape == (12, 16) and np.isnan(up[4:6, 6:8]).all() and np.isfinite(up).mean() > 0.7
    assert np.nanmax(np.abs(up - upsample_depth(np.add.outer(np.arange(6.0), np.arange(8.0)).astype(np.float32) + 1.0,
                                                (12, 16)))) < 1e-5
    with pytest.raises(InputError, match="scale"):
        render_depth_maps(run, [cam], scale=0.0)
