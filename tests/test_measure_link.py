"""Linking the pieces of one crack across gaps in its masks (damagemap.measure.link)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.measure.cracks import Crack
from damagemap.measure.link import chains, end_tangent, find_links, link_pieces, merge

CELL = 0.001


def _crack(poly, width=0.001, n_points=10, **kw) -> Crack:
    poly = np.asarray(poly, dtype=np.float64)
    length = float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())
    base = dict(id=0, length_m=length, mean_width_m=width, max_width_m=1.5 * width, width_uncertainty_m=1e-4,
                orientation_deg=0.0, centroid=poly.mean(axis=0), normal=np.array([0.0, 0.0, 1.0]), polyline=poly,
                n_points=n_points, n_views=5, width_class="x", mean_width_dt_m=width, max_width_dt_m=2 * width,
                width_profile_m=np.full(len(poly), width), faces=1)
    base.update(kw)
    return Crack(**base)


def _segment(a, b, n=30):
    return np.linspace(np.r_[a, 0.0], np.r_[b, 0.0], n)


def test_end_tangent_points_out_of_the_polyline():
    p = _segment((0, 0), (0.1, 0))
    (a, ta), (b, tb) = end_tangent(p, 0), end_tangent(p, 1)
    assert np.allclose(a, 0) and np.allclose(ta, [-1, 0, 0])
    assert np.allclose(b, [0.1, 0, 0]) and np.allclose(tb, [1, 0, 0])


def test_three_pieces_in_any_order_and_direction_make_one_crack():
    a = _crack(_segment((0.00, 0), (0.10, 0)), width=0.001)
    b = _crack(_segment((0.13, 0), (0.20, 0))[::-1], width=0.002)  # walked backwards
    c = _crack(_segment((0.22, 0), (0.30, 0)), width=0.003)
    cracks, members, linked = link_pieces([c, a, b], [[np.array([2])], [np.array([0])], [np.array([1])]],
                                          gap_m=0.04, angle_deg=35.0, cell=CELL, thresholds_mm=(0.1, 0.2, 0.3, 0.4))
    assert linked == 2 and len(cracks) == 1
    (m,) = cracks
    assert m.pieces == 3
    assert m.bridged_m == pytest.approx(0.03 + 0.02)
    assert m.length_m == pytest.approx(0.30)  # pieces (0.25) + gaps (0.05)
    # the polyline runs one way along x, the gaps are the segments after gap_starts
    x = m.polyline[:, 0]
    assert np.all(np.diff(x) > 0) or np.all(np.diff(x) < 0)
    seg = np.linalg.norm(np.diff(m.polyline, axis=0), axis=1)
    assert sorted(np.round(seg[list(m.gap_starts)], 6)) == [0.02, 0.03]
    assert m.width_profile_m.shape == (len(m.polyline),)
    # widths: length-weighted over the pieces (0.10, 0.07, 0.08 m), max of the pieces'
    assert m.mean_width_m == pytest.approx((0.10 * 0.001 + 0.07 * 0.002 + 0.08 * 0.003) / 0.25)
    assert m.max_width_m == pytest.approx(0.0045) and m.width_class == ">0.4 mm"
    assert m.n_points == 30
    assert sorted(int(i[0]) for i in members[0]) == [0, 1, 2]
    assert m.orientation_deg % 180 == pytest.approx(0.0, abs=1e-6) or m.orientation_deg == pytest.approx(180, abs=1e-6)


@pytest.mark.parametrize("second, why", [
    (((0.13, 0.03), (0.25, 0.03)), "parallel, side by side"),
    (((0.12, 0.0), (0.12, 0.1)), "perpendicular beyond the end"),
    (((0.15, 0.0), (0.25, 0.0)), "gap over the limit"),
    (((0.12, 0.02), (0.22, 0.10)), "chord off the end tangent"),
])
def test_pieces_that_do_not_continue_each_other_stay_apart(second, why):
    a = _crack(_segment((0.0, 0.0), (0.1, 0.0)))
    b = _crack(_segment(*second))
    assert find_links([a.polyline, b.polyline], gap_m=0.04, angle_deg=35.0, cell=CELL) == [], why


def test_ends_that_touch_are_linked_by_tangent_alone():
    a = _segment((0.0, 0.0), (0.1, 0.0))
    b = _segment((0.1005, 0.0), (0.2, 0.0))
    side = _segment((0.1005, 0.0), (0.1005, 0.1))  # touches too, but turns 90 degrees
    assert [lk[:4] for lk in find_links([a, b], gap_m=0.04, angle_deg=35.0, cell=CELL)] == [(0, 1, 1, 0)]
    assert find_links([a, side], gap_m=0.04, angle_deg=35.0, cell=CELL) == []


def test_off_and_single_piece():
    a, b = _segment((0, 0), (0.1, 0)), _segment((0.11, 0), (0.2, 0))
    assert find_links([a, b], gap_m=0.0, angle_deg=35.0, cell=CELL) == []
    one = _crack(a)
    assert merge([one], [(0, False)], (0.1,)) is one
    assert chains(2, []) == [[(0, False)], [(1, False)]]


def test_an_end_links_once_shortest_gap_first():
    """Two candidates continue the same end: the nearer is linked, the other stays a crack."""
    a = _segment((0.0, 0.0), (0.1, 0.0))
    near = _segment((0.11, 0.0), (0.2, 0.0))
    far = _segment((0.13, 0.002), (0.2, 0.01))
    links = find_links([a, near, far], gap_m=0.04, angle_deg=35.0, cell=CELL)
    assert [lk[:4] for lk in links] == [(0, 1, 1, 0)]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n_pieces=st.integers(2, 6), radius=st.floats(0.3, 5.0))
def test_an_arc_cut_into_pieces_is_linked_back_whole(seed, n_pieces, radius):
    """A circular arc (radius >= 0.3 m, turning <= 60 degrees over 0.3 m), cut into pieces with gaps
    of 2-30 mm, shuffled and some walked backwards: linked into one crack whose length is the
    pieces' plus the gaps' chords and whose polyline follows the arc from one end to the other."""
    rng = np.random.default_rng(seed)
    total = 0.3
    gaps = rng.uniform(0.002, 0.03, n_pieces - 1)
    lens = rng.dirichlet(np.ones(n_pieces)) * (total - gaps.sum() - 0.025 * n_pieces) + 0.025
    starts = np.concatenate([[0.0], np.cumsum(lens[:-1] + gaps)])
    pieces, arcs = [], []
    for s0, ln in zip(starts, lens):
        s = np.linspace(s0, s0 + ln, max(8, int(ln / 0.002)))
        poly = np.stack([radius * np.sin(s / radius), radius * (1 - np.cos(s / radius)), np.zeros_like(s)], -1)
        flip = rng.random() < 0.5
        pieces.append(_crack(poly[::-1] if flip else poly))
        arcs.append(s[::-1] if flip else s)
    order = rng.permutation(n_pieces)
    cracks, _, linked = link_pieces([pieces[k] for k in order], [[np.array([k])] for k in order], gap_m=0.04,
                                    angle_deg=35.0, cell=CELL, thresholds_mm=(0.1,))
    assert linked == n_pieces - 1 and len(cracks) == 1
    (m,) = cracks
    chord = 2 * radius * np.sin(gaps / (2 * radius))
    assert m.pieces == n_pieces
    assert m.bridged_m == pytest.approx(chord.sum(), rel=1e-9)
    assert m.length_m == pytest.approx(sum(p.length_m for p in pieces) + chord.sum(), rel=1e-9)
    angle = np.arctan2(m.polyline[:, 0], radius - m.polyline[:, 1])  # along the arc
    assert np.all(np.diff(angle) > 0) or np.all(np.diff(angle) < 0)
    assert len(m.gap_starts) == n_pieces - 1
    assert m.width_profile_m.shape == (len(m.polyline),)
    assert math.isfinite(m.orientation_deg)


def _gap_views(pieces_uv, width=0.004, n_views=5):
    """The box corner's views of a crack drawn as separate pieces (the masks' union): a gap in
    every view's mask between them."""
    from test_measure_3d import corner_views

    from damagemap.fusion import ViewSet

    sets = [corner_views(np.asarray(p), np.full(len(p), width), n_views=n_views) for p in pieces_uv]
    probs = [np.maximum.reduce([s.probs[k] for s in sets]) for k in range(n_views)]
    v = sets[0]
    return ViewSet(v.cameras, probs, v.depths, None, v.names)


