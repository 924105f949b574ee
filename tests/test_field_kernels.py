"""Field kernels: hash grid vs its reference, SH, contraction, PDF sampling, rendering, losses.

Hand-computed cases first, then hypothesis properties at the numerical extremes (huge densities,
zero-length bins, all-zero weights, points outside the contracted region, grid cell boundaries,
float32 limits): outputs and gradients stay finite.
"""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.field.encodings import HashGrid, contract, hash_grid_reference, level_resolutions, spherical_harmonics
from damagemap.field.losses import distortion_loss, interlevel_loss, psnr, ssim
from damagemap.field.networks import trunc_exp
from damagemap.field.rendering import render_depth, render_rgb, render_weights
from damagemap.field.sampling import Spacing, pdf_bins, uniform_bins

torch.set_num_threads(1)
FAST = settings(max_examples=25, deadline=None)


def test_level_resolutions_geometric():
    assert level_resolutions(16, 16, 2048)[0] == 16 and level_resolutions(16, 16, 2048)[-1] == 2048
    assert level_resolutions(1, 16, 512) == [16]


@pytest.mark.parametrize("log2_table", [10, 14])  # 10: fine levels hashed; 14: more dense levels
def test_hash_grid_matches_reference_values_and_gradients(log2_table):
    torch.manual_seed(0)
    grid = HashGrid(levels=5, log2_table=log2_table, base_res=4, max_res=64, init_scale=1.0).double()
    assert bool(grid.dense[0]) and not bool(grid.dense[-1])  # both code paths are exercised
    x = torch.rand(300, 3, dtype=torch.float64)
    x[:10] = torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64)  # cell boundaries and the far face
    fast, ref = grid(x), hash_grid_reference(grid, x)
    assert torch.allclose(fast, ref, atol=1e-12)
    w = torch.randn_like(fast)
    (g_fast,) = torch.autograd.grad((fast * w).sum(), grid.table)
    (g_ref,) = torch.autograd.grad((ref * w).sum(), grid.table)
    assert torch.allclose(g_fast, g_ref, atol=1e-12)


def test_hash_grid_dense_level_has_no_collisions():
    grid = HashGrid(levels=1, log2_table=12, base_res=8, max_res=8)  # 9^3 = 729 vertices <= 4096
    r = 8
    ijk = torch.stack(torch.meshgrid(*[torch.arange(r + 1)] * 3, indexing="ij"), -1).reshape(-1, 3).double() / r
    from damagemap.field.encodings import grid_indices

    idx, w = grid_indices(ijk, grid.resolutions, grid.dense, grid.table_size)
    # each vertex is reached by the corner whose weight is 1: all 729 rows distinct
    rows = idx[0].gather(0, w[0].argmax(dim=0, keepdim=True))[0]
    assert rows.unique().numel() == (r + 1) ** 3


def test_interpolation_is_exact_at_vertices_and_linear_between():
    grid = HashGrid(levels=1, log2_table=12, base_res=4, max_res=4, init_scale=1.0).double()
    a = torch.tensor([[0.25, 0.5, 0.75]], dtype=torch.float64)
    b = torch.tensor([[0.5, 0.5, 0.75]], dtype=torch.float64)
    mid = 0.5 * (a + b)
    assert torch.allclose(grid(mid), 0.5 * (grid(a) + grid(b)), atol=1e-12)


def test_contraction_keeps_inside_and_bounds_outside():
    x = torch.tensor([[0.5, -0.2, 0.9], [3.0, 0.0, 0.0], [1e30, -1e30, 5.0]])
    y = contract(x)
    assert torch.allclose(y[0], x[0])
    assert y[1, 0] == pytest.approx(2.0 - 1.0 / 3.0)
    assert torch.all(y.abs() <= 2.0) and torch.isfinite(y).all()


@FAST
@given(st.floats(-3.4e38, 3.4e38, allow_nan=False), st.floats(-1e6, 1e6, allow_nan=False),
       st.floats(-1.0, 1.0, allow_nan=False))
def test_contraction_and_grid_finite_for_any_float32_point(a, b, c):
    x = torch.tensor([[a, b, c]], dtype=torch.float32, requires_grad=True)
    y = contract(x)
    y.sum().backward()  # the grid passes no gradient to positions: check contraction's own
    grid = HashGrid(levels=3, log2_table=8, base_res=4, max_res=16)
    out = grid((y.detach() + 2.0) / 4.0)
    out.sum().backward()
    assert torch.isfinite(y).all() and torch.isfinite(out).all() and torch.isfinite(grid.table.grad).all()
    assert torch.isfinite(x.grad).all()


def test_spherical_harmonics_orthonormal_by_quadrature():
    n = 20000  # Fibonacci sphere: near-uniform points, equal areas
    k = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1 - 2 * k / n
    phi = math.pi * (1 + 5**0.5) * k
    r = torch.sqrt(1 - z * z)
    d = torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1)
    y = spherical_harmonics(d)
    gram = (y.T @ y) * (4 * math.pi / n)
    assert y.shape == (n, 16)
    assert torch.allclose(gram, torch.eye(16, dtype=torch.float64), atol=2e-3)


