"""The views' weight on a crack's grid: ``cos / GSD ** gsd_power`` (``vote(gsd_power=)``,
``MeasureParams.gsd_power``). The voted value is the weighted mean the formula gives; a higher
power lets the finer views decide, so a crack that the coarse views read too wide (STRNet's
thinnest stroke) is measured nearer its true width."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_measure_3d import render_view

from damagemap.cameras import Camera, look_at
from damagemap.fusion import ViewSet, vote
from damagemap.measure import MeasureParams


def _plane_views(distances, probs):
    """Frontal views of the plane z = 0 (normal +z) from ``distances``, each mask the constant of
    ``probs``, each depth map exact."""
    cams, masks, depths = [], [], []
    for d, p in zip(distances, probs):
        cams.append(Camera(64, 48, 100.0, 100.0, 32.0, 24.0, look_at(np.array([0.0, 0.0, d]), np.zeros(3),
                                                                       up=np.array([0.0, 1.0, 0.0]))))
        masks.append(np.full((48, 64), p, np.float32))
        depths.append(np.full((48, 64), d, np.float32))
    return ViewSet(cams, masks, depths, None, [f"v{k}" for k in range(len(cams))])


@settings(max_examples=40, deadline=None)
@given(st.floats(1.0, 3.0), st.floats(1.05, 4.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0),
       st.sampled_from([0.0, 0.5, 1.0, 2.0, 4.0, 8.0]))
def test_vote_is_the_gsd_weighted_mean(near, ratio, p_near, p_far, power):
    views = _plane_views([near, near * ratio], [p_near, p_far])
    pts, nrm = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    res = vote(pts, nrm, views, gsd_power=power)
    w_far = ratio ** -power  # frontal: cos = 1; GSD proportional to the distance
    expected = (p_near + w_far * p_far) / (1.0 + w_far)
    assert res.prob[0] == pytest.approx(expected, abs=2e-6)
    assert min(p_near, p_far) - 1e-6 <= res.prob[0] <= max(p_near, p_far) + 1e-6
    if power == 1.0:  # the default is the cloud's own vote, bit for bit
        assert res.prob[0] == vote(pts, nrm, views).prob[0]


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_vote_refuses_a_bad_gsd_power(bad):
    views = _plane_views([1.0], [0.5])
    with pytest.raises(ValueError, match="gsd_power"):
        vote(np.zeros((1, 3)), None, views, gsd_power=bad)


def _face_views(crack_uv, width, *, distances, drawn_width, size=(160, 128), ss=3):
    """Views of the box corner's face A (x = 0, test_measure_3d's scene), frontal-ish, from
    ``distances`` (m); view k's mask marks the crack ``drawn_width[k]`` (m) wide."""
    w, h = size
    cams, probs, depths = [], [], []
    for k, (dist, drawn) in enumerate(zip(distances, drawn_width)):
        az = math.radians(-30 + 20 * (k % 4))
        eye = np.array([dist * math.cos(az), -0.15 + dist * math.sin(az), 0.2 + 0.03 * (k % 3 - 1)])
        f = 0.5 / 0.002  # 2 mm per pixel at 0.5 m
        cam = Camera(w, h, f, f, w / 2, h / 2, look_at(eye, np.array([0.0, -0.15, 0.2])))
        prob, depth = render_view(cam, crack_uv, np.full(len(crack_uv), drawn), ss=ss)
        cams.append(cam)
        probs.append(prob)
        depths.append(depth)
    return ViewSet(cams, probs, depths, None, [f"v{k}" for k in range(len(cams))])


def test_finer_views_decide_the_width_of_a_crack_the_coarse_views_read_wide():
    """Four views at 0.4 m draw the 4 mm crack as it is; four at 0.8 m (twice the GSD) draw it
    8 mm wide, as STRNet draws a crack thinner than its stroke. Power 1 measures between the two;
    power 8 leaves the coarse views 1/256 of the weight, so the width is the fine views'."""
    from test_measure_3d import _measure

    crack = np.array([[0.12, 0.08], [0.28, 0.22]])  # face A, rising at ~40 deg
    views = _face_views(crack, 0.004, distances=[0.4] * 4 + [0.8] * 4, drawn_width=[0.004] * 4 + [0.008] * 4)
    widths = {}
    for power in (1.0, 8.0):
        _, res = _measure(views, gsd_power=power)
        (c,) = res.cracks
        assert c.length_m == pytest.approx(math.hypot(0.16, 0.14), rel=0.03)
        widths[power] = c.mean_width_m
    assert widths[1.0] > 0.0048  # the coarse views' share (1/3 of the weight) widens it
    assert widths[8.0] == pytest.approx(0.004, abs=0.0003)
    assert MeasureParams().gsd_power >= 1.0


@settings(max_examples=30, deadline=None)
@given(st.integers(-6, 6), st.sampled_from([2.0, 4.0, 8.0]), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_vote_weights_do_not_overflow_in_tiny_or_huge_scenes(exponent, power, p_near, p_far):
    """The same two views scaled by 10^exponent vote the same: at power 8 a 1e-8 GSD would give
    weights of 1e64 (float32 inf) without the reference GSD."""
    s = 10.0 ** exponent
    pts, nrm = np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    ref = vote(pts, nrm, _plane_views([1.0, 2.0], [p_near, p_far]), gsd_power=power)
    views = _plane_views([s, 2.0 * s], [p_near, p_far])
    res = vote(pts, nrm, views, gsd_power=power, depth_tol_px=3.0)
    assert np.isfinite(res.prob[0]) and res.prob[0] == pytest.approx(ref.prob[0], abs=1e-6)
    assert res.views[0] == 2 and np.isfinite(res.weight[0]) and res.weight[0] > 0
    assert res.confidence[0] == pytest.approx(ref.confidence[0], abs=1e-5)
    assert res.spread[0] == pytest.approx(ref.spread[0], abs=1e-5)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.5, 8.0), min_size=0, max_size=8), st.floats(1e-30, 1e30), st.data())
def test_weighted_spread_is_the_weighted_std_and_effective_count(values, scale, data):
    from damagemap.measure.spread import weighted_spread

    x = np.asarray(values)
    w = np.asarray(data.draw(st.lists(st.floats(0.01, 100.0), min_size=len(x), max_size=len(x))))
    std, n = weighted_spread(x, w)
    if len(x) < 2:
        assert (std, n) == (0.0, float(len(x)))
        return
    assert 1.0 - 1e-9 <= n <= len(x) + 1e-9
    std_eq, n_eq = weighted_spread(x, np.ones(len(x)))  # equal weights: the plain std and count
    assert std_eq == pytest.approx(np.std(x), abs=1e-12) and n_eq == pytest.approx(len(x))
    std_s, n_s = weighted_spread(x, w * scale)  # only the weights' ratios matter
    assert std_s == pytest.approx(std, rel=1e-9, abs=1e-12) and n_s == pytest.approx(n, rel=1e-9)
    assert std <= (x.max() - x.min()) / 2 + 1e-12