def _measure(views, **params):
    from damagemap.fusion import points_from_depth, vote
    from damagemap.measure import MeasureParams, measure_cracks

    cloud = points_from_depth(views)
    votes = vote(cloud.points, cloud.normals, views)
    return measure_cracks(cloud, votes, views, params=MeasureParams(**params))


def test_a_crack_with_a_gap_in_every_mask_is_measured_as_one():
    """A 0.30 m crack up face A (u = height) with its masks blank over 25 mm: two pieces when
    linking is off, one crack of the whole length (gap included, and reported) when on."""
    lower, upper = [[0.08, 0.2], [0.20, 0.2]], [[0.225, 0.2], [0.38, 0.2]]
    views = _gap_views([lower, upper])
    apart = _measure(views, link_gap_m=0.0)
    assert len(apart.cracks) == 2 and apart.linked == 0
    res = _measure(views)
    assert res.linked == 1 and len(res.cracks) == 1
    (c,) = res.cracks
    print(f"linked: length {c.length_m * 1e3:.1f} mm (true 300.0), bridged {c.bridged_m * 1e3:.1f} mm (true 25.0), "
          f"pieces {[round(p.length_m * 1e3, 1) for p in apart.cracks]}")
    assert c.pieces == 2
    assert c.length_m == pytest.approx(0.30, rel=0.03)
    assert c.bridged_m == pytest.approx(0.025, abs=0.006)
    assert c.length_m == pytest.approx(sum(p.length_m for p in apart.cracks) + c.bridged_m, rel=1e-9)
    assert c.mean_width_m == pytest.approx(0.004, abs=0.0004)
    assert (res.point_crack_id == 0).sum() == (apart.point_crack_id >= 0).sum()
    assert c.to_dict()["gap_starts"] == list(c.gap_starts) and len(c.gap_starts) == 1


def test_a_crack_that_starts_beside_another_s_end_is_not_linked():
    """Crack B starts 27 mm past crack A's end, where A points, but runs at 90 degrees to it: two
    cracks."""
    a, b = [[0.08, 0.2], [0.20, 0.2]], [[0.225, 0.19], [0.225, 0.05]]
    res = _measure(_gap_views([a, b]))
    assert res.linked == 0 and len(res.cracks) == 2
