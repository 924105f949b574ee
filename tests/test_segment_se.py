"""Squeeze-and-excitation over the training context (session 17), the split head conv and the
evened-out tiles of :func:`damagemap.segment.infer.predict_strnet`."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.segment.infer import _windows, predict_strnet
from damagemap.segment.model import SE_CONTEXT, STRIDE, TRUNK, SqueezeExcite, STRNet

torch.set_num_threads(1)


def _se(context: int, channels: int = 4) -> SqueezeExcite:
    torch.manual_seed(0)
    se = SqueezeExcite(channels, context=context).eval()
    with torch.no_grad():  # gates that vary with the input (a fresh init keeps them near 0.5)
        for p in se.parameters():
            p.mul_(4.0)
    return se


def test_local_average_ignores_what_lies_far_away():
    """A change in one corner moves the gate near it and nowhere beyond ~2 contexts."""
    x = torch.rand(1, 4, 96, 96)
    y = x.clone()
    y[..., :8, :8] += 3.0
    for context, far_changes in ((8, False), (0, True)):  # 0: the paper's global average
        se = _se(context)
        with torch.no_grad():
            a, b = se(x), se(y)
        assert not torch.equal(a[..., 8:16, 8:16], b[..., 8:16, 8:16])  # the gate near the change moved
        assert (not torch.equal(a[..., 32:, 32:], b[..., 32:, 32:])) == far_changes, context


def test_a_map_no_larger_than_the_context_takes_the_global_average():
    x = torch.rand(2, 4, 8, 6)
    with torch.no_grad():
        assert torch.equal(_se(8)(x), _se(0)(x))
        assert not torch.equal(_se(4)(x), _se(0)(x))


def test_thin_and_tiny_maps():
    se = _se(5)
    for shape in ((1, 4, 1, 40), (1, 4, 40, 1), (1, 4, 7, 6), (3, 4, 2, 33)):
        x = torch.rand(*shape)
        with torch.no_grad():
            y = se(x)
        assert y.shape == x.shape and torch.isfinite(y).all()


def test_each_block_averages_over_the_training_context_in_its_own_pixels():
    """context x (input px per feature px, measured with hooks) = SE_CONTEXT for every SE block."""
    m = STRNet().eval()
    seen = []
    hooks = [se.register_forward_pre_hook(lambda mod, inp: seen.append((mod.context, inp[0].shape[-1])))
             for se in m.modules() if isinstance(se, SqueezeExcite)]
    with torch.no_grad():
        m(torch.rand(1, 3, 320, 320))
    for h in hooks:
        h.remove()
    assert len(seen) == 9
    assert [c * 320 // w for c, w in seen] == [SE_CONTEXT] * 9, seen
    m.set_se_context(0)
    assert all(se.context == 0 for se in m.modules() if isinstance(se, SqueezeExcite))


def test_training_crops_see_the_paper_network():
    """On 160-px crops (training) the local average is the global one: the same logits, bit for bit."""
    torch.manual_seed(1)
    m = STRNet().eval()
    x = torch.rand(2, 3, 160, 160)
    with torch.no_grad():
        local = m(x)
        m.set_se_context(0)
        assert torch.equal(local, m(x))
        big = torch.rand(1, 3, 320, 320)
        whole = m(big)
        m.set_se_context(SE_CONTEXT)
        assert not torch.allclose(whole, m(big))


def test_split_head_conv_is_the_conv_of_the_concatenation():
    m = STRNet().eval()
    stem, coarse = torch.rand(2, TRUNK, 24, 32), torch.rand(2, m.head[0].in_channels - TRUNK, 24, 32)
    with torch.no_grad():
        ref = m.head[0](torch.cat([stem, coarse], dim=1))
        assert torch.allclose(m._head_conv(stem, coarse), ref, atol=1e-5)


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 20000), most=st.integers(2, 4000), overlap=st.integers(0, 200),
       multiple=st.sampled_from([1, 16]))
def test_windows_cover_with_overlap_and_are_the_fewest(n, most, overlap, multiple):
    most = max(multiple, most // multiple * multiple)
    if not overlap < most // 2:
        overlap = most // 2 - 1 if most >= 4 else 0
    size, starts = _windows(n, most, overlap, multiple)
    assert size <= max(n, 1) and (size <= most or n <= most)
    assert starts[0] == 0 and starts[-1] + size == n and starts == sorted(set(starts))
    assert all(b - a <= size - overlap for a, b in zip(starts, starts[1:]))  # neighbours share >= overlap
    if n > most:
        assert size % multiple == 0 or size == n
        assert len(starts) == -(-(n - overlap) // (most - overlap))       # the fewest such windows


def test_tiles_are_evened_out_not_a_last_thin_sliver():
    size, starts = _windows(1296, 1280, 64, STRIDE)
    assert (size, starts) == (688, [0, 608])   # not [0, 16] with two 1280-px windows
    calls = []

    class Probe(torch.nn.Module):
        def forward(self, x):
            calls.append(tuple(x.shape))
            return torch.zeros_like(x[:, :1])

    prob = predict_strnet(Probe(), np.zeros((720, 1280, 3), np.float32), tile=512, overlap=64, batch=8)
    assert prob.shape == (720, 1280) and np.allclose(prob, 0.5)
    assert calls == [(6, 3, 400, 480)], calls   # 2 x 3 windows of 400 x 480 (1.25x the pixels, was 1.7x)


def test_shipped_net_reads_a_large_view_alike_at_any_tile(tmp_path):
    """A 1280x720 toy view (pier 113, view 1, 1 mm/px) that the whole-window average flooded with
    false cracks at tile 512 (F1 0.07, 28x the true area; session 16): with SE over 160 px the maps
    at tile 512 and as one window agree, and both match the truth."""
    from damagemap.scene import read_image, read_probability_png
    from damagemap.segment.infer import as_rgb, fuse_batchnorm
    from damagemap.segment.metrics import _near, counts, scores
    from damagemap.segment.weights import load_model
    from damagemap.synth import make_scene

    d = make_scene(tmp_path / "pier113", kind="pier", seed=113, views=3, size=(1280, 720), test_views=0,
                   gsd_m=0.001)
    name = sorted((d / "images").glob("*.png"))[1].name
    rgb, true = as_rgb(read_image(d / "images" / name)), read_probability_png(d / "masks" / name) >= 0.5
    model = fuse_batchnorm(load_model(None)).to(memory_format=torch.channels_last)
    tiled, whole = (predict_strnet(model, rgb, tile=t) >= 0.5 for t in (512, 1280))
    assert (tiled & whole).sum() / (tiled | whole).sum() > 0.85
    for pred in (tiled, whole):
        assert 0.8 < pred.sum() / true.sum() < 1.25
        assert scores(counts(pred, true, near_true=_near(true, 2.0))).f1 > 0.85
