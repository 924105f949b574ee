"""A trace must lie where its instance's points are (``path_support``, ``min_path_support``).

The kernel's properties (hypothesis), then a floater: a small plate rendered into every view's
depth map but absent from the masks, as a radiance field's floaters are. Its points take the
probability of the crack behind it, and the plane sweep moves its grid to where the views
agree, so it traces a ghost of the real crack that runs past its own points.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from damagemap.measure import MeasureParams, measure_cracks
from damagemap.measure.ghosts import path_support
from damagemap.synth.floaters import add_plate

from test_measure_3d import corner_views


def _walk(seed: int, n: int) -> np.ndarray:
    return np.cumsum(np.random.default_rng(seed).normal(size=(n, 2)), axis=0)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 60), m=st.integers(0, 60), r=st.floats(0.0, 5.0))
def test_support_is_a_fraction_monotone_in_radius_and_points(seed, n, m, r):
    path = _walk(seed, n)
    pts = _walk(seed + 1, m) if m else np.zeros((0, 2))
    s = path_support(path, pts, r)
    assert 0.0 <= s <= 1.0
    assert path_support(path, pts, r + 1.0) >= s  # a wider radius covers at least as much
    more = np.concatenate([pts, _walk(seed + 2, 5)])
    assert path_support(path, more, r) >= s  # more points never cover less
    assert path_support(path, path, 0.0) == 1.0  # a path's own vertices cover it
    assert path_support(path, path + 1e6, 1.0) == 0.0


def test_support_weights_vertices_by_arc_length():
    path = np.stack([np.arange(11.0), np.zeros(11)], axis=-1)  # 10 units, vertices 1 apart
    # vertices 0..5 covered: half a segment for the end vertex 0, a whole one for 1..5
    assert path_support(path, path[:6], 0.1) == pytest.approx(5.5 / 10.0)
    # uneven spacing: each vertex carries half of each segment beside it, so the covered vertex
    # at 0.2 takes half of the long segment (traces are sampled every cell, so this is fine)
    uneven = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [10.0, 0.0]])
    assert path_support(uneven, uneven[:3], 0.01) == pytest.approx((0.05 + 0.1 + 0.05 + 4.9) / 10.0)
    assert path_support(uneven, uneven[3:], 0.01) == pytest.approx(4.9 / 10.0)
    assert path_support(np.array([[1.0, 1.0]] * 3), np.array([[1.0, 1.0]]), 0.0) == 1.0  # zero length
    assert path_support(np.zeros((0, 2)), np.zeros((1, 2)), 1.0) == 1.0  # nothing to support
    assert path_support(path, np.zeros((0, 2)), 1.0) == 0.0


@pytest.fixture(scope="module")
def floater_scene():
    """A 6 mm crack on face A (0.18 m) and a 40 mm plate 30 mm in front of its middle, 45 deg off."""
    from damagemap.fusion import points_from_depth, vote

    views = corner_views(np.array([[0.15, 0.2], [0.25, 0.05]]), np.array([0.006, 0.006]), n_views=6)
    add_plate(views, np.array([0.03, -0.125, 0.2]), [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0], 0.02)
    cloud = points_from_depth(views)
    return cloud, vote(cloud.points, cloud.normals, views), views


def test_a_floater_ghost_is_dropped_and_the_real_crack_kept(floater_scene):
    cloud, votes, views = floater_scene
    every = measure_cracks(cloud, votes, views,
                           params=MeasureParams(sweep_rel=0.03, min_path_support=0.0, ghost_share=None))
    real, ghost = every.cracks  # the ghost: on the plate, 23 mm in front of the face
    assert real.length_m == pytest.approx(math.hypot(0.1, 0.15), rel=0.03) and real.path_support == 1.0
    assert ghost.centroid[0] > 0.01 and ghost.path_support < 0.9
    res = measure_cracks(cloud, votes, views, params=MeasureParams(sweep_rel=0.03))  # the defaults
    (kept,) = res.cracks
    assert res.ghosts == 1 and res.unsupported == 0
    assert kept.length_m == real.length_m and kept.id == 0
    assert np.all(res.point_crack_id[every.point_crack_id == 1] == -1)  # the plate's points are no crack's
    assert np.array_equal(res.point_crack_id == 0, every.point_crack_id == 0)


def test_path_support_alone_drops_a_trace_that_runs_past_its_points(floater_scene):
    cloud, votes, views = floater_scene
    every = measure_cracks(cloud, votes, views,
                           params=MeasureParams(sweep_rel=0.03, min_path_support=0.0, ghost_share=None))
    ghost_support = every.cracks[1].path_support
    strict = measure_cracks(cloud, votes, views, params=MeasureParams(
        sweep_rel=0.03, min_path_support=0.5 * (1.0 + ghost_support), ghost_share=None))
    assert [c.length_m for c in strict.cracks] == [every.cracks[0].length_m] and strict.unsupported == 1


@pytest.mark.parametrize("apart", [0.011, 0.025])
def test_two_close_parallel_cracks_are_two_cracks_not_ghosts(apart):
    """Cracks 11 or 25 mm apart on one face (5-13 px in the views): every view sees and marks
    both, and neither falls on the other's image. At 11 mm their edges (4 and 3 mm wide) are
    7.5 mm apart, within the cluster radius (3 spacings, 6.9 mm): one instance, which the grid's
    vote parts into two traces again."""
    from damagemap.fusion import points_from_depth, vote

    shift = apart / (0.1 / math.hypot(0.1, 0.15))  # along v, for this perpendicular distance
    a = corner_views(np.array([[0.15, 0.2], [0.25, 0.05]]), np.array([0.004, 0.004]), n_views=6)
    b = corner_views(np.array([[0.15, 0.2 + shift], [0.24, 0.065 + shift]]), np.array([0.003, 0.003]), n_views=6)
    a.probs = [np.maximum(p, q) for p, q in zip(a.probs, b.probs)]
    cloud = points_from_depth(a)
    res = measure_cracks(cloud, vote(cloud.points, cloud.normals, a), a, params=MeasureParams(sweep_rel=0.03))
    assert len(res.cracks) == 2 and res.ghosts == 0 and res.unsupported == 0
    long, short = res.cracks
    assert long.length_m == pytest.approx(math.hypot(0.1, 0.15), rel=0.03)
    assert short.length_m == pytest.approx(math.hypot(0.09, 0.135), rel=0.03)
    assert long.mean_width_m == pytest.approx(0.004, abs=0.0004) and short.mean_width_m == pytest.approx(0.003, abs=0.0004)
    assert [c.path_support for c in res.cracks] == [1.0, 1.0]
    assert (res.point_crack_id == 0).sum() == long.n_points and (res.point_crack_id == 1).sum() == short.n_points


@pytest.mark.parametrize("in_views", [(0,), (2,), (0, 1)])
def test_a_floater_that_one_or_two_views_hold_traces_no_crack(in_views):
    """A field's floater is often in the depth of only the view or two that made it: here the plate
    of ``floater_scene`` is rendered into those views alone. Its ghost (path support and ghost
    test off) is seen by fewer views than ``views_floor`` asks (3, or a fifth of the real
    crack's 6), so it is dropped and counted; the real crack is kept as it was."""
    from types import SimpleNamespace

    from damagemap.fusion import points_from_depth, vote

    views = corner_views(np.array([[0.15, 0.2], [0.25, 0.05]]), np.array([0.006, 0.006]), n_views=6)
    for k in in_views:
        one = SimpleNamespace(cameras=[views.cameras[k]], depths=[views.depths[k].copy()])
        add_plate(one, np.array([0.03, -0.125, 0.2]), [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0], 0.02)
        views.depths[k] = one.depths[0]
    cloud = points_from_depth(views)
    votes = vote(cloud.points, cloud.normals, views)
    rules_off = dict(sweep_rel=0.03, min_path_support=0.0, ghost_share=None)
    every = measure_cracks(cloud, votes, views, params=MeasureParams(**rules_off, min_views=0))
    real, ghost = every.cracks
    assert real.n_views == 6 and ghost.n_views < 2 and ghost.centroid[0] > 0.01
    res = measure_cracks(cloud, votes, views, params=MeasureParams(**rules_off))
    assert [c.length_m for c in res.cracks] == [real.length_m] and res.unsupported == every.unsupported + 1


def test_views_floor_is_min_views_or_a_fifth_of_the_best_seen_crack():
    from damagemap.measure.cracks import views_floor

    assert views_floor(3, [31, 14, 2, 0]) == 3.0  # a wall field's floaters (0-3 views) against 14-31
    assert views_floor(3, [2, 1, 1]) == pytest.approx(0.4)  # small images: nothing is dropped
    assert views_floor(0, [31, 0]) == 0.0 and views_floor(3, []) == 0.0
