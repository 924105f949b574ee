"""Sparse surface points from known poses (damagemap.sfm.sparse_depth) and the field's depth prior."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.field.losses import OPACITY_TAU, free_space_loss, opacity_loss
from damagemap.sfm.sparse_depth import sparse_points, triangulate_midpoint


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.sampled_from([1e-3, 1.0, 1e3]), offset=st.sampled_from([0.0, 4e6]))
def test_midpoint_of_two_rays_through_a_point_is_that_point(seed, scale, offset):
    """Exact for rays that meet, at any scene size and at geo-referenced coordinates."""
    rng = np.random.default_rng(seed)
    x = offset + scale * rng.normal(size=(50, 3))
    o1 = x + scale * (rng.normal(size=(50, 3)) + [0, 0, 5])
    o2 = x + scale * (rng.normal(size=(50, 3)) + [5, 0, 0])
    d1 = (x - o1) / np.linalg.norm(x - o1, axis=1, keepdims=True)
    d2 = (x - o2) / np.linalg.norm(x - o2, axis=1, keepdims=True)
    mid, t1, t2 = triangulate_midpoint(o1, d1, o2, d2)
    tol = 1e-9 * max(scale, 1e-9) + 1e-9 * offset
    assert np.allclose(mid, x, atol=tol * 10 + 1e-12)
    assert np.allclose(t1, np.linalg.norm(x - o1, axis=1), rtol=1e-7)
    assert np.allclose(t2, np.linalg.norm(x - o2, axis=1), rtol=1e-7)


def _true_depth_error(scene_dir):
    from damagemap.fusion import load_views
    from damagemap.scene import load_scene, read_image

    scene = load_scene(scene_dir)
    sp = sparse_points(scene.cameras, [read_image(f.image_path) for f in scene.frames])
    views = load_views(scene)
    err = []
    for k in range(len(sp)):
        cam = scene.cameras[sp.camera[k]]
        uv, z = cam.project(sp.points[k:k + 1])
        u, v = np.clip(np.floor(uv[0]).astype(int), 0, [cam.width - 1, cam.height - 1])
        zt = views.depths[sp.camera[k]][v, u]
        err.append(abs(z[0] / zt - 1.0) if zt > 0 else np.inf)
        # t is the distance from that camera's centre
        assert sp.t[k] == pytest.approx(np.linalg.norm(sp.points[k] - cam.center), rel=1e-9)
    return sp, np.array(err)


def test_sparse_points_of_the_toy_wall_lie_on_its_surface(tiny_wall):
    sp, err = _true_depth_error(tiny_wall)
    print(f"tiny wall: {len(sp)} rows from {len(set(sp.camera.tolist()))} views; |depth error| median "
          f"{np.median(err) * 100:.3f} %, p99 {np.percentile(err, 99) * 100:.2f} %")
    assert len(sp) > 500 and len(set(sp.camera.tolist())) == 8
    assert np.median(err) < 0.003
    assert np.mean(err < 0.03) > 0.99  # a mismatch that survives the 1-px test is rare


def test_no_texture_or_one_view_gives_no_points():
    from damagemap.cameras import Camera, look_at

    cams = [Camera(64, 48, 60, 60, 32, 24, look_at(np.array([x, 0, 1.0]), np.zeros(3))) for x in (-0.1, 0.1)]
    flat = [np.full((48, 64, 3), 128, np.uint8)] * 2
    assert len(sparse_points(cams, flat)) == 0
    assert len(sparse_points(cams[:1], flat[:1])) == 0


@settings(max_examples=60, deadline=None)
@given(density=st.lists(st.floats(0.0, 1e38, allow_nan=False) | st.just(float("inf")), min_size=8, max_size=8),
       seg=st.floats(1e-6, 10.0))
def test_opacity_loss_is_transmittance_squared_and_finite_at_extremes(density, seg):
    sigma = torch.tensor([density], dtype=torch.float32, requires_grad=True)
    loss = opacity_loss(sigma, torch.tensor([seg], dtype=torch.float32))
    loss.backward()
    assert 0.0 <= float(loss.detach()) <= 1.0 and torch.isfinite(sigma.grad).all()
    tau = float(np.mean(np.minimum(np.array(density, dtype=np.float64), 1e30))) * seg
    expected = np.exp(-2.0 * min(tau, OPACITY_TAU)) - np.exp(-2.0 * OPACITY_TAU)
    assert float(loss.detach()) == pytest.approx(expected, abs=1e-6)
    if tau > OPACITY_TAU * 1.01:  # opaque enough: no pull towards ever more density
        assert float(sigma.grad.abs().max()) == 0.0


def test_opacity_loss_of_empty_space_is_one_and_of_a_wall_zero():
    seg = torch.full((4,), 0.04)
    assert float(opacity_loss(torch.zeros(4, 8), seg)) == pytest.approx(1.0 - np.exp(-6.0))
    assert float(opacity_loss(torch.full((4, 8), 1e4), seg)) == 0.0


def test_depth_prior_makes_the_field_opaque_at_the_sparse_points(tiny_wall, tmp_path):
    """Same seed and steps with and without the prior: the rays through the wall's sparse points
    are more opaque at them with it (transmittance through their +-2 % segments)."""
    from test_field_train import TINY

    from damagemap.field import train
    from damagemap.field.inference import load_run
    from damagemap.field.trainer import SparseRays
    from damagemap.scene import load_scene, read_image

    scene = load_scene(tiny_wall)
    sp = sparse_points(scene.cameras, [read_image(f.image_path) for f in scene.frames])
    result = {}
    for weight in (0.0, 0.5):
        run = tmp_path / f"w{weight}"
        metrics = train(tiny_wall, run, preset="auto", iters=80,
                        overrides={**TINY, "depth_weight": weight, "max_time_s": 0.0}, eval_views=1)
        assert ("sparse_depth" in metrics) == (weight > 0)
        r = load_run(run)
        rays = SparseRays(sp, scene.cameras, r.frame, window_rel=0.02, samples=8, seed=0)
        pts, seg, free, free_len = rays.sample(2000)
        assert free.shape == pts.shape and bool((free_len > 0).all())
        with torch.no_grad():
            result[weight] = (float(opacity_loss(r.model.density_at(pts), seg)),
                              float(free_space_loss(r.model.density_at(free), free_len)))
    print(f"T^2 at the sparse points / opacity in front: without the prior {result[0.0]}, with it {result[0.5]}")
    assert metrics["sparse_depth"]["rows"] == len(sp)
    assert result[0.5][0] < 0.5 * result[0.0][0]
    assert result[0.5][1] < min(0.2, result[0.0][1])  # the opacity is at the points, not in front of them


def test_free_space_loss_is_the_opacity_in_front():
    length = torch.full((3,), 0.5)
    assert float(free_space_loss(torch.zeros(3, 8), length)) == 0.0
    assert float(free_space_loss(torch.full((3, 8), 1e6), length)) == pytest.approx(1.0)
    sigma = torch.tensor([[0.0, float("inf"), 1e38, 2.0]], requires_grad=True)
    free_space_loss(sigma, torch.tensor([1.0])).backward()
    assert torch.isfinite(sigma.grad).all()
    assert float(free_space_loss(torch.full((1, 4), 2.0), torch.tensor([0.5]))) == pytest.approx(1 - np.exp(-1.0))
