"""Property tests of the toy-scene kernels: ray/box intersection, the developed strip, crack queries."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.synth.cracks import Crack, CrackField, insert_edge_vertices, random_walk, segment_faces
from damagemap.synth.geometry import FACES, STRUCTURE, Box, intersect

PIER = Box((-0.3, -0.3, 0.0), (0.3, 0.3, 1.2))
coord = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(ox=coord, oy=coord, oz=st.floats(0.01, 3.0), tx=st.floats(-0.5, 0.5), ty=st.floats(-0.5, 0.5),
       tz=st.floats(-0.2, 1.4))
def test_ray_hits_are_on_the_surface_and_nothing_is_nearer(ox, oy, oz, tx, ty, tz):
    o = np.array([[ox, oy, oz]])
    if np.all(np.abs(o[0, :2]) <= 0.3) and oz <= 1.2:
        return  # rays start outside the box
    d = np.array([[tx, ty, tz]]) - o
    hits = intersect(PIER, 4.0, o, d)
    if not np.isfinite(hits.t[0]):
        # a miss: points marched along the ray never enter the box or go below the ground
        ts = np.linspace(0.0, 50.0, 20001)[1:]
        p = o + ts[:, None] * d
        inside = np.all((p >= PIER.lo) & (p <= PIER.hi), axis=1)
        below = (p[:, 2] < 0) & (np.abs(p[:, 0]) <= 4) & (np.abs(p[:, 1]) <= 4)
        assert not inside.any() and not below.any()
        return
    t, p = hits.t[0], hits.points[0]
    np.testing.assert_allclose(p, o[0] + t * d[0], atol=1e-9)
    if hits.surface[0] == STRUCTURE:
        k = hits.face[0]
        bound = PIER.hi[k // 2] if k % 2 == 0 else PIER.lo[k // 2]
        assert p[k // 2] == bound and np.all(p >= np.array(PIER.lo) - 1e-9) and np.all(p <= np.array(PIER.hi) + 1e-9)
        assert hits.normals[0] @ d[0] < 0  # entered from outside
    else:
        assert p[2] == 0.0 and hits.face[0] == FACES.index("+z")
    # nothing in front of the hit: points before it are outside the box and above the ground
    q = o + np.linspace(0.0, t * 0.999, 500)[:, None] * d
    assert not np.any(np.all((q > PIER.lo) & (q < PIER.hi), axis=1))
    assert np.all(q[:, 2] >= -1e-12)


@settings(max_examples=60, deadline=None)
@given(s=st.floats(0.0, 2.4, exclude_max=True), z=st.floats(0.0, 1.2))
def test_strip_round_trip(s, z):
    p = PIER.strip_to_world(np.array([s]), np.array([z]))
    face = PIER.strip_face(np.array([s]))
    assert np.isclose(np.maximum(np.abs(p[0, 0]), np.abs(p[0, 1])), 0.3)
    back = PIER.world_to_strip(p, face)
    assert abs(back[0] - s) < 1e-12


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), heading=st.floats(-3.2, 3.2), s0=st.floats(-1.0, 3.0))
def test_edge_vertices_split_a_strip_path_face_by_face_and_keep_its_length(seed, heading, s0):
    rng = np.random.default_rng(seed)
    path = random_walk(rng, length=0.4, heading=heading, kind="wavy", spacing_m=0.001) + [s0, 0.6]
    split = insert_edge_vertices(path, PIER.edge_s, PIER.perimeter)
    pts = PIER.strip_to_world(split[:, 0], split[:, 1])
    strip_len = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert abs(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum() - strip_len) < 1e-9  # an isometry
    # every 3D segment lies in one face: both end points satisfy that face's plane
    mids = 0.5 * (split[1:, 0] + split[:-1, 0])
    faces = PIER.strip_face(mids)
    axis, value = faces // 2, np.where(faces % 2 == 0, 0.3, -0.3)
    for end in (pts[:-1], pts[1:]):
        assert np.allclose(end[np.arange(len(faces)), axis], value, atol=1e-12)
    assert set(segment_faces(PIER, split)) == {FACES[f] for f in faces}


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), w0=st.floats(0.001, 0.01), w1=st.floats(0.001, 0.01))
def test_crack_excess_fast_equals_reference(seed, w0, w1):
    rng = np.random.default_rng(seed)
    path = random_walk(rng, length=0.15, heading=rng.uniform(-3, 3), kind="wavy", spacing_m=0.001) + [0.1, 0.5]
    pts = PIER.strip_to_world(path[:, 0], path[:, 1])
    widths = np.linspace(w0, w1, len(pts))
    field = CrackField([Crack(0, pts, widths, ("+x",))])
    q = pts[rng.integers(0, len(pts), 60)] + rng.normal(0, 0.004, (60, 3))
    reach = 0.003
    fast, slow = field.excess(q, reach_m=reach), field.excess_reference(q)
    exact = slow < reach
    np.testing.assert_allclose(fast[exact], slow[exact], atol=1e-12)
    assert np.all(fast[~exact] >= reach - 1e-12)
    assert np.all(field.lower_bound(q, bound_m=1.0) <= slow + 1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 50), stage=st.floats(0.05, 1.0), kind=st.sampled_from(["pier", "wall"]))
def test_an_earlier_crack_is_the_middle_of_its_course_narrower(seed, stage, kind):
    from scipy.spatial import cKDTree

    from damagemap.synth.cracks import MIN_WIDTH_M, earlier
    from damagemap.synth.scenes import build

    spec = build(kind, seed=seed % 4, gsd_m=0.002, markers=False, crack_width_mm=(3.0, 9.0), n_cracks=2)
    for c in spec.cracks:
        e = earlier(c, stage, spec.world.box)
        assert e.id == c.id and e.orientation == c.orientation
        np.testing.assert_allclose(e.length_m, stage * c.length_m, rtol=1e-9)
        dense = np.concatenate([np.linspace(a, b, 20, endpoint=False) for a, b in zip(c.points[:-1], c.points[1:])])
        assert cKDTree(np.vstack([dense, c.points[-1:]])).query(e.points)[0].max() < 1e-3 * 0.05 + 1e-12
        def at_middle(k):  # the point halfway along a crack's arc
            arc = np.concatenate([[0.0], np.cumsum(k.segment_lengths)])
            return np.array([np.interp(0.5 * arc[-1], arc, k.points[:, i]) for i in range(3)])

        np.testing.assert_allclose(at_middle(e), at_middle(c), atol=1e-9)  # it grew from both ends alike
        assert e.widths_m.min() >= MIN_WIDTH_M and e.max_width_m <= max(stage * c.max_width_m, MIN_WIDTH_M) * (1 + 1e-9) + 1e-12
        assert set(e.faces) <= set(c.faces) and e.faces
    assert earlier(spec.cracks[0], 1.0, spec.world.box) is spec.cracks[0]