def test_render_weights_hand_computed():
    bins = torch.tensor([[0.0, 1.0, 2.0, 3.0]])
    density = torch.tensor([[0.0, math.log(2.0), 1e9]])  # empty, half-opaque, opaque
    w = render_weights(density, bins)
    assert torch.allclose(w, torch.tensor([[0.0, 0.5, 0.5]]), atol=1e-6)
    acc, depth, median = render_depth(w, bins)
    assert acc.item() == pytest.approx(1.0) and depth.item() == pytest.approx(2.0)  # mean of 1.5, 2.5
    assert median.item() == pytest.approx(1.5)
    rgb = render_rgb(w, torch.tensor([[[0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]]]), torch.zeros(3))
    assert torch.allclose(rgb, torch.tensor([[0.5, 0.5, 0.0]]))


@FAST
@given(st.lists(st.floats(0.0, 3.4e38, allow_nan=False), min_size=4, max_size=4),
       st.lists(st.sampled_from([0.0, 1e-30, 1e-3, 1.0, 1e30]), min_size=4, max_size=4))
def test_rendering_finite_for_huge_densities_and_zero_length_bins(dens, deltas):
    density = torch.tensor([dens], dtype=torch.float32, requires_grad=True)
    bins = torch.cat([torch.zeros(1, 1), torch.cumsum(torch.tensor([deltas], dtype=torch.float32), -1)], -1)
    w = render_weights(density, bins)
    acc, depth, median = render_depth(w, bins)
    rgb = render_rgb(w, torch.rand(1, 4, 3), torch.ones(3))
    (rgb.sum() + depth.sum() + acc.sum()).backward()
    for t in (w, acc, depth, median, rgb, density.grad):
        assert torch.isfinite(t).all()
    assert 0.0 <= acc.item() <= 1.0 + 1e-6 and float(w.min()) >= 0.0


def test_trunc_exp_gradient_is_clamped():
    x = torch.tensor([0.0, 100.0, -100.0], requires_grad=True)
    y = trunc_exp(x)
    y.sum().backward()
    assert torch.isfinite(y).all() and torch.isfinite(x.grad).all()


def test_pdf_bins_follow_the_weights():
    bins = torch.linspace(0, 1, 11)[None]
    w = torch.zeros(1, 10)
    w[0, 7] = 1.0
    out = pdf_bins(bins, w, 64, stratified=False, padding=0.0)
    inside = ((out >= 0.7) & (out <= 0.8)).float().mean()
    assert inside > 0.95 and torch.all(out[:, 1:] >= out[:, :-1])


@FAST
@given(st.sampled_from(["zeros", "nan", "huge", "one"]), st.booleans())
def test_pdf_bins_degenerate_weights_give_sorted_finite_bins(kind, stratified):
    bins = torch.sort(torch.rand(3, 9), dim=-1).values
    bins[:, 3] = bins[:, 4]  # a zero-length bin
    w = {"zeros": torch.zeros(3, 8), "nan": torch.full((3, 8), float("nan")),
         "huge": torch.full((3, 8), 3e38), "one": torch.eye(8)[:3]}[kind]
    out = pdf_bins(bins, w, 16, stratified=stratified)
    assert out.shape == (3, 17) and torch.isfinite(out).all()
    assert torch.all(out[:, 1:] >= out[:, :-1])
    assert torch.all(out >= bins[:, :1] - 1e-6) and torch.all(out <= bins[:, -1:] + 1e-6)
    if kind == "zeros":  # uniform over the ray
        assert abs(float(out.mean()) - float(bins.mean())) < 0.25


def test_spacing_piecewise_is_monotone_and_hits_ends():
    near, far = torch.tensor([[0.05]]), torch.tensor([[1000.0]])
    t = Spacing("piecewise", near, far).to_t(torch.linspace(0, 1, 101)[None])
    assert t[0, 0].item() == pytest.approx(0.05, rel=1e-4) and t[0, -1].item() == pytest.approx(1000.0, rel=1e-2)
    assert torch.all(t[:, 1:] > t[:, :-1])
    assert torch.isfinite(Spacing("piecewise", near, far).to_t(uniform_bins(4, 8, stratified=True))).all()


def test_interlevel_loss_zero_when_proposal_bounds_nerf():
    bins = torch.linspace(0, 1, 5)[None]
    w = torch.tensor([[0.0, 0.6, 0.4, 0.0]])
    assert interlevel_loss(bins, w, [bins], [w]).item() == pytest.approx(0.0, abs=1e-9)
    low = interlevel_loss(bins, w, [bins], [torch.zeros_like(w)])
    assert low.item() == pytest.approx((0.6**2 / 0.6 + 0.4**2 / 0.4) / 4, rel=1e-4)


def test_distortion_prefers_compact_weights():
    bins = torch.linspace(0, 1, 11)[None]
    compact, spread = torch.zeros(1, 10), torch.full((1, 10), 0.1)
    compact[0, 5] = 1.0
    assert distortion_loss(bins, compact) < distortion_loss(bins, spread)
    assert distortion_loss(bins, compact).item() == pytest.approx(0.1 / 3)  # intra term only


def test_psnr_and_ssim_hand_computed():
    a = np.zeros((16, 16, 3))
    b = a + 0.1
    assert psnr(a, b) == pytest.approx(20.0)
    assert ssim(a, a) == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    noisy = np.clip(a + 0.5 + rng.normal(0, 0.2, a.shape), 0, 1)
    assert ssim(a + 0.5, noisy) < 0.5
