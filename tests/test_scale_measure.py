"""The measure stage's neighbourhood query: same set as the ball union, memory O(result)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from damagemap.measure.near import near_indices, near_indices_balls


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 1500), m=st.integers(1, 100),
       radius=st.floats(1e-3, 0.3), scale=st.sampled_from([1.0, 1e-3, 1e3]),
       offset=st.sampled_from([0.0, 6.4e6]))
def test_near_indices_equals_ball_union(seed, n, m, radius, scale, offset):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1, 1, (n, 3)) * scale + offset
    query = points[rng.integers(0, n, m)] + rng.normal(0, 0.1, (m, 3)) * scale
    tree = cKDTree(points)
    want = near_indices_balls(tree, points, query, radius * scale)
    got = near_indices(tree, points, query, radius * scale, chunk=7)
    np.testing.assert_array_equal(got, want)


def test_near_indices_on_a_dense_strip_holds_a_fraction_of_the_ball_lists():
    """A crack-like strip on a dense plane: the thinned query visits far fewer ball entries."""
    g = np.arange(0, 0.2, 0.001)
    xx, yy = np.meshgrid(g, g[:100])
    plane = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    crack = plane[(np.abs(plane[:, 1] - 0.05) < 0.003) & (plane[:, 0] < 0.15)]
    tree = cKDTree(plane)
    got = near_indices(tree, plane, crack, 0.02)
    np.testing.assert_array_equal(got, near_indices_balls(tree, plane, crack, 0.02))
    held_before = tree.query_ball_point(crack, r=0.02, return_length=True).sum()  # ints the union held at once
    assert held_before > 50 * len(got)
    assert 0 < len(got) < len(plane)


def test_measure_on_the_candidates_neighbourhood_is_measure_on_the_whole_cloud(tiny_pier, monkeypatch):
    import damagemap.measure.cracks as cracks
    from damagemap.fusion import load_views, points_from_depth, vote
    from damagemap.measure import measure_cracks
    from damagemap.scene import load_scene

    views = load_views(load_scene(tiny_pier))
    cloud = points_from_depth(views, stride=2)
    votes = vote(cloud.points, cloud.normals, views)
    new = measure_cracks(cloud, votes, views)
    assert new.uncovered == 0 and len(new.cracks) >= 5
    monkeypatch.setattr(cracks, "near_candidates", lambda points, cand, radius: np.arange(len(points)))
    old = measure_cracks(cloud, votes, views)  # the whole cloud's KD-tree, as before the fix
    assert [c.to_dict() for c in new.cracks] == [c.to_dict() for c in old.cracks]
    assert np.array_equal(new.point_crack_id, old.point_crack_id)
