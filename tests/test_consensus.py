"""Consensus surface (damagemap.fusion.consensus): real Open3D TSDF + ray casting on an analytic scene."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from damagemap.cameras import Camera, look_at
from damagemap.errors import InputError
from damagemap.fusion.consensus import consensus_depths, raycast_depths

W, H, F = 64, 48, 60.0  # small images; GSD at 1 m = 1/60 m


def _cameras(n: int = 8, shift=(0.0, 0.0, 0.0)) -> list[Camera]:
    """n cameras on a ring 1 m above the plane z = 0, looking at its centre from 20-35 deg off vertical."""
    shift = np.asarray(shift, np.float64)
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        tilt = 0.35 + 0.25 * (k % 2)
        eye = np.array([np.sin(tilt) * np.cos(a), np.sin(tilt) * np.sin(a), np.cos(tilt)])
        pose = look_at(eye + shift, np.array([0.05 * np.cos(3 * a), 0.05 * np.sin(3 * a), 0.0]) + shift, up=(0, 1, 0))
        cams.append(Camera(W, H, F, F, W / 2, H / 2, pose))
    return cams


def _plane_depth(cam: Camera, z_plane: float) -> np.ndarray:
    """Exact z-depth of the plane z = z_plane (world) at every pixel centre."""
    o, d = cam.rays(cam.pixel_centers().reshape(-1, 2), unit=True)
    t = (z_plane - o[:, 2]) / d[:, 2]
    z = t * (d @ cam.optical_axis)
    return np.where(t > 0, z, np.nan).reshape(cam.height, cam.width).astype(np.float32)


def _rel_err(depths, truth) -> float:
    e = [np.abs(a - t)[np.isfinite(a) & np.isfinite(t)] / t[np.isfinite(a) & np.isfinite(t)]
         for a, t in zip(depths, truth)]
    return float(np.median(np.concatenate(e)))


def test_exact_depth_comes_back_exact():
    cams = _cameras()
    truth = [_plane_depth(c, 0.0) for c in cams]
    res = consensus_depths(truth, cams, voxel_m=0.01, trunc_m=0.04)
    assert len(res.depths) == len(cams)
    for z, c in zip(res.depths, cams):
        assert z.shape == (c.height, c.width) and z.dtype == np.float32
    covered = np.mean([np.isfinite(z).mean() for z in res.depths])
    assert covered > 0.9
    assert _rel_err(res.depths, truth) < 0.001  # a flat surface is reproduced to < 1 mm at 1 m
    # the fused mesh lies on the plane (its vertices within half a voxel; its rim scatters more)
    assert len(res.mesh_triangles) > 0
    assert np.median(np.abs(res.mesh_vertices[:, 2])) < 0.005


def test_per_view_noise_is_averaged_away():
    rng = np.random.default_rng(3)
    cams = _cameras(10)
    truth = [_plane_depth(c, 0.0) for c in cams]
    bias = [rng.normal(0, 0.02) for _ in cams]  # each view's own scale error (2 %) + pixel noise
    noisy = [(z * (1 + b + rng.normal(0, 0.005, z.shape))).astype(np.float32) for z, b in zip(truth, bias)]
    before = _rel_err(noisy, truth)
    res = consensus_depths(noisy, cams, voxel_m=0.01, trunc_m=0.08)
    after = _rel_err(res.depths, truth)
    assert before > 0.01
    assert after < 0.5 * before, (before, after)
    # what is left is the views' mean error (averaging cannot remove a bias common to all)
    assert abs(after - abs(np.mean(bias))) < 0.002, (after, np.mean(bias))
    # the views now agree with each other: view i's surface point lands on view j's depth
    p, _ = cams[0].depth_to_points(np.nan_to_num(res.depths[0], nan=0.0))
    uv, z = cams[1].project(p)
    c, r = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    ok = (c >= 0) & (r >= 0) & (c < W) & (r < H)
    dz = np.abs(res.depths[1][r[ok], c[ok]] - z[ok])
    dz = dz[np.isfinite(dz)]
    assert len(dz) > 500 and np.median(dz) < 0.004


def test_floater_in_one_view_is_not_kept():
    """A blob 30 cm in front of the plane in one view only: the other views see through it."""
    cams = _cameras(8)
    depths = [_plane_depth(c, 0.0) for c in cams]
    floater = depths[0].copy()
    floater[10:30, 20:40] -= 0.3
    depths[0] = floater
    res = consensus_depths(depths, cams, voxel_m=0.01, trunc_m=0.04)
    truth = _plane_depth(cams[0], 0.0)
    patch = res.depths[0][10:30, 20:40]
    assert np.isfinite(patch).mean() > 0.9
    assert np.nanmax(np.abs(patch - truth[10:30, 20:40])) < 0.02


def test_far_from_origin_same_answer():
    """Geo-referenced coordinates (~6.4e6 m) give the same depth as at the origin (recentring)."""
    shift = (6.4e6, 1.2e5, 300.0)
    near = _cameras(6)
    far = _cameras(6, shift=shift)
    zs = [_plane_depth(c, 0.0) for c in near]
    a = consensus_depths(zs, near, voxel_m=0.01, trunc_m=0.04).depths
    b = consensus_depths(zs, far, voxel_m=0.01, trunc_m=0.04).depths
    both = np.isfinite(a[0]) & np.isfinite(b[0])
    assert both.mean() > 0.8
    assert np.max(np.abs(a[0][both] - b[0][both])) < 1e-3


def test_raycast_empty_mesh_is_all_nan():
    cams = _cameras(2)
    out = raycast_depths(np.zeros((0, 3)), np.zeros((0, 3), np.int32), cams)
    assert all(np.isnan(z).all() and z.shape == (H, W) for z in out)


def test_bad_inputs():
    cams = _cameras(2)
    zs = [_plane_depth(c, 0.0) for c in cams]
    with pytest.raises(ValueError):
        consensus_depths(zs[:1], cams)
    with pytest.raises(ValueError):
        consensus_depths([zs[0][:10], zs[1]], cams)
    distorted = Camera(W, H, F, F, W / 2, H / 2, cams[0].world_from_camera, model="OPENCV",
                       distortion=(0.1, 0.0, 0.0, 0.0))
    with pytest.raises(InputError, match="distortion"):
        consensus_depths(zs, [distorted, cams[1]])


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(invalid=st.lists(st.sampled_from(["ok", "nan", "zero", "inf", "holes"]), min_size=1, max_size=4),
       fill=st.booleans(), seed=st.integers(0, 1000))
def test_invalid_views_property(invalid, fill, seed):
    """Any mix of all-NaN / all-zero / all-inf / holed views: outputs keep the shapes, are NaN or
    finite positive, all-NaN when no view holds a surface, and with ``fill=False`` NaN where the
    input had none."""
    rng = np.random.default_rng(seed)
    cams = _cameras(len(invalid))
    depths = []
    for kind, cam in zip(invalid, cams):
        z = _plane_depth(cam, 0.0)
        if kind == "nan":
            z[:] = np.nan
        elif kind == "zero":
            z[:] = 0.0
        elif kind == "inf":
            z[:] = np.inf
        elif kind == "holes":
            z[rng.random(z.shape) < 0.5] = np.nan
        depths.append(z)
    res = consensus_depths(depths, cams, voxel_m=0.02, trunc_m=0.06, min_views=1, fill=fill)
    assert len(res.depths) == len(cams)
    for z, zin, cam in zip(res.depths, depths, cams):
        assert z.shape == (cam.height, cam.width) and z.dtype == np.float32
        finite = np.isfinite(z)
        assert np.all(z[finite] > 0)
        if not fill:
            assert not np.any(finite & ~(np.isfinite(zin) & (zin > 0)))
    if all(k in ("nan", "zero", "inf") for k in invalid):
        assert all(np.isnan(z).all() for z in res.depths)
        assert len(res.mesh_triangles) == 0
    else:
        hit = np.concatenate([z[np.isfinite(z)] for z in res.depths])
        truth = np.concatenate([_plane_depth(c, 0.0)[np.isfinite(z)] for c, z in zip(cams, res.depths)])
        assert len(hit) > 0 and np.median(np.abs(hit - truth) / truth) < 0.01


def test_filter_drops_a_floater_and_keeps_the_surface():
    """filter_consistent: a blob 30 cm in front of the plane in one view is dropped (the other views
    see through it); the plane, seen alike by all, is kept; a pixel no other view confirms goes."""
    from damagemap.fusion.consensus import filter_consistent

    cams = _cameras(8)
    depths = [_plane_depth(c, 0.0) for c in cams]
    depths[0][10:30, 20:40] -= 0.3
    out = filter_consistent(depths, cams, tol_rel=0.01, min_agree=2)
    assert all(z.shape == (H, W) and z.dtype == np.float32 for z in out)
    assert np.isnan(out[0][10:30, 20:40]).all()
    kept = np.isfinite(out[1]).mean()
    assert kept > 0.6  # the rim that fewer than 2 other views see is dropped
    ok = np.isfinite(out[1])
    assert np.array_equal(out[1][ok], depths[1][ok])  # kept depths are the input's, unchanged
    # all views invalid but one: nothing can be confirmed
    lonely = [depths[1]] + [np.full((H, W), np.nan, np.float32) for _ in cams[1:]]
    assert all(np.isnan(z).all() for z in filter_consistent(lonely, cams))


def test_extract_cli_consensus_option(tiny_pier, tmp_path, capsys):
    """`extract --consensus filter` runs the stage (recorded in summary.json); a bad name exits 2."""
    import json

    from damagemap.cli import main

    out = tmp_path / "out"
    with pytest.raises(SystemExit) as info:
        main(["extract", str(tiny_pier), "--out", str(out), "--consensus", "filter"])
    assert info.value.code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["extract"]["consensus"] == "filter"
    assert "consensus" in summary["timings_s"] and summary["n_points"] > 10_000
    capsys.readouterr()
    with pytest.raises(SystemExit) as info:
        main(["extract", str(tiny_pier), "--out", str(tmp_path / "bad"), "--consensus", "median"])
    assert info.value.code == 2
    assert "consensus method must be one of" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_auto_method_is_none_with_the_plane_sweep():
    from damagemap.fusion.consensus import resolve_method

    assert resolve_method("auto", from_field=True) == "none"  # the sweep does better (consensus.md, section 6)
    assert resolve_method("auto", from_field=False) == "none"
    assert resolve_method("filter", from_field=True) == "filter"
    with pytest.raises(InputError, match="consensus method"):
        resolve_method("median", from_field=True)
